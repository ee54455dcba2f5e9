"""The browser teleop session: a viser page in front of the haptic engine process.

Threads and processes: the engine runs `Session.step` at 1 kHz in its own process
(`teleop.engine`); this process runs viser and one graphics loop (30-60 Hz) that reads the
engine's latest snapshot and updates the page. viser callbacks only record intent (the latest
drag target, a GUI command in a queue); the loop forwards it to the engine, so no callback ever
touches physics. A drag wakes the loop, which forwards it at once (not at its next frame).
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import viser

from scene.config import RobotConfig
from scene.world import layout_for, preset_boxes
from teleop.config import Config
from teleop.engine import (
    Command,
    Engine,
    EngineConfig,
    EngineSnapshot,
    MasterTarget,
    SendEvent,
    Set,
    Target,
)
from teleop.events import AddObstacle
from web.access import LOOPBACK, Access
from web.drawing import CLOUD_COLOURS, SceneView, cloud_colours, frame_view, visuals_for
from web.panels import (
    AddObstacleBesideTool,
    ChoosePreset,
    ChooseRobot,
    Intent,
    Panels,
    Play,
    Playable,
    PlayFile,
    Recolour,
    ReportRenderer,
    RestartEngine,
    SetVisuals,
    load_playable,
)

__all__ = [
    "CLOUD_COLOURS",
    "LOOPBACK",
    "Playable",
    "TeleopApp",
    "cloud_colours",
    "load_playable",
]

GRAPHICS_HZ = 60.0  # 003 reports > 57 Hz; the loop runs slower only where a frame costs more
TARGET_HZ = 20.0  # the keep-alive: the target is sent at least this often while one controls
DEFAULT_FOV_RAD = 0.873  # viser's initial vertical field of view (50 deg)
DEFAULT_ASPECT = 16 / 10
PLOT_SECONDS = 5.0
PLOT_HZ = 10.0
OBSTACLE_SIZE_M = (0.04, 0.04, 0.04)


class TeleopApp:
    """The viser app: owns the server, the engine process and the graphics loop.

    Args:
        config: the session's configuration (`config.web` gives host and port).
        engine: the engine process's settings.
        foxglove_port: also publish the session live to Foxglove on this loopback port (0: any
            free one; `web.foxglove_live`); None: not.
        graphics_hz: the graphics loop's rate (it runs slower where a frame costs more).
    """

    def __init__(
        self,
        config: Config,
        engine: EngineConfig | None = None,
        foxglove_port: int | None = None,
        graphics_hz: float = GRAPHICS_HZ,
    ) -> None:
        if not 1.0 <= graphics_hz <= 240.0:
            raise ValueError(f"teleop app: graphics_hz must be in [1, 240], got {graphics_hz}")
        self.graphics_target_hz = graphics_hz
        self.notice = ""  # the last message for the status line (a file played, an error)
        # Off loopback a client must show the token (printed on start) before it may take
        # control; on loopback the first client controls.
        self.access = Access(config.web.host, config.web.port, self._set_notice)
        self.config = config
        self.intent = Intent()
        self._stop = threading.Event()
        self.graphics_hz = 0.0
        self.frame_work_ms: deque[float] = deque(maxlen=600)  # what each frame cost the loop
        self.drag_events = 0
        self.drags_forwarded = 0  # drags sent to the engine as they arrived
        self._drag_ready = threading.Event()  # set by a drag: the loop wakes and forwards it
        self.renderer: str | None = None  # the WebGL renderer the page last reported
        self.loop_errors = 0  # exceptions the graphics loop caught (and showed)
        self._obstacles = 0
        self._engine_config = engine
        self.engine = Engine(config, engine)
        self.engine_restarts = 0
        # viser prints its banner on stdout; headless commands keep stdout for their JSON.
        with contextlib.redirect_stdout(sys.stderr):
            self.server = viser.ViserServer(host=config.web.host, port=config.web.port)
        self.server.scene.set_up_direction("+z")
        self._history: deque[tuple[float, ...]] = deque(maxlen=round(PLOT_SECONDS * PLOT_HZ))
        self.visuals_requested = config.web.visuals
        visuals = visuals_for(self.visuals_requested, None)
        self.view = SceneView(self.server, config, self._on_drag, visuals)
        position, look_at = frame_view(self.view.workspace_world_m, DEFAULT_FOV_RAD, DEFAULT_ASPECT)
        self.server.initial_camera.position = tuple(position)
        self.server.initial_camera.look_at = tuple(look_at)
        self.panels = Panels(
            self.server.gui,
            config,
            self._object_names(config),
            self.intent.commands.put,
            self.access.guard,
            self.access.take_control,
            self._frame_client,
            visuals,
        )
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self.access.disconnect)
        # A scripted session playing into the page, and its start on the engine's simulated
        # clock (None until the first forward reads it).
        self._script: Any = None
        self._script_start: float | None = None
        self._script_events: list[tuple[float, Any]] = []
        # The one decoder of the page's own intents (engine commands are forwarded as they are).
        self._intent_handlers: dict[type, Callable[[Any, float], None]] = {
            ChooseRobot: self._on_choose_robot,
            ChoosePreset: self._on_choose_preset,
            AddObstacleBesideTool: self._on_add_obstacle,
            Recolour: self._on_recolour,
            Play: self._on_play,
            PlayFile: self._on_play_file,
            RestartEngine: self._on_restart,
            ReportRenderer: self._on_renderer,
            SetVisuals: self._on_set_visuals,
        }
        self._thread = threading.Thread(target=self._loop, name="graphics", daemon=True)
        self._thread.start()
        self.foxglove: Any = None
        if foxglove_port is not None:
            from web.foxglove_live import FoxgloveLive

            try:
                self.foxglove = FoxgloveLive(self, foxglove_port)
            except Exception:  # a taken port: nothing started here may outlive the error
                self.stop()
                raise

    # -- what tests and benches read ------------------------------------------------------

    @property
    def token(self) -> str | None:
        """What a client must type before it may take control (None on loopback)."""
        return self.access.token

    @property
    def refused_gui(self) -> int:
        """GUI commands refused from clients without control (and wrong tokens)."""
        return self.access.refused

    @property
    def anchor(self) -> npt.NDArray[np.float64]:
        """(3,) the tool's home position, where the gizmo starts (world frame)."""
        return self.view.anchor

    @property
    def target(self) -> Any:
        """The gizmo the operator drags."""
        return self.view.target

    @property
    def handle(self) -> Any:
        """The master handle's node."""
        return self.view.handle

    @property
    def cloud_version(self) -> int:
        """The scan version the page shows."""
        return self.view.cloud_version

    @property
    def cloud_pushes(self) -> int:
        """Clouds pushed to the page."""
        return self.view.cloud_pushes

    @property
    def status(self) -> Any:
        """The status line's markdown node."""
        return self.panels.status

    @property
    def restart_button(self) -> Any:
        """The Restart engine button (shown after a failure)."""
        return self.panels.restart_button

    def _set_notice(self, text: str) -> None:
        self.notice = text

    def play(self, script: Any) -> None:
        """Plays a scripted session's master path and events into the page (instead of drags)."""
        self.intent.commands.put(Play(script))

    def _object_names(self, config: Config) -> tuple[str, ...]:
        """The preset's object names (for the material and friction panels)."""
        layout = layout_for(self.view.robot, config.scene)
        return tuple(spec.name for spec in preset_boxes(layout, config.scene))

    # -- callbacks: record intent only ------------------------------------------------------

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self._frame_client(client)
        self.access.connect(client)

    def _frame_client(self, client: Any) -> None:
        """Points a client's camera at the workspace (robot, block and tool): the first view and
        the View button's (a client's own camera: no physics involved)."""
        camera = getattr(client, "camera", None)
        if camera is None:
            return
        try:
            fov, aspect = float(camera.fov), float(camera.aspect)
        except (AttributeError, TypeError, ValueError):
            fov, aspect = DEFAULT_FOV_RAD, DEFAULT_ASPECT
        if not (0.1 < fov < 3.0 and 0.1 < aspect < 10.0):
            fov, aspect = DEFAULT_FOV_RAD, DEFAULT_ASPECT
        position, look_at = frame_view(self.view.workspace_world_m, fov, aspect)
        camera.position = tuple(position)
        camera.look_at = tuple(look_at)

    def _on_drag(self, event: Any) -> None:
        if not self.access.controls(getattr(event, "client", None)):
            return  # watchers cannot drive
        with self.intent.lock:
            self.intent.target_world_m = np.array(self.target.position, dtype=float)
            self.intent.target_time = time.monotonic()
            self.drag_events += 1
        self._drag_ready.set()

    # -- the graphics loop ------------------------------------------------------------------

    def _forward(self, now: float, last_sent: float) -> float:
        """Commands and the drag target to the engine; returns when the target was last sent."""
        if self.engine.poll_error() is not None:
            # The status line shows the engine's error; only a restart is worth taking now.
            while True:
                try:
                    item = self.intent.commands.get_nowait()
                except queue.Empty:
                    return last_sent
                if isinstance(item, RestartEngine):
                    self._restart_engine()
                    return last_sent
        while True:
            try:
                item = self.intent.commands.get_nowait()
            except queue.Empty:
                break
            handler = self._intent_handlers.get(type(item))
            if handler is not None:
                handler(item, now)
            else:
                self.engine.send(cast(Command, item))  # an engine command, as it is
        return self._send_target(now, last_sent)

    def _send_target(self, now: float, last_sent: float) -> float:
        """The drag target to the engine: at once when a drag arrived, else at 20 Hz as a
        keep-alive; returns when the target was last sent."""
        if self._script is not None:
            return self._forward_script(now) if now - last_sent >= 1.0 / TARGET_HZ else last_sent
        with self.intent.lock:
            fresh = self.intent.target_time is not None
            if not fresh and now - last_sent < 1.0 / TARGET_HZ:
                return last_sent
            target = self.intent.target_world_m
            event_time, self.intent.target_time = self.intent.target_time, None
        if self.access.controller is None:
            return last_sent
        # Sent while a client controls, moved or not: silence means input lost. Where the
        # gizmo is, in the world: the engine maps it with its own mapping.
        world = target if target is not None else self.anchor
        self.engine.send(Target(tuple(float(x) for x in world), event_time))
        if fresh:
            self.drags_forwarded += 1
        return now

    def _on_choose_robot(self, item: ChooseRobot, now: float) -> None:
        self.engine.scan = None  # the old scene's cloud; the rebuilt engine scans anew
        self.engine.switch_robot(item.name)
        self.config = replace(self.config, robot=RobotConfig(name=item.name))
        self._rebuild_scene()

    def _on_choose_preset(self, item: ChoosePreset, now: float) -> None:
        self.engine.scan = None
        self.engine.send(Set({"scene.preset": item.preset}))
        self.config = replace(self.config, scene=replace(self.config.scene, preset=item.preset))
        self._rebuild_scene()

    def _rebuild_scene(self) -> None:
        """The scene drawn again for the page's config (a new robot or preset)."""
        self.view.build(self.config)
        self.panels.object_dropdown.options = self._object_names(self.config)
        with self.intent.lock:
            self.intent.target_world_m = None

    def _on_add_obstacle(self, item: AddObstacleBesideTool, now: float) -> None:
        self.engine.send(SendEvent(self._next_obstacle()))

    def _on_recolour(self, item: Recolour, now: float) -> None:
        self.view.cloud_version = 0  # pushed again by the next pass, in the new colours

    def _on_play(self, item: Play, now: float) -> None:
        self._script, self._script_start = item.playable, None
        self._script_events = sorted(item.playable.events, key=lambda te: te[0])

    def _on_play_file(self, item: PlayFile, now: float) -> None:
        try:
            playable = load_playable(item.path)
        except ValueError as err:  # a bad file is reported in the page, nothing stops
            self.notice = f"cannot play {item.path}: {err}"
            return
        self._on_play(Play(playable), now)

    def _on_renderer(self, item: ReportRenderer, now: float) -> None:
        self.renderer = item.renderer
        self._apply_visuals()

    def _on_set_visuals(self, item: SetVisuals, now: float) -> None:
        self.visuals_requested = item.visuals
        self._apply_visuals()

    def _apply_visuals(self) -> None:
        """The robot drawn in the mode the request and the page's renderer call for."""
        mode = visuals_for(self.visuals_requested, self.renderer)
        q = self.engine.snapshot().joints_rad
        if q.shape != (self.view.robot.nq,):
            q = self.view.robot.home_q_rad
        if self.view.set_visuals(mode, q):
            self.notice = f"visuals: {mode} (renderer {self.renderer or 'not reported'})"
        self.panels.visuals_md.content = (
            f"drawn: {mode} (renderer: {self.renderer or 'not reported yet'})"
        )

    def _on_restart(self, item: RestartEngine, now: float) -> None:
        pass  # only taken after a failure (above)

    def _restart_engine(self) -> None:
        """A fresh engine process with the page's current settings (the failed one is reaped;
        a recording it was writing stays readable up to its last flushed second)."""
        self.engine.stop()
        self.engine = Engine(self.config, self._engine_config)
        self.engine_restarts += 1
        self.view.cloud_version = 0
        self.notice = f"engine restarted ({self.engine_restarts})"
        with self.intent.lock:
            self.intent.target_world_m = None

    def _next_obstacle(self) -> AddObstacle:
        """An obstacle event: a steel cube on the block, 7 cm beside the tool (along +y,
        alternating sides), where the next slide will meet it."""
        self._obstacles += 1
        tool = self.engine.snapshot().tool_world_m
        layout = layout_for(self.view.robot, self.config.scene)
        side = 1.0 if self._obstacles % 2 else -1.0
        size = OBSTACLE_SIZE_M
        center = (
            float(tool[0]),
            float(tool[1]) + side * 0.07,
            layout.block_top_z_m + 0.5 * size[2],
        )
        return AddObstacle(f"obstacle_{self._obstacles}", center, size, "steel")

    def _push_cloud(self) -> None:
        """Pushes the latest scan's cloud (only when it changed) and draws new obstacles."""
        scan = self.engine.scan
        view = self.view
        if scan is None or scan.version == view.cloud_version:
            return
        try:
            panels = self.panels
            failure = view.show_scan(scan, panels.show_cloud.value, panels.colour_dropdown.value)
            if failure:
                self.notice = failure
        finally:
            # Set once the push is done (a reader that sees the version sees the cloud); a
            # scan that failed to show is not retried every frame.
            view.cloud_version = scan.version

    def _forward_script(self, now: float) -> float:
        """The playing script's target (and due events) at 20 Hz, as a browser would send them
        (its path is in the master frame already). The script's clock is the engine's simulated
        time, not the page's wall clock: an engine that starts late (compiling its kernels) or
        runs behind real time on a loaded host plays the script slower instead of skipping the
        part it had no ticks for."""
        sim_t_s = self.engine.snapshot().t_s
        if self._script_start is None or sim_t_s < self._script_start:  # started, or restarted
            self._script_start = sim_t_s
        t = sim_t_s - self._script_start
        while self._script_events and self._script_events[0][0] <= t:
            self.engine.send(SendEvent(self._script_events.pop(0)[1]))
        master_m = self._script.master_path.target_m(t)
        self.engine.send(MasterTarget(tuple(float(x) for x in master_m)))
        if t > self._script.duration_s:
            self.notice = f"played {self._script.name}"
            self._script = None  # done: the drag target drives again
        return now

    def _status(self, snap: EngineSnapshot) -> str:
        """The status line: the session's state, the loop's timing, contact, safety, scans."""
        held = "HELD (no input)" if snap.held else ("clutch" if snap.clutched else "following")
        error = self.engine.poll_error()
        lines = [
            f"**{self.config.robot.name}**, {held}",
            f"physics {snap.rate_hz:.0f} Hz, p99 period error {snap.p99_us:.0f} us, "
            f"dropped {snap.dropped:.0f}; graphics {self.graphics_hz:.0f} Hz",
            f"contact: {snap.model or '-'}, normal {snap.normal_force_n:.2f} N, "
            f"penetration {1e3 * snap.penetration_m:.2f} mm",
        ]
        lines += self._safety_status(snap)
        lines.append(self._scan_status(snap))
        if snap.controller_mode == "hybrid_force":
            est = float(np.linalg.norm(snap.estimated_force_world_n))
            true = float(np.linalg.norm(snap.contact_force_world_n))
            line = (
                f"normal-force assist: F_d {self.panels.fd_slider.value:g} N; contact force "
                f"estimated {est:.1f} N, true {true:.1f} N"
            )
            k = snap.stiffness_n_per_m
            if np.isfinite(k):
                line += f"; stiffness {k:.0f} +- {snap.stiffness_std_n_per_m:.0f} N/m (EKF)"
            if np.isfinite(snap.mpc_plan_age_ms):  # 000's MPC off the tick: its latest plan
                line += f"; MPC plan {snap.mpc_plan_age_ms:.1f} ms old ({snap.mpc_solves} solves)"
            lines.append(line)
        lines.append(self._latency_status(snap))
        if snap.recognition:
            lines.append(self._recognition_status(snap))
        if snap.recording:
            lines.append(f"recording to `{self.engine.recording_path or '?'}`")
        if self._script is not None:
            lines.append(f"playing {self._script.name}")
        if self.engine.rejected:
            last = self.engine.rejected[-1]
            lines.append(f"refused {last.command}: {last.error}")
        if self.notice:
            lines.append(self.notice)
        if error:
            lines.append(f"**engine failed:** `{error.splitlines()[-1]}` (press Restart engine)")
        return "  \n".join(lines)

    @staticmethod
    def _safety_status(snap: EngineSnapshot) -> list[str]:
        """The fault state by tier (teleop/control/faults.py) and the limits' counters."""
        lines = []
        if snap.faulted:
            lines.append(
                f"**FAULT (hold): host stall ({snap.last_stall_ms:.0f} ms), the slave holds.** "
                f"Bring the master back to the held pose ({1e3 * snap.resume_distance_m:.0f} mm "
                "away), or wait: it re-anchors on its own"
            )
        elif snap.fault_tier == "late_tick":
            lines.append(
                f"late tick: host stall of {snap.last_stall_ms:.0f} ms ridden through (the "
                "feedback dipped, the slave caught up at its speed limit)"
            )
        elif snap.fault_tier == "reanchor":
            lines.append("re-anchored: the hold timed out; the master was re-anchored where it is")
        names = ("joint", "speed", "torque", "box", "force cap")
        counts = ", ".join(f"{n} {h}" for n, h in zip(names, snap.limit_hits, strict=True))
        late, held, reanchored = snap.faults_by_tier
        faults = (
            f"{snap.faults} faults (late ticks {late}, holds {held}, re-anchored {reanchored}; "
            f"{snap.stalls} stalls seen)"
        )
        lines.append(f"safety: {faults}; limits hit: {counts}")
        return lines

    @staticmethod
    def _latency_status(snap: EngineSnapshot) -> str:
        """The measured browser-to-engine latency (a drag event until the slave's target takes
        it), beside the network's emulated round trip and its measured one-way delay."""
        if snap.drag_samples:
            measured = (
                f"browser to engine p50 {snap.drag_latency_p50_ms:.1f} ms, "
                f"p99 {snap.drag_latency_p99_ms:.1f} ms ({snap.drag_samples} drags)"
            )
        else:
            measured = "browser to engine - (no drag yet)"
        if not snap.network:
            return f"latency: {measured}; network off (wired directly)"
        return (
            f"latency: {measured}; network emulated round trip "
            f"{snap.network_round_trip_ms:.0f} ms, measured one way "
            f"{snap.network_delay_ms:.1f} ms (mean), {snap.packets_lost} packets lost"
        )

    @staticmethod
    def _recognition_status(snap: EngineSnapshot) -> str:
        """The live classifier's line: the material it names, how sure, how fast."""
        latency = (
            f"{snap.surface_latency_ms:.2f} ms (p99 {snap.surface_latency_p99_ms:.2f} ms), "
            f"{snap.surface_predictions} predictions"
        )
        if not snap.surface_material:
            return f"surface recognition: - (not sliding on a surface); last {latency}"
        return (
            f"surface recognition: **{snap.surface_material}** "
            f"{100 * snap.surface_probability:.0f} %; {latency}"
        )

    def _scan_status(self, snap: EngineSnapshot) -> str:
        """The surface line: which surface renders, the scan behind it, and scan failures."""
        mode = snap.surface_mode
        scan = self.engine.scan
        line = f"haptic surface: {mode}"
        if mode != "simulation":
            line += f" v{snap.surface_version}, swap {snap.swap_ms:.1f} ms"
        if scan is not None:
            total = scan.timings_s.get("total", 0.0)
            line += (
                f"; scan {scan.version}: {scan.points} points, "
                f"{scan.triangles} triangles, reconstructed in {total:.2f} s"
            )
        if snap.scan_in_flight:
            line += "; scanning..."
        if self.engine.scan_failures:
            line += f"; scan failed: {self.engine.scan_failures[-1].error.splitlines()[-1]}"
        return line

    def _loop(self) -> None:
        period = 1.0 / self.graphics_target_hz
        last_sent = last_plot = last_status = 0.0
        frames, window_start = 0, time.monotonic()
        deadline = window_start
        snap: EngineSnapshot | None = None
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                last_sent = self._forward(now, last_sent)
                if self.engine.poll_error() is None:
                    snap = self.engine.snapshot()
                    with self.server.atomic():
                        self.view.draw(snap)
                    self._push_cloud()
                    if now - last_plot >= 1.0 / PLOT_HZ:
                        last_plot = now
                        self._plot(snap)
                if now - last_status >= 0.25 and snap is not None:
                    last_status = now
                    self.status.content = self._status(snap)
                    failed = self.engine.poll_error() is not None
                    if self.restart_button.visible != failed:
                        self.restart_button.visible = failed
            except Exception as err:  # keep the page alive; report in page and terminal
                self.loop_errors += 1
                print(f"telehaptics serve: graphics loop error: {err!r}", flush=True)
                self.status.content = f"**error:** `{err!r}`"
            frames += 1
            self.frame_work_ms.append(1e3 * (time.monotonic() - now))
            if now - window_start >= 1.0:
                self.graphics_hz = frames / (now - window_start)
                frames, window_start = 0, now
            deadline = next_frame_deadline(deadline, time.monotonic(), period)
            last_sent = self._wait_for_frame(deadline, last_sent)

    def _wait_for_frame(self, deadline: float, last_sent: float) -> float:
        """Sleeps until `deadline`, forwarding each drag the moment it arrives (a drag need not
        wait up to a frame, nor the 20 Hz keep-alive slot)."""
        while not self._stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self._drag_ready.wait(remaining):
                break
            self._drag_ready.clear()
            try:
                if self.engine.poll_error() is None:
                    last_sent = self._send_target(time.monotonic(), last_sent)
            except Exception as err:  # as in the loop: reported, the page stays alive
                self.loop_errors += 1
                print(f"telehaptics serve: graphics loop error: {err!r}", flush=True)
        return last_sent

    def _plot(self, snap: EngineSnapshot) -> None:
        self._history.append(
            (
                snap.t_s,
                snap.normal_force_n,
                snap.friction_n,
                float(np.linalg.norm(snap.feedback_force_n)),
                snap.ramp,
                float(np.linalg.norm(snap.contact_force_world_n)),
                float(np.linalg.norm(snap.estimated_force_world_n)),
                float(np.nan_to_num(1e-3 * snap.stiffness_n_per_m)),
                *self._port_energies_mj(snap),
            )
        )
        columns = np.array(self._history).T
        if columns.shape[1] >= 2:
            self.panels.plot.data = tuple(columns)

    @staticmethod
    def _port_energies_mj(snap: EngineSnapshot) -> tuple[float, float]:
        """The master's and the slave's port energy into the network, in - out (mJ; 0 while
        the network is off)."""
        if not snap.network:
            return 0.0, 0.0
        e = snap.energy_ledger_j  # master in, out, dissipated; slave in, out, dissipated
        return float(1e3 * (e[0] - e[1])), float(1e3 * (e[3] - e[4]))

    def state(self) -> dict[str, Any]:
        """The engine's latest state and what the page draws, as plain data (tests, bench)."""
        snap = self.engine.snapshot()
        return {
            "robot": self.config.robot.name,
            "nq": snap.nq,
            "tool_world_m": snap.tool_world_m.tolist(),
            "slave_target_world_m": snap.slave_target_world_m.tolist(),
            "handle_world_m": snap.handle_world_m.tolist(),
            "scale": snap.scale,
            "held": snap.held,
            "graphics_hz": self.graphics_hz,
            "frame_work_ms_p50": _median(self.frame_work_ms),
            "visuals": self.view.visuals,
            "renderer": self.renderer,
            "drags_forwarded": self.drags_forwarded,
            "anchor_world_m": self.anchor.tolist(),
            "gizmo_world_m": [float(x) for x in self.target.position],
            "drawn_handle_world_m": [float(x) for x in self.handle.position],
        }

    def stop(self) -> None:
        """Stops the loop, the server and the engine."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self.foxglove is not None:
            self.foxglove.stop()
        with contextlib.redirect_stdout(sys.stderr):
            self.server.stop()
        self.engine.stop()


def next_frame_deadline(deadline: float, now: float, period: float) -> float:
    """The graphics loop's next deadline: one period after the last one, so a late wake-up is
    made up by a shorter wait (waiting a period from each frame's start ran the 60 Hz loop at
    50-56 Hz on the loaded VM: every sleep's overshoot added up); a frame that ran past the
    next deadline starts a new grid at `now` (missed frames are dropped, never run in a burst)."""
    return max(deadline + period, now)


def _median(values: deque[float]) -> float:
    """The median of a window (nan when empty)."""
    ordered = sorted(values)
    return ordered[len(ordered) // 2] if ordered else float("nan")
