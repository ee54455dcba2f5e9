"""`telehaptics bench --ui`: the server, the engine and a headless Chromium dragging the gizmo
with mouse moves at a mouse's rate (60 Hz), sent as an OS sends them: without waiting for the
page to handle each (`web.browser.CdpMouse`)."""

from __future__ import annotations

import math
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from scene.config import RobotConfig
from teleop.bench.loop import SESSION_PRESETS
from teleop.config import Config, WebConfig
from teleop.config_io import apply_overrides
from teleop.engine import EngineConfig
from web.app import GRAPHICS_HZ, TeleopApp
from web.browser import (
    CdpMouse,
    free_port,
    grab_y_arrow,
    launch,
    open_page,
    wait_until,
)

MOUSE_HZ = 60.0  # how often the bench moves the mouse (a real mouse reports 60-125 Hz)
MPC_START_TIMEOUT_S = 120.0  # the hybrid controller's approach to the block, on a loaded host


def _wait_for_mpc(app: TeleopApp, timeout_s: float) -> None:
    """Waits until the engine's MPC solves: from the first contact on (the EKF's stiffness is
    known), the hybrid controller calls it every period; before, it approaches the block."""
    deadline = time.monotonic() + timeout_s
    while not math.isfinite(app.engine.snapshot().stiffness_n_per_m):
        if time.monotonic() > deadline:
            raise RuntimeError(f"bench --ui: the MPC never solved within {timeout_s:.0f} s")
        if app.engine.poll_error() is not None:
            raise RuntimeError(f"bench --ui: the engine failed: {app.engine.error}")
        time.sleep(0.1)


def _sample_ages(app: TeleopApp, stop: threading.Event, ages: list[float]) -> None:
    """The MPC plan's age from the snapshot at 100 Hz (the drag loop waits on the browser)."""
    while not stop.wait(0.01):
        ages.append(app.engine.snapshot().mpc_plan_age_ms)


def _page_metrics(cdp: Any) -> dict[str, float]:
    """Chromium's counters for the page (CDP Performance.getMetrics: TaskDuration, s, ...)."""
    return {m["name"]: float(m["value"]) for m in cdp.send("Performance.getMetrics")["metrics"]}


def run_ui_bench(
    robot: str = "panda",
    seconds: float = 10.0,
    fifo: bool = True,
    session: str = "default",
    mpc_worker: str = "process",
    visuals: str = "auto",
    stream_delay: str = "adaptive",
    graphics_hz: float = GRAPHICS_HZ,
    foxglove: bool = False,
    settings: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Drags the target with real mouse events at 60 Hz for `seconds` and measures.

    Args:
        robot: the slave.
        seconds: the drag's length (the engine's statistics cover it).
        fifo: ask for SCHED_FIFO in the engine.
        session: a key of `teleop.bench.loop.SESSION_PRESETS`; "full" runs 000's MPC, and the
            drag (and the window) starts once the MPC solves, after the approach to the block.
        mpc_worker: where the MPC solves (`EngineConfig.mpc_worker`: "process", "thread", or
            "off": in the tick, the baseline).
        visuals: the page's visual mode (`WebConfig.visuals`: auto, light, full).
        stream_delay: the engine's upsampler (`MasterConfig.stream_delay`: adaptive, fixed).
        graphics_hz: the page's graphics loop rate (`TeleopApp`).
        foxglove: also publish the session live to Foxglove (a loopback port of its own), to
            measure that the engine's rate does not change with it on.
        settings: dotted-key settings applied to the session's config last (`bench --set`).

    Returns:
        {"engine": {"rate_hz", "period_error_us": {"p50", "p99", "max"}, "late_share",
         "dropped_ticks", "scheduler"}, "mpc": {"worker", "solves", "plan_age_ms": {"p50",
         "p99", "samples"}} (session "full"), "graphics_hz", "frame_work_ms" (the loop's
         median frame cost), "browser_fps", "page_main_busy": {"tasks", "script"} (the share of
         the drag's wall time the page's main thread ran tasks, and JavaScript in them),
         "scene_pushes_per_s" (robot, handle, arrow and line updates sent), "visuals",
         "renderer", "drag_latency_ms": {"p50", "p99", "samples", "per_s"}, "drags_forwarded",
         "mouse_moves" (sent), "page_pointer_events_per_s" and "page_pointer_moves" (what
         reached the page: its pointermove events, and the moves coalesced in them),
         "foxglove_frames" (None when off), "seconds", "robot", "session"}.
    """
    from playwright.sync_api import sync_playwright

    if not seconds > 0:
        raise ValueError(f"bench --ui: --seconds must be > 0, got {seconds}")
    if session not in SESSION_PRESETS:
        names = ", ".join(SESSION_PRESETS)
        raise ValueError(f"bench --ui: session {session!r}; use one of {names}")
    web = WebConfig("127.0.0.1", free_port(), visuals=visuals)
    config = replace(Config(robot=RobotConfig(name=robot)), web=web)
    config = apply_overrides(config, dict(SESSION_PRESETS[session]), "bench --ui --session")
    config = apply_overrides(
        config, {"teleop.master.stream_delay": stream_delay}, "bench --ui --stream-delay"
    )
    config = apply_overrides(config, dict(settings or {}), "bench --ui --set")
    controller = config.teleop.controller
    mpc = controller.mode == "hybrid_force" and controller.hybrid.force_law == "mpc"
    window = max(2000, round(seconds * 1000))
    engine = EngineConfig(stats_window=window, realtime_priority=fifo, mpc_worker=mpc_worker)
    app = TeleopApp(config, engine, graphics_hz=graphics_hz, foxglove_port=0 if foxglove else None)
    ages: list[float] = []
    try:
        with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
            # A small viewport: SwiftShader renders on the CPU, and the page only handles pointer
            # events between frames, so pixels cost drag events.
            context = launch(pw, Path(profile), width=1000, height=560, devtools=True)
            page = open_page(context, app)
            if visuals == "auto":  # the page reports its renderer; the server picks by it
                wait_until(lambda: app.renderer, 90.0, "the page to report its WebGL renderer")
            x0, y0 = grab_y_arrow(page, app)
            if mpc:
                _wait_for_mpc(app, MPC_START_TIMEOUT_S)
            # Count the page's animation frames: the browser handles pointer events between
            # frames, so its frame rate bounds how many drag updates can reach the server.
            page.evaluate(
                "() => { window.__frames = 0; const f = () => { window.__frames++; "
                "requestAnimationFrame(f); }; requestAnimationFrame(f); "
                # pointermove events the page dispatched (Chromium aligns them to frames and
                # coalesces the moves between), and the moves in them
                "window.__moves = [0, 0]; window.addEventListener('pointermove', (e) => { "
                "window.__moves[0]++; window.__moves[1] += e.getCoalescedEvents ? Math.max(1, "
                "e.getCoalescedEvents().length) : 1; }, true); }"
            )
            # The page's main thread: the share of wall time it ran tasks (1.0: never idle, so
            # pointer moves wait), and what the server pushed to the scene meanwhile.
            cdp = context.new_cdp_session(page)
            cdp.send("Performance.enable")
            metrics_before = _page_metrics(cdp)
            pushes_before = app.view.scene_pushes + app.view.robot_updates
            # A real mouse's events do not wait for the page: Playwright's mouse.move waits for
            # the renderer's ack (a frame or more), and paced the drag at the page's frame rate.
            mouse = CdpMouse(Path(profile))
            mouse.move(x0, y0)
            mouse.down(x0, y0)
            mouse.wait_acked(30.0)
            page.evaluate("() => { window.__moves = [0, 0]; }")
            stop = threading.Event()
            sampler = threading.Thread(target=_sample_ages, args=(app, stop, ages), daemon=True)
            if mpc:
                sampler.start()
            start = time.monotonic()
            k = 0
            graphics = []
            while time.monotonic() - start < seconds:
                k += 1
                # +-4 cm along y at 0.25 Hz: a slow, steady operator drag.
                dx = 60.0 * math.sin(2 * math.pi * 0.25 * (time.monotonic() - start))
                mouse.move(x0 + dx, y0)
                graphics.append(app.graphics_hz)
                time.sleep(max(0.0, start + k / MOUSE_HZ - time.monotonic()))
            snap = app.engine.snapshot()
            elapsed_s = time.monotonic() - start
            pushes = app.view.scene_pushes + app.view.robot_updates - pushes_before
            metrics = _page_metrics(cdp)
            frame_work = sorted(app.frame_work_ms)
            stop.set()
            if mpc:
                sampler.join()
            browser_fps = page.evaluate("() => window.__frames") / (time.monotonic() - start)
            pointer_events, pointer_moves = page.evaluate("() => window.__moves")
            drawn, renderer, forwarded = app.view.visuals, app.renderer, app.drags_forwarded
            foxglove_frames = None if app.foxglove is None else int(app.foxglove.frames)
            mouse.up(x0, y0)
            mouse.close()
            context.close()
    finally:
        app.stop()

    result: dict[str, Any] = {
        "robot": robot,
        "session": session,
        "seconds": seconds,
        "foxglove_frames": foxglove_frames,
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
        "mouse_moves": k,
        # what reached the page of the moves sent: the pointermove events it dispatched (one a
        # frame at most) and the moves coalesced in them
        "page_pointer_events_per_s": round(pointer_events / elapsed_s, 1),
        "page_pointer_moves": pointer_moves,
        "drag_events": app.drag_events,
        "drags_forwarded": forwarded,
        "browser_fps": round(browser_fps, 1),
        "page_main_busy": {
            key: round((metrics[name] - metrics_before[name]) / elapsed_s, 3)
            for key, name in (("tasks", "TaskDuration"), ("script", "ScriptDuration"))
        },
        "scene_pushes_per_s": round(pushes / elapsed_s, 1),
        "visuals": drawn,
        "renderer": renderer,
        "stream_delay": stream_delay,
        "graphics_hz": round(sorted(graphics)[len(graphics) // 2], 1) if graphics else 0.0,
        "frame_work_ms": round(frame_work[len(frame_work) // 2], 2) if frame_work else math.nan,
        "drag_latency_ms": {
            "p50": round(snap.drag_latency_p50_ms, 1),
            "p99": round(snap.drag_latency_p99_ms, 1),
            "samples": snap.drag_samples,
            # The engine keeps the last 500; the window's rate from the samples it saw in it.
            "per_s": round(min(snap.drag_samples, forwarded) / elapsed_s, 1),
        },
    }
    if mpc:
        finite = sorted(a for a in ages if math.isfinite(a))
        result["mpc"] = {
            "worker": mpc_worker,
            "solves": snap.mpc_solves,
            # sampled at 100 Hz: how old the plan in force is (nan in the tick)
            "plan_age_ms": {
                "p50": round(finite[len(finite) // 2], 2) if finite else math.nan,
                "p99": round(finite[int(0.99 * (len(finite) - 1))], 2) if finite else math.nan,
                "samples": len(finite),
            },
        }
    return result


def ui_table(r: dict[str, Any]) -> str:
    """The UI bench as text."""
    e, lat = r["engine"], r["drag_latency_ms"]
    err = e["period_error_us"]
    lines = [
        f"bench --ui: {r['robot']}, headless Chromium, mouse moves at {MOUSE_HZ:.0f} Hz for "
        f"{r['seconds']} s; visuals {r['visuals']} (renderer: {r['renderer'] or '-'}), "
        f"upsampler {r['stream_delay']}",
        f"  engine ({e['scheduler']}): {e['rate_hz']:.1f} Hz, period error p50 "
        f"{err['p50']:.1f} us, p99 {err['p99']:.1f} us, max {err['max']:.1f} us; "
        f"late {100 * e['late_share']:.2f} %, dropped {e['dropped_ticks']}",
        f"  graphics {r['graphics_hz']:.1f} Hz ({r['frame_work_ms']:.1f} ms a frame); "
        "drag -> slave target latency "
        f"p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms ({lat['samples']} of "
        f"{r['drag_events']} drag events; the page rendered {r['browser_fps']:.1f} frames/s)",
    ]
    if "mpc" in r:
        m = r["mpc"]
        if m["worker"] == "off":
            lines.append("  MPC in the tick")
        else:
            lines.append(
                f"  MPC off the tick (worker {m['worker']}): {m['solves']} solves; plan age p50 "
                f"{m['plan_age_ms']['p50']:.1f} ms, p99 {m['plan_age_ms']['p99']:.1f} ms"
            )
    return "\n".join(lines)
