"""Who may drive, and what a crash leaves: real Chromium pages against the real app.

- Off loopback a page must type the token printed at start before Take control works; a page
  without control cannot command (its clicks are refused).
- An engine that dies shows in the page with a Restart engine button that brings a fresh one;
  the recording it was writing stays readable.
"""

from __future__ import annotations

import os
import signal
from dataclasses import replace
from pathlib import Path

import pytest

playwright_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
from web.browser import (  # noqa: E402
    CHROMIUM,
    free_port,
    launch,
    open_page,
    text_field,
    wait_until,
)

pytestmark = pytest.mark.slow  # a real process (engine, worker or browser): seconds to minutes each

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):
        raise RuntimeError("Debian's chromium is missing in CI (apt-get install chromium)")
    pytest.skip(
        "Debian's chromium is not installed (apt-get install chromium)", allow_module_level=True
    )


def _app(host: str):
    import warnings

    from teleop.config import Config, WebConfig
    from teleop.engine import EngineConfig
    from web.app import TeleopApp

    config = replace(Config(), web=WebConfig(host, free_port()))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the off-loopback warning is tested in test_app
        return TeleopApp(config, EngineConfig(realtime_priority=False, scan_worker=False))


def test_control_needs_the_token_and_watchers_cannot_command(tmp_path: Path) -> None:
    app = _app("0.0.0.0")
    try:
        assert app.token
        with playwright_api.sync_playwright() as pw:
            ctx_a = launch(pw, tmp_path / "a")
            a = open_page(ctx_a, app)
            assert app.access.controller is None  # nobody controls until the token is shown
            take = a.get_by_role("button", name="Take control")
            text_field(a, "Token").fill("not the token")
            take.click()
            wait_until(lambda: app.refused_gui >= 1, 60, "the wrong token to be refused")
            assert app.access.controller is None
            text_field(a, "Token").fill(app.token)
            wait_until(  # the typed value reaches the server
                lambda: any(f.value == app.token for f in app.access._token_fields.values()),
                60,
                "the typed token on the server",
            )
            take.click()
            wait_until(lambda: app.access.controller is not None, 60, "control with the token")
            controller = app.access.controller
            # A second page watches: its Reset is refused; the session is not rebuilt.
            ctx_b = launch(pw, tmp_path / "b")
            b = open_page(ctx_b, app)
            refused = app.refused_gui
            rebuilds = app.engine.snapshot().rebuilds
            # The status lines above it change height four times a second, so the button never
            # holds still for Playwright's click; the DOM click reaches the same handler.
            b.get_by_role("button", name="Reset").dispatch_event("click")
            wait_until(lambda: app.refused_gui > refused, 60, "the watcher's Reset refused")
            assert app.access.controller == controller
            a.wait_for_timeout(1000)  # a rebuild, had there been one, shows by then
            assert app.engine.snapshot().rebuilds == rebuilds
            assert "does not hold control" in app.notice
            ctx_b.close()
            ctx_a.close()
    finally:
        app.stop()


def test_an_engine_crash_shows_a_restart_button(tmp_path: Path) -> None:
    from teleop.engine import Record
    from teleop.record.recording import read_recording

    app = _app("127.0.0.1")
    try:
        with playwright_api.sync_playwright() as pw:
            ctx = launch(pw, tmp_path / "profile")
            page = open_page(ctx, app)
            path = tmp_path / "crash.mcap"
            app.engine.send(Record(str(path)))
            wait_until(lambda: app.engine.snapshot().recording, 30, "recording")
            # A fresh session records from step 0; by step 1100 two flushes reached the file.
            wait_until(lambda: app.engine.snapshot().step > 1100, 60, "ticks recorded")
            os.kill(app.engine.process.pid, signal.SIGKILL)
            wait_until(lambda: "engine failed" in page.inner_text("body"), 60, "the failure shown")
            restart = page.get_by_role("button", name="Restart engine")
            restart.click()
            wait_until(lambda: app.engine_restarts == 1, 60, "the restart")
            wait_until(lambda: app.engine.alive() and app.engine.poll_error() is None, 30, "alive")
            step = app.engine.snapshot().step
            wait_until(lambda: app.engine.snapshot().step > step + 100, 30, "ticking")
            wait_until(lambda: "engine failed" not in page.inner_text("body"), 60, "cleared")
            ctx.close()
        recording = read_recording(path)  # what the killed engine wrote stays readable
        assert len(recording.ticks) > 100
    finally:
        app.stop()
