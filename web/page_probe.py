"""`python -m web.page_probe`: what a viser page costs in headless Chromium, scene by scene.

Issue 20's question: is the page's frame rate on this host set by what the project draws, or by
the host (SwiftShader WebGL on the CPU)? The same Chromium, viewport and flags as `bench --ui`
(web.browser.launch, 1000x560) open one of:

- `bare`: a ViserServer with nothing added;
- `grid`: bare plus a grid and the light mode's lights (no shadows, no environment map);
- `static`: the project's scene (SceneView in light mode: the robot's collision meshes, table,
  block, gizmo, arrows) and the scan's point cloud, in a bare ViserServer: no engine runs;
- `session`: TeleopApp with its engine, as `bench --ui` runs it.

viser renders on demand (a push opens a 250 ms window of frames), so an unchanged page renders
~1 frame a second; `--force push` moves a tiny sphere from the server at 20 Hz, which keeps the
page rendering every frame it can (what a drag does). The page counts its animation frames,
the frames that drew (WebGL draw calls in them) and the draw calls (an init script).

`--drag awaited|cdp` (session only) drags the gizmo at 60 Hz: `awaited` as `bench --ui` did
(Playwright's mouse.move, which waits for the page's ack), `cdp` sends the same moves over a
second DevTools connection without waiting (as an OS delivers a mouse), and counts what
reached the server.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import viser

from web.browser import (
    CdpMouse,
    free_port,
    grab_y_arrow,
    launch,
    open_page,
    wait_until,
)

SCENES = ("bare", "grid", "static", "session")
WIDTH_PX, HEIGHT_PX = 1000, 560  # bench --ui's viewport
PUSH_HZ = 20.0
MOUSE_HZ = 60.0

# Counts animation frames, frames with WebGL draw calls, draw calls and pointer moves.
COUNTERS_JS = """
(() => {
  const c = {raf: 0, drawn: 0, draws: 0, moves: 0, coalesced: 0, updates: 0};
  let pending = 0;
  for (const C of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!C) continue;
    for (const m of ['drawElements', 'drawArrays', 'drawElementsInstanced',
                     'drawArraysInstanced', 'drawRangeElements']) {
      const f = C.prototype[m];
      if (!f) continue;
      C.prototype[m] = function (...a) { pending++; return f.apply(this, a); };
    }
  }
  const tick = () => {
    c.raf++;
    if (pending) { c.drawn++; c.draws += pending; pending = 0; }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
  window.addEventListener('pointermove', (e) => {
    c.moves++;
    c.coalesced += e.getCoalescedEvents ? Math.max(1, e.getCoalescedEvents().length) : 1;
  }, true);
  // What the page sends its server: gizmo updates go to viser's websocket worker.
  c.updates = 0;
  const post = Worker.prototype.postMessage;
  Worker.prototype.postMessage = function (m, ...rest) {
    if (m && m.type === 'send' && m.message &&
        m.message.type === 'TransformControlsUpdateMessage') c.updates++;
    return post.call(this, m, ...rest);
  };
  window.__probe = c;
})();
"""


def _loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _proc_table() -> dict[int, tuple[int, float, str]]:
    """pid -> (parent pid, CPU seconds (user + system), command line) from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    table = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
        table[int(entry.name)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick, cmd)
    return table


def _cpu_by_group() -> dict[str, float]:
    """CPU seconds (user + system) so far of this process and its descendants, by role: the
    server (this process: viser and the graphics loop), the engine and its workers (python
    children), Playwright's driver, and Chromium's GPU process (SwiftShader), renderers and
    the rest of the browser."""
    table = _proc_table()
    me = os.getpid()
    ours = {me}
    for _ in range(8):  # descendants, a generation a pass
        ours |= {pid for pid, (ppid, _, _) in table.items() if ppid in ours}
    groups: dict[str, float] = {}
    for pid in ours & table.keys():
        _, cpu_s, cmd = table[pid]
        if pid == me:
            group = "server"
        elif "--type=gpu-process" in cmd:
            group = "chromium_gpu"
        elif "--type=renderer" in cmd:
            group = "chromium_renderer"
        elif "chromium" in cmd or "chrome" in cmd:
            group = "chromium_other"
        elif "node" in cmd or "playwright" in cmd:
            group = "playwright"
        else:
            group = "engine"
        groups[group] = groups.get(group, 0.0) + cpu_s
    return groups


class _Pusher:
    """Moves a tiny sphere from the server at `PUSH_HZ` (every push makes the page render)."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.node = server.scene.add_icosphere("/probe_tick", radius=0.001, color=(0, 0, 0))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k = 0
        while not self._stop.wait(1.0 / PUSH_HZ):
            k += 1
            self.node.position = (0.0, 0.0, -1.0 - 1e-3 * (k % 2))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


DROPPABLE = ("cloud", "table", "block", "robot", "gizmo", "arrows")


def _static_scene(
    server: viser.ViserServer,
    cloud_path: Path,
    drop: tuple[str, ...],
    cloud_every: int = 0,
    cloud_shape: str = "rounded",
) -> None:
    """The project's light scene and a saved scan cloud in `server` (no engine), less the
    parts named in `drop`."""
    from teleop.config import Config
    from web.app import DEFAULT_ASPECT, DEFAULT_FOV_RAD
    from web.drawing import SceneView, cloud_colours, cloud_for_visuals, frame_view

    view = SceneView(server, Config(), lambda _: None, "light")
    position, look_at = frame_view(view.workspace_world_m, DEFAULT_FOV_RAD, DEFAULT_ASPECT)
    server.initial_camera.position = tuple(position)  # TeleopApp's first view
    server.initial_camera.look_at = tuple(look_at)
    with np.load(cloud_path) as data:
        points, labels = data["points"], data["labels"]
        names = [str(n) for n in data["label_materials"]]
    # the page shows the cloud as the session does
    colours = cloud_colours(points.astype(float), labels, names, "height")
    # As the session draws it (light: a subsample), unless --cloud-every asks for a stride.
    mode = "light" if cloud_every == 0 else "full"
    points, colours, size_m = cloud_for_visuals(points, colours, mode)
    points, colours = points[:: max(cloud_every, 1)], colours[:: max(cloud_every, 1)]
    if "cloud" not in drop:
        server.scene.add_point_cloud(
            "/scan/cloud",
            points,
            colours,
            point_size=size_m,
            point_shape=cloud_shape,  # type: ignore[arg-type]
        )
    if "table" in drop:  # SceneView keeps no handle: replaced by an empty frame, removed
        server.scene.add_frame("/world/table", show_axes=False).remove()
    if "block" in drop:
        for node in view.object_nodes.values():
            node.remove()
    if "robot" in drop:
        view.remove_robot()
    if "gizmo" in drop:
        view.target.remove()
    if "arrows" in drop:
        for node in (
            view.contact_arrow,
            view.normal_arrow,
            view.feedback_arrow,
            view.offset_line,
            view.handle,
            view.fault_ghost,
        ):
            node.remove()


def save_scan_cloud(path: Path, timeout_s: float = 180.0) -> int:
    """Runs the session until its first scan and saves the cloud the page shows."""
    from teleop.config import Config, WebConfig
    from teleop.engine import EngineConfig
    from teleop.engine.scan_worker import load_cloud
    from web.app import TeleopApp

    config = replace(Config(), web=WebConfig("127.0.0.1", free_port()))
    app = TeleopApp(config, EngineConfig(realtime_priority=False))
    try:
        scan = wait_until(lambda: app.engine.scan, timeout_s, "the first scan")
        points, labels = load_cloud(scan.path)
        label_materials = [scan.materials.get(n, "") for n in scan.label_names]
        np.savez(path, points=points, labels=labels, label_materials=np.array(label_materials))
        return int(points.shape[0])
    finally:
        app.stop()


def _counters(page: Any) -> dict[str, float]:
    return dict(page.evaluate("() => ({...window.__probe})"))


def probe(
    scene: str,
    seconds: float,
    dpr: float,
    force: str,
    drag: str,
    cloud_path: Path,
    graphics_hz: float = 60.0,
    drop: tuple[str, ...] = (),
    cloud_every: int = 0,
    cloud_shape: str = "rounded",
    settle_s: float = 8.0,
) -> dict[str, Any]:
    """Opens `scene` at `?fixedDpr=dpr` and counts the page's frames for `seconds`."""
    from playwright.sync_api import sync_playwright

    app: Any = None
    server: viser.ViserServer | None = None
    pusher: _Pusher | None = None
    result: dict[str, Any] = {
        "scene": scene,
        "dpr": dpr,
        "force": force,
        "drag": drag,
        "drop": list(drop),
    }
    if scene == "static":
        result["cloud"] = {"every": cloud_every, "shape": cloud_shape}
    try:
        if scene == "session":
            from teleop.config import Config, WebConfig
            from teleop.engine import EngineConfig
            from web.app import TeleopApp

            config = replace(Config(), web=WebConfig("127.0.0.1", free_port()))
            app = TeleopApp(config, EngineConfig(realtime_priority=False), graphics_hz=graphics_hz)
            server, port = app.server, config.web.port
        else:
            port = free_port()
            with contextlib.redirect_stdout(sys.stderr):
                server = viser.ViserServer(host="127.0.0.1", port=port)
            server.scene.set_up_direction("+z")
            if scene in ("grid", "static"):
                server.scene.configure_default_lights(enabled=True, cast_shadow=False)
                server.scene.configure_environment_map(None)
            if scene == "grid":
                server.scene.add_grid("/grid", width=2.0, height=2.0)
            if scene == "static":
                _static_scene(server, cloud_path, drop, cloud_every, cloud_shape)
        with sync_playwright() as pw, tempfile.TemporaryDirectory() as tmp:
            profile = Path(tmp)
            context = launch(pw, profile, width=WIDTH_PX, height=HEIGHT_PX, devtools=drag == "cdp")
            page = context.pages[0] if context.pages else context.new_page()
            page.add_init_script(COUNTERS_JS)
            query = f"?fixedDpr={dpr:g}"
            if app is not None:
                page = open_page(context, app, query=query, page=page)
            else:
                page.goto(f"http://127.0.0.1:{port}/{query}")
                page.wait_for_selector("canvas", timeout=90_000)
                wait_until(lambda: server.get_clients(), 90.0, "the browser to connect")
                # the scene's messages, first renders and one-off work (the bare page's default
                # environment map is prefiltered once: seconds on SwiftShader)
                page.wait_for_timeout(1000 * settle_s)
            cdp_mouse = CdpMouse(profile) if drag == "cdp" else None
            if force == "push":
                pusher = _Pusher(server)
            x0 = y0 = 0.0
            if drag != "none":
                x0, y0 = grab_y_arrow(page, app)
                if cdp_mouse is not None:
                    cdp_mouse.move(x0, y0)
                    cdp_mouse.down(x0, y0)
                else:
                    page.mouse.move(x0, y0)
                    page.mouse.down()
                page.wait_for_timeout(500)
            before = _counters(page)
            drags_before = (app.drag_events, app.drags_forwarded) if app is not None else (0, 0)
            load_before = _loadavg()
            cpu_before = _cpu_by_group()
            start = time.monotonic()
            k = 0
            while time.monotonic() - start < seconds:
                if drag != "none":
                    k += 1
                    dx = 60.0 * math.sin(2 * math.pi * 0.25 * (time.monotonic() - start))
                    if cdp_mouse is not None:
                        cdp_mouse.move(x0 + dx, y0)
                    else:
                        page.mouse.move(x0 + dx, y0)
                    time.sleep(max(0.0, start + k / MOUSE_HZ - time.monotonic()))
                else:
                    time.sleep(0.1)
            elapsed = time.monotonic() - start
            cpu_after = _cpu_by_group()
            after = _counters(page)
            result["cpu_cores"] = {
                g: round((cpu_after[g] - cpu_before.get(g, 0.0)) / elapsed, 2) for g in cpu_after
            }
            if app is not None:
                snap = app.engine.snapshot()
                events = app.drag_events - drags_before[0]
                result["drag_events_per_s"] = round(events / elapsed, 1)
                result["drags_forwarded_per_s"] = round(
                    (app.drags_forwarded - drags_before[1]) / elapsed, 1
                )
                result["drag_latency_ms"] = {
                    "p50": round(snap.drag_latency_p50_ms, 1),
                    "p99": round(snap.drag_latency_p99_ms, 1),
                    "samples": snap.drag_samples,
                }
                result["visuals"] = app.view.visuals
            if cdp_mouse is not None:
                cdp_mouse.up(x0, y0)
                result["cdp_moves_sent"] = k
                result["cdp_acked"] = cdp_mouse.acked
                cdp_mouse.close()
            elif drag == "awaited":
                page.mouse.up()
                result["mouse_moves"] = k
            context.close()
    finally:
        if pusher is not None:
            pusher.stop()
        if app is not None:
            app.stop()
        elif server is not None:
            with contextlib.redirect_stdout(sys.stderr):
                server.stop()
    d = {key: after[key] - before[key] for key in after}
    result.update(
        {
            "seconds": round(elapsed, 2),
            "raf_per_s": round(d["raf"] / elapsed, 1),
            "drawn_fps": round(d["drawn"] / elapsed, 1),
            "draws_per_frame": round(d["draws"] / d["drawn"], 1) if d["drawn"] else 0.0,
            "pointermoves_per_s": round(d["moves"] / elapsed, 1),
            "coalesced_moves_per_s": round(d["coalesced"] / elapsed, 1),
            "gizmo_updates_sent_per_s": round(d["updates"] / elapsed, 1),
            "loadavg_before": load_before,
            "loadavg_after": _loadavg(),
        }
    )
    return result


def main(argv: list[str] | None = None) -> None:
    """The probe's command line (prints one JSON object)."""
    p = argparse.ArgumentParser(prog="python -m web.page_probe", description=__doc__)
    p.add_argument("--scene", choices=SCENES, default="bare")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--dpr", type=float, default=0.5, help="viser's ?fixedDpr")
    p.add_argument("--force", choices=("push", "none"), default="push")
    p.add_argument("--drag", choices=("none", "awaited", "cdp"), default="none")
    p.add_argument("--cloud", type=Path, default=Path(tempfile.gettempdir()) / "th_cloud.npz")
    p.add_argument("--drop", default="", help=f"static: parts left out ({', '.join(DROPPABLE)})")
    p.add_argument(
        "--cloud-every",
        type=int,
        default=0,
        help="static: every n-th scan point (1: all of them; 0: as the light session draws it)",
    )
    p.add_argument("--cloud-shape", default="rounded", help="static: the points' shape")
    p.add_argument("--settle-s", type=float, default=8.0, help="wait before counting")
    p.add_argument("--graphics-hz", type=float, default=60.0, help="session: the loop's rate")
    p.add_argument("--json", action="store_true", help="print JSON (the only output)")
    args = p.parse_args(argv)
    if args.drag != "none" and args.scene != "session":
        p.error("--drag needs --scene session (the gizmo is the session's)")
    drop = tuple(x for x in args.drop.split(",") if x)
    if any(x not in DROPPABLE for x in drop) or (drop and args.scene != "static"):
        p.error(f"--drop: static only, of {', '.join(DROPPABLE)}")
    # viser logs its connections on stdout: stdout keeps the one JSON object
    with contextlib.redirect_stdout(sys.stderr):
        r = _run(args, drop)
    print(json.dumps(r) if args.json else json.dumps(r, indent=1))


def _run(args: argparse.Namespace, drop: tuple[str, ...]) -> dict[str, Any]:
    """The probe for parsed arguments (saving the scan cloud first where it is missing)."""
    if args.scene == "static" and not args.cloud.exists():
        save_scan_cloud(args.cloud)
    return probe(
        args.scene,
        args.seconds,
        args.dpr,
        args.force,
        args.drag,
        args.cloud,
        args.graphics_hz,
        drop,
        args.cloud_every,
        args.cloud_shape,
        args.settle_s,
    )


if __name__ == "__main__":
    main()
