"""The page names the material under the tool: live surface recognition (002) in a real browser.

A contact-feature model trained on a small wall-simulation set (steel and Teflon); the engine
loads it; a script slides the tool on a steel block; Chromium's page must show the guess.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest

playwright_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
from web.browser import CHROMIUM, free_port, launch, open_page, wait_until  # noqa: E402

pytestmark = pytest.mark.slow  # a real process (engine, worker or browser): seconds to minutes each

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):
        raise RuntimeError("Debian's chromium is missing in CI (apt-get install chromium)")
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from haptics.estimation.surface_features import WindowSpec
    from haptics.estimation.surface_model import TrainParams, save_model, train
    from teleop.experiments.seed002 import windows
    from teleop.experiments.seed002_dataset import DatasetSpec, read_dataset, write_dataset

    out = tmp_path_factory.mktemp("recognition")
    spec = DatasetSpec(
        materials=("steel", "teflon"), paths=("triangular", "zigzag"), perturbations=(False,),
        duration_s=3.0,
    )  # fmt: skip
    write_dataset(out / "dataset", spec, workers=2)
    ds = read_dataset(out / "dataset")
    wspec = WindowSpec("contact", 50, 12, ds.rate_hz)
    data = windows(ds, wspec)
    params = TrainParams(iterations=60, depth=4, border_count=32, threads=2)
    return save_model(train(data["X"], data["material"], wspec, params), out / "model.cbm")


def test_the_page_names_the_steel_block(model: Path, tmp_path: Path) -> None:
    from teleop.config import RecognitionConfig, WebConfig
    from teleop.engine import EngineConfig
    from teleop.record.scripted import load_script
    from tests._host import ignoring_host_pauses
    from web.app import TeleopApp

    script = load_script(ROOT / "scenarios/slide_steel.toml")
    teleop = replace(script.config.teleop, recognition=RecognitionConfig(str(model)))
    config = replace(script.config, web=WebConfig("127.0.0.1", free_port()), teleop=teleop)
    # A VM pause would hold the slave while the script slides on (see tests/_host.py).
    config = ignoring_host_pauses(config)
    app = TeleopApp(config, EngineConfig(realtime_priority=False, scan_worker=False))
    try:
        with playwright_api.sync_playwright() as pw:
            ctx = launch(pw, tmp_path / "chromium-profile")
            page = open_page(ctx, app)
            app.play(script)
            wait_until(
                lambda: "surface recognition: steel" in page.inner_text("body"),
                30,
                "the page to name steel",
            )
            text = page.inner_text("body")
            line = next(s for s in text.splitlines() if "surface recognition" in s)
            assert " ms (p99 " in line, line  # the latency is shown with the guess
            assert app.engine.snapshot().surface_predictions > 0
            ctx.close()
    finally:
        app.stop()
