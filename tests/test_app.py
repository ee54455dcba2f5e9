"""The viser app without a browser: a scripted session played into the page drives the engine."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import pytest

from teleop.config import WebConfig
from teleop.engine import EngineConfig
from teleop.record.scripted import load_script
from web.app import TeleopApp
from web.browser import free_port

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_a_script_played_into_the_page_presses_the_block() -> None:
    from tests._host import ignoring_host_pauses

    script = load_script(ROOT / "scenarios/press_block.toml")
    # A VM pause during the descent would hold the slave until the script's retreat passes the
    # held pose (see tests/_host.py): this test is of the page's playback, not of faults.
    config = ignoring_host_pauses(replace(script.config, web=WebConfig("127.0.0.1", free_port())))
    app = TeleopApp(config, EngineConfig(realtime_priority=False, scan_worker=False))
    try:
        app.play(script)
        # Waits on the engine's simulated time (the press is within the script's first 2.6 s),
        # not on a wall-clock budget: on a fresh clone the engine first compiles its kernels
        # (tens of seconds on a loaded host; a 20 s deadline failed there). 300 s is a backstop.
        t0_s = app.engine.snapshot().t_s
        deadline = time.monotonic() + 300.0
        pressed, t_s = 0.0, t0_s
        while time.monotonic() < deadline and pressed < 5.0 and t_s - t0_s < 4.0:
            snap = app.engine.snapshot()
            pressed, t_s = max(pressed, snap.normal_force_n), snap.t_s
            time.sleep(0.02)
        assert pressed >= 5.0, f"the scripted press never reached the block ({t_s - t0_s:.2f} s)"
        assert not app.state()["held"]  # the script's 20 Hz targets keep the watchdog quiet
    finally:
        app.stop()
    assert not app.engine.alive()


@pytest.mark.slow
def test_a_non_loopback_host_warns_that_anyone_can_drive() -> None:
    import warnings

    from teleop.config import Config

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        app = TeleopApp(
            replace(Config(), web=WebConfig("0.0.0.0", free_port())),
            EngineConfig(realtime_priority=False, scan_worker=False),
        )
        app.stop()
    assert any("anyone who can reach port" in str(w.message) for w in caught)


def test_scripts_and_recordings_load_as_playables(tmp_path) -> None:
    import pytest

    from web.app import load_playable

    script = load_playable(str(ROOT / "scenarios/tap_obstacle.toml"))
    assert script.duration_s == 3.0 and len(script.events) == 1
    recording = load_playable(str(ROOT / "tests/golden/tap_obstacle.mcap"))
    assert recording.duration_s == 3.0 and recording.events[0][1].kind == "obstacle"
    with pytest.raises(ValueError, match=r"nothing\.mcap"):
        load_playable(str(tmp_path / "nothing.mcap"))


def test_cloud_colours_by_height_and_by_material() -> None:
    import numpy as np
    import pytest

    from scene.materials import get_material
    from web.app import cloud_colours

    pts = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.2], [0.0, 0.0, 0.3]])
    by_height = cloud_colours(pts, np.zeros(3, int), ["wood"], "height")
    assert by_height.shape == (3, 3) and by_height.dtype == np.uint8
    assert not np.array_equal(by_height[0], by_height[2])  # the ramp spans the heights
    by_material = cloud_colours(pts, np.array([0, 1, 1]), ["wood", ""], "material")
    np.testing.assert_array_equal(
        by_material[0], (255 * np.array(get_material("wood").color_rgb)).astype(np.uint8)
    )
    np.testing.assert_array_equal(by_material[1], [153, 153, 153])  # no material: grey
    with pytest.raises(ValueError, match="by='depth'"):
        cloud_colours(pts, np.zeros(3, int), ["wood"], "depth")


@pytest.fixture(scope="module")
def bare_app():
    """An app with no browser (and no scan worker) for the page's own logic."""
    from teleop.config import Config

    app = TeleopApp(
        replace(Config(), web=WebConfig("127.0.0.1", free_port())),
        EngineConfig(realtime_priority=False, scan_worker=False),
    )
    yield app
    app.stop()


@pytest.mark.slow
def test_a_fresh_drag_is_forwarded_without_waiting_for_the_20_hz_slot(bare_app) -> None:
    """The keep-alive slot (50 ms) has not come round: a new drag goes out at once, a repeat of
    the old target does not (with the slot as the only path both would wait)."""
    from types import SimpleNamespace

    from web.app import TARGET_HZ

    app = bare_app
    sent: list[object] = []
    app.access.controller = 7
    original, app.engine.send = app.engine.send, sent.append
    try:
        app._on_drag(SimpleNamespace(client=SimpleNamespace(client_id=7)))
        now = time.monotonic()
        # The graphics thread may take the drag first; either way it went out exactly once.
        app._send_target(now, last_sent=now)
        assert app.drags_forwarded == 1 and app.drag_events == 1
        before = len(sent)
        assert app._send_target(now + 0.5 / TARGET_HZ, last_sent=now) == now  # no new drag
        assert len(sent) == before
    finally:
        app.engine.send = original
        app.access.controller = None


@pytest.mark.slow
def test_the_renderer_the_page_reports_picks_the_visuals(bare_app) -> None:
    """auto: light first; a hardware renderer draws the full meshes, SwiftShader light again."""
    from web.browser import wait_until
    from web.panels import ReportRenderer, SetVisuals

    app = bare_app
    assert app.view.visuals == "light" and app.visuals_requested == "auto"
    app.intent.commands.put(ReportRenderer("ANGLE (NVIDIA, GeForce RTX 3060, D3D11)"))
    wait_until(lambda: app.view.visuals == "full", 60, "the full visuals")
    app.intent.commands.put(ReportRenderer("ANGLE (SwiftShader Device (Subzero))"))
    wait_until(lambda: app.view.visuals == "light", 60, "the light visuals")
    app.intent.commands.put(SetVisuals("full"))  # asked for: kept whatever the renderer
    wait_until(lambda: app.view.visuals == "full", 60, "the full visuals on request")
    assert app.view.robot_switches == 3
    wait_until(lambda: "drawn: full" in app.panels.visuals_md.content, 10, "the Display line")


def test_the_graphics_loop_keeps_its_grid_when_wake_ups_are_late() -> None:
    """Each wake-up 3 ms late: the deadlines stay on the 60 Hz grid (a period from the frame's
    start, the old rule, drifts to 50.7 Hz); a frame longer than a period drops, never bursts."""
    from web.app import next_frame_deadline

    period, late = 1 / 60, 0.003
    deadline, old = 0.0, 0.0
    for _ in range(600):
        deadline = next_frame_deadline(deadline, deadline + late, period)
        old = old + late + period
    assert deadline == pytest.approx(600 * period)
    assert 600 / old < 51.0  # the ablation: the rule the loop had
    assert next_frame_deadline(0.0, 0.05, period) == 0.05  # 3 periods late: one frame, at once
