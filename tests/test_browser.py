"""A real browser against the real page: Debian's Chromium driven by Playwright (no downloaded
browser builds). Skipped only where Chromium or Playwright is missing, with the reason."""

from __future__ import annotations

import math
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
playwright_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
if not Path(CHROMIUM).exists():
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parent.parent / "out" / "browser"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _project(point, camera_position, look_at, fov_rad, width, height) -> tuple[float, float]:
    """Pixel of a world point for a camera looking at `look_at` with +z up."""
    c, p = np.asarray(camera_position), np.asarray(point)
    f = np.asarray(look_at) - c
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = p - c
    t = math.tan(fov_rad / 2)
    x_ndc = (d @ r) / ((d @ f) * t * (width / height))
    y_ndc = (d @ u) / ((d @ f) * t)
    return (x_ndc + 1) / 2 * width, (1 - y_ndc) / 2 * height


def _wait_until(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def app():
    from dataclasses import replace

    from teleop.config import Config, WebConfig
    from teleop.engine import EngineConfig
    from web.app import TeleopApp

    config = replace(Config(), web=WebConfig("127.0.0.1", _free_port()))
    application = TeleopApp(config, EngineConfig(realtime_priority=False))
    yield application
    application.stop()
    assert not application.engine.alive()


@pytest.fixture(scope="module")
def page(app, tmp_path_factory):
    with playwright_api.sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=CHROMIUM,
            args=FLAGS,
            headless=True,
            viewport={"width": 1280, "height": 800},
        )
        pg = ctx.new_page()
        pg.goto(f"http://127.0.0.1:{app.config.web.port}")
        pg.wait_for_selector("canvas", timeout=60_000)
        _wait_until(lambda: app.server.get_clients(), 30, "the browser to connect")
        yield pg
        ctx.close()


def test_dragging_the_target_moves_the_slave(app, page) -> None:
    """Real mouse events on the gizmo's +y arrow; the engine's slave target follows."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    anchor = np.array(app.anchor)
    client = next(iter(app.server.get_clients().values()))
    camera = anchor + np.array([0.6, 0.0, 0.0])  # looking along -x: +y is horizontal on screen
    client.camera.position = tuple(camera)
    client.camera.look_at = tuple(anchor)
    page.wait_for_timeout(3000)
    box = page.locator("canvas").first.bounding_box()
    start_px = _project(
        anchor + np.array([0.0, 0.08, 0.0]),
        camera,
        anchor,
        client.camera.fov,
        box["width"],
        box["height"],
    )
    x0, y0 = box["x"] + start_px[0], box["y"] + start_px[1]
    page.screenshot(path=str(ARTIFACTS / "before_drag.png"))
    before = np.array(app.state()["slave_target_world_m"])
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, 21):  # 2 s of dragging at ~10 moves a second
        page.mouse.move(x0 + 6 * k, y0)  # camera at +x looking -x: screen right is +y
        page.wait_for_timeout(100)
    page.mouse.up()
    moved = _wait_until(
        lambda: (np.array(app.state()["slave_target_world_m"])[1] - before[1]) > 0.01 or None,
        10,
        "the slave target to move in +y",
    )
    assert moved
    tool = _wait_until(
        lambda: np.array(app.state()["tool_world_m"])[1] - anchor[1] > 0.005 or None,
        10,
        "the tool to follow",
    )
    assert tool
    page.screenshot(path=str(ARTIFACTS / "after_drag.png"))


def test_switching_the_robot_loads_the_tx60l(app, page) -> None:
    """viser's dropdown is a Mantine combobox: click it, click the option."""
    page.get_by_role("combobox", name="Robot").click()
    page.get_by_role("option", name="tx60l").click()
    _wait_until(lambda: app.state()["nq"] == 6 or None, 60, "the TX60L in the engine")
    assert app.state()["robot"] == "tx60l"
    page.wait_for_timeout(2000)
    page.screenshot(path=str(ARTIFACTS / "tx60l.png"))
