"""A real browser against the real page: Debian's Chromium driven by Playwright (no downloaded
browser builds). Skipped only where Chromium or Playwright is missing, with the reason."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

playwright_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
from web.browser import CHROMIUM, free_port, grab_y_arrow, launch, open_page, wait_until  # noqa: E402

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):  # CI installs chromium (scripts/test): its absence is a failure
        raise RuntimeError("Debian's chromium is missing in CI (apt-get install chromium)")
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )

ARTIFACTS = Path(__file__).resolve().parent.parent / "out" / "browser"


@pytest.fixture(scope="module")
def app():
    from dataclasses import replace

    from teleop.config import Config, WebConfig
    from teleop.engine import EngineConfig
    from tests._host import ignoring_host_pauses
    from web.app import TeleopApp

    # A drag that a VM pause faulted would never return to the held pose (see tests/_host.py).
    config = ignoring_host_pauses(replace(Config(), web=WebConfig("127.0.0.1", free_port())))
    application = TeleopApp(config, EngineConfig(realtime_priority=False))
    yield application
    application.stop()
    assert not application.engine.alive()


@pytest.fixture(scope="module")
def page(app, tmp_path_factory):
    with playwright_api.sync_playwright() as pw:
        ctx = launch(pw, tmp_path_factory.mktemp("chromium-profile"))
        yield open_page(ctx, app)
        ctx.close()


def test_dragging_the_target_moves_the_slave(app, page) -> None:
    """Real mouse events on the gizmo's +y arrow; the engine's slave target follows."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    anchor = np.array(app.anchor)
    x0, y0 = grab_y_arrow(page, app)
    page.screenshot(path=str(ARTIFACTS / "before_drag.png"))
    before = np.array(app.state()["slave_target_world_m"])
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, 21):  # 2 s of dragging, screen right is +y
        page.mouse.move(x0 + 6 * k, y0)
        page.wait_for_timeout(100)
    page.mouse.up()
    wait_until(
        lambda: np.array(app.state()["slave_target_world_m"])[1] - before[1] > 0.01,
        10,
        "the slave target to move in +y",
    )
    wait_until(
        lambda: np.array(app.state()["tool_world_m"])[1] - anchor[1] > 0.005,
        10,
        "the tool to follow",
    )
    page.screenshot(path=str(ARTIFACTS / "after_drag.png"))


def test_switching_the_robot_loads_the_tx60l(app, page) -> None:
    """viser's dropdown is a Mantine combobox: click it, click the option."""
    page.get_by_role("combobox", name="Robot").click()
    page.get_by_role("option", name="tx60l").click()
    wait_until(lambda: app.state()["nq"] == 6, 60, "the TX60L in the engine")
    assert app.state()["robot"] == "tx60l"
    page.wait_for_timeout(2000)
    page.screenshot(path=str(ARTIFACTS / "tx60l.png"))


def test_add_obstacle_rescans_and_the_page_shows_the_new_cloud(app, page) -> None:
    """The page's buttons: the cloud arrives, Add obstacle rescans, the cloud is pushed again."""
    wait_until(lambda: app.cloud_version >= 1, 60, "the first scan in the page")
    pushes, version = app.cloud_pushes, app.cloud_version
    page.get_by_role("button", name="Add obstacle").click()
    wait_until(lambda: app.cloud_version > version, 60, "the rescan after the obstacle")
    page.wait_for_timeout(1000)  # a second of graphics frames: the cloud is not pushed again
    assert app.cloud_pushes == pushes + 1  # pushed once per scan, not every frame
    assert any(name.startswith("obstacle_") for name in app._object_nodes)
    scan = app.engine.scan
    assert any(name.startswith("obstacle_") for name in scan["label_names"])
    page.wait_for_timeout(1000)
    page.screenshot(path=str(ARTIFACTS / "obstacle_scan.png"))
    # The Scan button rescans the same scene.
    version = app.cloud_version
    page.get_by_role("button", name="Scan").click()
    wait_until(lambda: app.cloud_version > version, 60, "the rescan from the Scan button")


def test_the_assist_switch_turns_on_the_hybrid_controller(app, page) -> None:
    """The Normal-force assist checkbox rebuilds the engine's session with 001's controller."""
    page.get_by_role("checkbox", name="Assist").click()
    wait_until(
        lambda: app.engine.snapshot().controller_mode == "hybrid_force",
        60,
        "the hybrid controller in the engine",
    )
    page.wait_for_timeout(1000)
    assert "normal-force assist" in app.status.content
    page.screenshot(path=str(ARTIFACTS / "assist.png"))
