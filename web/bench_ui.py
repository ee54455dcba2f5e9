"""`telehaptics bench --ui`: the server, the engine and a headless Chromium dragging at 20 Hz."""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from scene.config import RobotConfig
from teleop.config import Config, WebConfig
from teleop.engine import EngineConfig
from web.app import TeleopApp
from web.browser import free_port, grab_y_arrow, launch, open_page


def run_ui_bench(robot: str = "panda", seconds: float = 10.0, fifo: bool = True) -> dict[str, Any]:
    """Drags the target with real mouse events at 20 Hz for `seconds` and measures.

    Returns:
        {"engine": {"rate_hz", "period_error_us": {"p50", "p99", "max"}, "late_share",
         "dropped_ticks", "scheduler"}, "graphics_hz", "drag_latency_ms": {"p50", "p99"},
         "seconds", "robot"}.
    """
    from playwright.sync_api import sync_playwright

    if not seconds > 0:
        raise ValueError(f"bench --ui: --seconds must be > 0, got {seconds}")
    config = replace(Config(robot=RobotConfig(name=robot)), web=WebConfig("127.0.0.1", free_port()))
    window = max(2000, round(seconds * 1000))
    app = TeleopApp(config, EngineConfig(stats_window=window, realtime_priority=fifo))
    try:
        with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
            # A small viewport: SwiftShader renders on the CPU, and the page only handles pointer
            # events between frames, so pixels cost drag events.
            context = launch(pw, Path(profile), width=1000, height=560)
            page = open_page(context, app)
            x0, y0 = grab_y_arrow(page, app)
            # Count the page's animation frames: the browser handles pointer events between
            # frames, so its frame rate bounds how many drag updates can reach the server.
            page.evaluate(
                "() => { window.__frames = 0; const f = () => { window.__frames++; "
                "requestAnimationFrame(f); }; requestAnimationFrame(f); }"
            )
            page.mouse.move(x0, y0)
            page.mouse.down()
            start = time.monotonic()
            k = 0
            graphics = []
            while time.monotonic() - start < seconds:
                k += 1
                # +-4 cm along y at 0.25 Hz: a slow, steady operator drag.
                dx = 60.0 * math.sin(2 * math.pi * 0.25 * (time.monotonic() - start))
                page.mouse.move(x0 + dx, y0)
                graphics.append(app.graphics_hz)
                time.sleep(max(0.0, start + k / 20.0 - time.monotonic()))
            snap = app.engine.snapshot()
            browser_fps = page.evaluate("() => window.__frames") / (time.monotonic() - start)
            page.mouse.up()
            context.close()
    finally:
        app.stop()

    return {
        "robot": robot,
        "seconds": seconds,
        "engine": {
            "rate_hz": round(snap.rate_hz, 1),
            "period_error_us": {
                "p50": round(snap.p50_us, 1),
                "p99": round(snap.p99_us, 1),
                "max": round(snap.max_us, 1),
            },
            "late_share": round(snap.late_share, 4),
            "dropped_ticks": snap.dropped,
            "scheduler": app.engine.scheduler,
        },
        "drag_events": app.drag_events,
        "browser_fps": round(browser_fps, 1),
        "graphics_hz": round(sorted(graphics)[len(graphics) // 2], 1) if graphics else 0.0,
        "drag_latency_ms": {
            "p50": round(snap.drag_latency_p50_ms, 1),
            "p99": round(snap.drag_latency_p99_ms, 1),
            "samples": snap.drag_samples,
        },
    }


def ui_table(r: dict[str, Any]) -> str:
    """The UI bench as text."""
    e, lat = r["engine"], r["drag_latency_ms"]
    err = e["period_error_us"]
    lines = [
        f"bench --ui: {r['robot']}, headless Chromium dragging at 20 Hz for {r['seconds']} s",
        f"  engine ({e['scheduler']}): {e['rate_hz']:.1f} Hz, period error p50 "
        f"{err['p50']:.1f} us, p99 {err['p99']:.1f} us, max {err['max']:.1f} us; "
        f"late {100 * e['late_share']:.2f} %, dropped {e['dropped_ticks']}",
        f"  graphics {r['graphics_hz']:.1f} Hz; drag -> slave target latency "
        f"p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms ({lat['samples']} of "
        f"{r['drag_events']} drag events; the page rendered {r['browser_fps']:.1f} frames/s)",
    ]
    return "\n".join(lines)
