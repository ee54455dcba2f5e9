"""The haptic engine: `Session.step` at 1 kHz in its own process, for the browser session.

Measured on this machine, a 1 kHz Python thread that shares its process with UI work loses its
timing to the GIL; alone in a process it holds p99 <= 0.4 ms. So the UI process talks to the
engine through:

- a snapshot in shared memory, a seqlock over one float64 array (the engine bumps the sequence
  to odd, writes, bumps it to even; a reader retries while it is odd or changed), and
- a command pipe that the engine polls without blocking, once per tick.

A watchdog holds the slave (and fades the feedback) when no operator target has arrived for
`watchdog_s`; the next target resumes it like a clutch release. The engine counts the ticks it
drops and keeps rolling period statistics, published with every snapshot.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import tempfile
import threading
import time
import traceback
from collections import deque
from dataclasses import asdict, dataclass, replace
from multiprocessing import shared_memory
from pathlib import Path
from typing import Any

import numpy as np

from haptics.renderer import NORMAL_MODELS
from scene.config import CONTACT_SURFACES
from scene.materials import MATERIAL_NAMES
from scene.robots import ROBOT_NAMES, robot_spec
from teleop.config import Config
from teleop.config_io import apply_overrides, config_from_dict, config_to_dict
from teleop.engine.scan_worker import (
    ScanWorker,
    load_reconstruction,
    save_reconstruction,
    scan_request,
)
from teleop.events import Hold, Stall, event_from_dict
from teleop.master.sources import SampleStream
from teleop.record.recording import Recorder
from teleop.runtime import (
    DeadlineGrid,
    MonotonicClock,
    request_realtime_priority,
    stall_gap_ns,
)
from teleop.session import CONTROLLER_MODES, Session, StepSnapshot

MAX_JOINTS = 7
MODELS = ("", *NORMAL_MODELS)  # index in the snapshot; "" = touching nothing

# The snapshot layout: name -> (offset, size) in the shared float64 array. Index 0 is the seqlock.
_FIELDS: tuple[tuple[str, int], ...] = (
    ("seq", 1),
    ("alive", 1),
    ("step", 1),
    ("t_s", 1),
    ("robot", 1),
    ("nq", 1),
    ("q_rad", MAX_JOINTS),
    ("tool_world_m", 3),
    ("slave_target_world_m", 3),
    ("handle_m", 3),
    ("master_target_m", 3),
    ("contact_point_m", 3),
    ("contact_force_n", 3),
    ("feedback_force_n", 3),
    ("normal_force_n", 1),
    ("friction_n", 1),
    ("ramp", 1),
    ("penetration_m", 1),
    ("in_contact", 1),
    ("held", 1),
    ("clutched", 1),
    ("model", 1),
    ("rate_hz", 1),
    ("p50_us", 1),
    ("p99_us", 1),
    ("max_us", 1),
    ("late_share", 1),
    ("dropped", 1),
    ("watchdog_holds", 1),
    ("rebuilds", 1),
    ("targets_received", 1),
    ("drag_latency_p50_ms", 1),
    ("drag_latency_p99_ms", 1),
    ("drag_samples", 1),
    ("recording", 1),
    ("rejected_commands", 1),
    ("surface_mode", 1),
    ("surface_version", 1),
    ("scan_version", 1),
    ("scan_in_flight", 1),
    ("scan_errors", 1),
    ("swap_ms", 1),
    ("tick_max_us", 1),
    ("scan_work_max_ms", 1),
    ("estimated_force_n", 3),
    ("predicted_normal", 3),
    ("controller_mode", 1),
    ("stiffness_n_per_m", 1),
    ("stiffness_std_n_per_m", 1),
    # Live surface recognition (002): the material's index in MATERIAL_NAMES (-1: none yet or
    # not sliding), its probability, the prediction's latency and the running p99.
    ("recognition", 1),
    ("surface_class", 1),
    ("surface_probability", 1),
    ("surface_latency_ms", 1),
    ("surface_latency_p99_ms", 1),
    ("surface_predictions", 1),
    # Faults and safety limits: host stalls seen, faults the session took, whether it holds
    # after one and how far the master is from where it held, the limits' counters
    # (session.LIMIT_NAMES order).
    ("stalls", 1),
    ("faults", 1),
    ("faulted", 1),
    ("resume_distance_m", 1),
    ("fault_master_m", 3),
    ("last_stall_ms", 1),
    ("limit_hits", 5),
)
LAYOUT: dict[str, tuple[int, int]] = {}
_offset = 0
for _name, _size in _FIELDS:
    LAYOUT[_name] = (_offset, _size)
    _offset += _size
SNAPSHOT_SIZE = _offset
_log = logging.getLogger("telehaptics.engine")


@dataclass(frozen=True)
class EngineConfig:
    """The engine process.

    Args:
        watchdog_s: hold the slave when no target arrived for this long (0.2 s).
        stats_window: ticks in the rolling period statistics.
        realtime_priority: ask for SCHED_FIFO (falls back, noting it, when refused).
        scan_worker: start the scan worker process (the Scan button, rescans when the scene
            changes, the point cloud in the page).
    """

    watchdog_s: float = 0.2
    stats_window: int = 2000
    realtime_priority: bool = True
    scan_worker: bool = True


class EngineError(RuntimeError):
    """The engine process failed (its message holds the engine's own error)."""


def read_snapshot(buf: np.ndarray, retries: int = 1000) -> np.ndarray:
    """A consistent copy of the shared snapshot (seqlock read)."""
    for _ in range(retries):
        s1 = buf[0]
        if int(s1) % 2 == 0:
            copy = buf.copy()
            if buf[0] == s1:
                return copy
        time.sleep(0)
    raise EngineError("engine snapshot: the writer never finished a write (engine stuck?)")


def field(snapshot: np.ndarray, name: str) -> np.ndarray:
    """One field of a snapshot copy."""
    offset, size = LAYOUT[name]
    return snapshot[offset : offset + size]


class _Writer:
    """Writes snapshots into the shared array under the seqlock."""

    def __init__(self, buf: np.ndarray) -> None:
        self.buf = buf
        self.seq = 0.0

    def write(self, values: dict[str, Any]) -> None:
        buf = self.buf
        self.seq += 1.0
        buf[0] = self.seq  # odd: a write is in progress
        for name, value in values.items():
            offset, size = LAYOUT[name]
            buf[offset : offset + size] = value
        self.seq += 1.0
        buf[0] = self.seq


class _RollingStats:
    """Period error and tick length over the last `window` ticks, and the executed-tick rate.

    A tick's length includes any pause of the whole VM that hit it (10-130 ms every few seconds
    here; the thread's CPU clock counts them too, so it is no better a measure).
    """

    def __init__(self, window: int) -> None:
        self.lateness = np.zeros(window)
        self.starts = np.zeros(window)
        self.wall_us = np.zeros(window)
        self.n = 0

    def add(self, start_ns: int, lateness_ns: int, wall_ns: int) -> None:
        i = self.n % self.lateness.size
        self.lateness[i] = lateness_ns * 1e-3
        self.starts[i] = start_ns * 1e-9
        self.wall_us[i] = wall_ns * 1e-3
        self.n += 1

    def summary(self, late_threshold_us: float) -> dict[str, float]:
        k = min(self.n, self.lateness.size)
        if k < 2:
            return {"rate_hz": 0.0, "p50_us": 0.0, "p99_us": 0.0, "max_us": 0.0, "late_share": 0.0}
        late = self.lateness[:k]
        span = self.starts[:k].max() - self.starts[:k].min()
        p50, p99 = np.percentile(late, (50.0, 99.0))
        return {
            "rate_hz": (k - 1) / span if span > 0 else 0.0,
            "p50_us": float(p50),
            "p99_us": float(p99),
            "max_us": float(late.max()),
            "late_share": float(np.count_nonzero(late > late_threshold_us)) / k,
            "tick_max_us": float(self.wall_us[:k].max()),
        }


def _snapshot_values(s: StepSnapshot, robot_index: int) -> dict[str, Any]:
    q = np.zeros(MAX_JOINTS)
    q[: s.q_rad.size] = s.q_rad
    return {
        "alive": 1.0,
        "step": s.step,
        "t_s": s.t_s,
        "robot": robot_index,
        "nq": s.q_rad.size,
        "q_rad": q,
        "tool_world_m": s.tool_world_m,
        "slave_target_world_m": s.slave_target_world_m,
        "handle_m": s.handle_m,
        "master_target_m": s.master_target_m,
        "contact_point_m": s.contact.point_world_m,
        "contact_force_n": s.contact.force_world_n,
        "feedback_force_n": s.feedback_force_n,
        "normal_force_n": s.render.normal_force_n,
        "friction_n": float(np.linalg.norm(s.render.friction_force_n)),
        "ramp": s.render.ramp,
        "penetration_m": s.contact.penetration_m,
        "in_contact": float(s.contact.in_contact),
        "held": float(s.held),
        "clutched": float(s.clutched),
        "model": MODELS.index(s.render.model),
        "estimated_force_n": s.estimated_force_world_n,
        "predicted_normal": s.predicted_normal,
        "stiffness_n_per_m": s.stiffness_n_per_m,
        "stiffness_std_n_per_m": s.stiffness_std_n_per_m,
        **_guess_values(s),
        "faults": s.faults,
        "faulted": float(s.faulted),
        "resume_distance_m": s.resume_distance_m,
        "fault_master_m": s.fault_master_m,
        "limit_hits": s.limit_hits,
    }


def _guess_values(s: StepSnapshot) -> dict[str, float]:
    """The recognizer's latest guess as snapshot fields (none without recognition)."""
    g = s.surface_guess
    if g is None:
        return {"recognition": 0.0, "surface_class": -1.0}
    known = g.material in MATERIAL_NAMES
    return {
        "recognition": 1.0,
        "surface_class": float(MATERIAL_NAMES.index(g.material)) if known else -1.0,
        "surface_probability": g.probability,
        "surface_latency_ms": g.latency_ms,
        "surface_predictions": float(g.predictions),
    }


def _engine_main(
    conn: Any,
    shm_name: str,
    config_data: dict,
    engine_data: dict,
    scan_folder: str,
    scan_conn: Any = None,
) -> None:
    """The engine process: build a session, then tick it on the deadline grid until told to stop."""
    shm = shared_memory.SharedMemory(name=shm_name)
    buf = np.ndarray((SNAPSHOT_SIZE,), dtype=np.float64, buffer=shm.buf)
    writer = _Writer(buf)
    try:
        engine = EngineConfig(**engine_data)
        config = config_from_dict(config_data)
        scheduler = request_realtime_priority() if engine.realtime_priority else "other"
        _EngineLoop(conn, writer, config, engine, scan_folder, scan_conn).run(scheduler)
    except Exception:  # report every failure to the UI instead of dying silently
        with contextlib.suppress(OSError, BrokenPipeError):
            conn.send(("error", traceback.format_exc()))
    finally:
        buf[LAYOUT["alive"][0]] = 0.0
        del buf
        shm.close()


class _EngineLoop:
    """The engine process's loop: owns its session, the input stream and the recorder.

    Args:
        conn: the command pipe's engine end. writer: the snapshot writer.
        config: the session's configuration. engine: the engine's settings.
        scan_folder: where scans are written (the page reads the clouds from there).
        scan_conn: the scan worker's pipe (None: no worker, the Scan command is refused).
    """

    def __init__(
        self,
        conn: Any,
        writer: _Writer,
        config: Config,
        engine: EngineConfig,
        scan_folder: str,
        scan_conn: Any = None,
    ) -> None:
        self.conn, self.writer, self.engine, self.scan_conn = conn, writer, engine, scan_conn
        self.scan_folder = Path(scan_folder)
        self.scan_requests = 0
        self.scan_in_flight: int | None = None  # the id of the request the worker is serving
        self.scan_wanted = False  # another scan was asked for while one was in flight
        self.scan_version = 0
        self.scan_errors = 0
        self.swap_ms = 0.0
        self.scan_work_max_ms = 0.0  # the longest a tick spent on scans (requests, swaps)
        self.recorder: Recorder | None = None
        self.counters = {
            "watchdog_holds": 0,
            "rebuilds": 0,
            "targets_received": 0,
            "rejected_commands": 0,
            "stalls": 0,
        }
        self.last_stall_ms = 0.0
        self.previous_start_ns: int | None = None
        # Drag latency: a sample pushed at step k is reached by the upsampled target (so the
        # slave's target starts moving to it) delay/dt steps later; timed from the UI's event.
        self.pending: deque[tuple[int, float]] = deque()
        self.latencies: deque[float] = deque(maxlen=500)
        self.stats = _RollingStats(engine.stats_window)
        self._build(config)

    def _build(self, config: Config) -> None:
        self.config = config
        self.stall_threshold_ns = round(config.teleop.safety.stall_threshold_s * 1e9)
        self.stream = SampleStream(config.teleop.master.stream_delay_s)
        # The first surface of a scan session is scanned here, before ticking; later rescans
        # go to the worker and are swapped in between ticks.
        self.session = Session(config, source=self.stream, rescan="manual")
        self.delay_steps = round(config.teleop.master.stream_delay_s / config.scene.dt_s)
        self.pending.clear()
        self.holding = False
        self.last_target_wall = time.monotonic()
        self.seen_scene_version = 0
        self.scan_in_flight = None  # a reply for the old session is dropped by its id
        self.scan_wanted = False
        surface = self.session.surface
        if surface is not None and surface.reconstruction is not None:
            self.swap_ms = 1e3 * surface.index_build_s
            path = self.scan_folder / f"session_{self.counters['rebuilds']}.npz"
            self._publish_scan(save_reconstruction(surface.reconstruction, path))
        elif self.scan_conn is not None:
            self.request_scan()  # for the page's cloud (the haptics use the simulation)

    def request_scan(self) -> None:
        """Asks the worker for a scan of the world as it stands (one at a time; the latest
        wish is kept while one runs)."""
        if self.scan_conn is None:
            raise ValueError("no scan worker in this engine (EngineConfig.scan_worker=False)")
        if self.scan_in_flight is not None:
            self.scan_wanted = True
            return
        self.scan_requests += 1
        self.scan_conn.send(
            ("scan", scan_request(self.session, self.scan_requests, config_to_dict(self.config)))
        )
        self.scan_in_flight = self.scan_requests
        self.scan_wanted = False

    def _publish_scan(self, saved: dict[str, Any]) -> None:
        """Tells the page a new scan is ready: its file (a `save_reconstruction` message), the
        objects to draw and the materials to colour the cloud by. A few hundred bytes: the
        send never waits on the reader."""
        self.scan_version += 1
        objects = self.session.world.objects.values()
        self.conn.send(
            (
                "scan",
                {
                    **saved,
                    "version": self.scan_version,
                    "materials": {o.name: o.material.name for o in objects},
                    "objects": [
                        (o.name, list(o.center_m), list(o.half_extents_m), o.material.name)
                        for o in objects
                    ],
                    "swap_ms": self.swap_ms,
                    "haptic": self.session.surface is not None,
                },
            )
        )

    def _poll_scan(self) -> None:
        """Takes a finished scan: swaps it in (scan sessions) and shows it."""
        conn = self.scan_conn
        if conn is None or not conn.poll():
            return
        kind, payload = conn.recv()
        if payload.get("id") != self.scan_in_flight:
            return  # for a session that has since been rebuilt
        self.scan_in_flight = None
        if kind == "surface":
            surface = self.session.surface
            if surface is not None:
                try:
                    rec = load_reconstruction(payload)
                except (OSError, ValueError, KeyError) as err:
                    payload = {"id": payload.get("id"), "error": f"scan file: {err}"}
                    self._scan_failed(payload)
                    return
                surface.swap_reconstruction(rec)
                self.swap_ms = 1e3 * surface.index_build_s
            self._publish_scan(payload)
        else:
            self._scan_failed(payload)
        if self.scan_wanted:
            self.request_scan()

    def _scan_failed(self, payload: dict[str, Any]) -> None:
        """Counts and reports a scan that gave no surface (the current surface stays)."""
        self.scan_errors += 1
        if self.session.surface is not None:
            self.session.surface.scan_failed(payload["error"])
        self.conn.send(("scan_failed", payload))

    def command(self, kind: str, payload: Any) -> Config | None:
        """Handles one command; returns a config to rebuild the session with, or None.

        Raises:
            ValueError, TypeError, KeyError, OSError: bad input (the caller refuses it).
        """
        config, session = self.config, self.session
        if kind == "target":
            xyz, event_time = (
                (payload["m"], payload.get("t")) if isinstance(payload, dict) else (payload, None)
            )
            if self.stream.push(session.t_s, xyz) and event_time is not None:
                self.pending.append((session.step_index + self.delay_steps, event_time))
            self.counters["targets_received"] += 1
            self.last_target_wall = time.monotonic()
            if self.holding:
                session.command(Hold(False))
                self.holding = False
        elif kind == "event":
            session.command(event_from_dict(payload))
        elif kind == "robot":
            return replace(config, robot=replace(config.robot, name=robot_spec(payload).name))
        elif kind == "set":
            return apply_overrides(config, payload, "engine settings")
        elif kind == "reset":
            return config
        elif kind == "scan":
            self.request_scan()
        elif kind == "record":
            # Start (a path) or stop (None) recording, written as it runs. The new file is
            # opened first: if that fails, nothing has changed.
            new = Recorder(payload, config, {"source": "browser session"}) if payload else None
            if self.recorder is not None:
                self.recorder.close()
                self.conn.send(
                    ("recorded", {"path": str(self.recorder.path), "ticks": self.recorder.ticks})
                )
            self.recorder = new
            if new is not None:
                self.conn.send(("recording", {"path": str(new.path)}))
                return config  # a fresh session (step 0, home pose): it replays like a script
        else:
            raise ValueError(f"unknown command {kind!r}")
        return None

    def refuse(self, kind: str, err: Exception) -> None:
        """Counts and reports a command the engine could not take."""
        self.counters["rejected_commands"] += 1
        self.conn.send(("rejected", {"command": kind, "error": str(err)}))

    def run(self, scheduler: str) -> None:
        """Ticks until a stop command (or the pipe closes)."""
        conn, runtime = self.conn, self.config.teleop.runtime
        conn.send(("ready", {"robot": self.config.robot.name, "scheduler": scheduler}))
        grid = DeadlineGrid(
            MonotonicClock(spin_ns=round(runtime.spin_s * 1e9)), round(runtime.period_s * 1e9)
        )
        late_us = runtime.late_threshold_s * 1e6
        try:
            while True:
                start, lateness = grid.wait()  # type: ignore[misc]
                rebuild: Config | None = None
                rebuild_kind = ""
                while conn.poll():  # commands: non-blocking, every tick
                    kind, payload = conn.recv()
                    if kind == "stop":
                        return
                    try:
                        new = self.command(kind, payload)
                    except (ValueError, TypeError, KeyError, OSError) as err:
                        self.refuse(kind, err)  # bad input is refused; the session goes on
                        continue
                    if new is not None:
                        rebuild, rebuild_kind = new, kind
                if rebuild is not None:
                    self.session.close()
                    previous = self.config
                    try:
                        self._build(rebuild)
                    except ValueError as err:  # a config only the build can refuse (a scan
                        self.refuse(rebuild_kind, err)  # that sees nothing): keep the old one
                        self._build(previous)
                    self.counters["rebuilds"] += 1
                    conn.send(("rebuilt", {"robot": self.config.robot.name}))
                    grid.restart()  # the rebuild took a while: start afresh, drop nothing
                    self.previous_start_ns = None  # and that wait is no stall
                    continue
                self._tick(grid, start, lateness, late_us)
                grid.advance()
        finally:
            if self.recorder is not None:
                self.recorder.close()
            self.session.close()

    def _tick(self, grid: DeadlineGrid, start: int, lateness: int, late_us: float) -> None:
        session = self.session
        t0 = time.perf_counter_ns()
        gap_ns = stall_gap_ns(self.previous_start_ns, start, self.stall_threshold_ns)
        self.previous_start_ns = start
        if gap_ns:
            # A host pause: a fault. Simulated time still advances one step (the dropped slots
            # are not simulated); the session holds until the master is back.
            self.counters["stalls"] += 1
            self.last_stall_ms = 1e-6 * gap_ns
            session.command(Stall(1e-9 * gap_ns))
            self.conn.send(
                ("fault", {"kind": "stall", "gap_ms": self.last_stall_ms, "t_s": session.t_s})
            )
        self._poll_scan()
        if not self.holding and time.monotonic() - self.last_target_wall > self.engine.watchdog_s:
            session.command(Hold(True))
            self.holding = True
            self.counters["watchdog_holds"] += 1
        try:
            session.apply_events()
        except ValueError as err:  # an event naming an object or material that isn't there
            self.refuse("event", err)
        if session.scene_version != self.seen_scene_version and self.scan_conn is not None:
            self.seen_scene_version = session.scene_version
            self.request_scan()  # an obstacle appeared or a material changed: scan again
        self.scan_work_max_ms = max(self.scan_work_max_ms, 1e-6 * (time.perf_counter_ns() - t0))
        snapshot = session.step(session.dt_s)
        while self.pending and self.pending[0][0] <= snapshot.step:
            self.latencies.append(1e3 * (time.monotonic() - self.pending.popleft()[1]))
        values = _snapshot_values(snapshot, ROBOT_NAMES.index(self.config.robot.name))
        if snapshot.step % 50 == 0:
            values.update(self.stats.summary(late_us))
            values["dropped"] = grid.dropped
            values.update(self.counters)
            recognizer = session.recognizer
            if recognizer is not None:
                values["surface_latency_p99_ms"] = recognizer.latency_ms().get("p99", 0.0)
            if self.latencies:
                p50, p99 = np.percentile(np.fromiter(self.latencies, float), (50.0, 99.0))
                values.update(
                    drag_latency_p50_ms=p50,
                    drag_latency_p99_ms=p99,
                    drag_samples=len(self.latencies),
                )
        values["recording"] = 0.0 if self.recorder is None else 1.0
        values["last_stall_ms"] = self.last_stall_ms
        surface = session.surface
        values["surface_mode"] = CONTACT_SURFACES.index(self.config.scene.contact_surface)
        values["controller_mode"] = CONTROLLER_MODES.index(self.config.teleop.controller.mode)
        values["surface_version"] = 0 if surface is None else surface.version
        values["scan_version"] = self.scan_version
        values["scan_in_flight"] = float(self.scan_in_flight is not None)
        values["scan_errors"] = self.scan_errors
        values["swap_ms"] = self.swap_ms
        values["scan_work_max_ms"] = self.scan_work_max_ms
        self.writer.write(values)
        if self.recorder is not None:
            self.recorder.write(snapshot)
        self.stats.add(start, lateness, time.perf_counter_ns() - start)


class Engine:
    """Starts and owns the engine process; the UI side of the snapshot and the command pipe.

    Args:
        config: the session's configuration.
        engine: the engine process's own settings.
        start_timeout_s: how long to wait for the first session to be built.
    """

    def __init__(
        self, config: Config, engine: EngineConfig | None = None, start_timeout_s: float = 60.0
    ) -> None:
        self.config = config
        engine = engine or EngineConfig()
        self._shm = shared_memory.SharedMemory(create=True, size=SNAPSHOT_SIZE * 8)
        self._buf = np.ndarray((SNAPSHOT_SIZE,), dtype=np.float64, buffer=self._shm.buf)
        self._buf[:] = 0.0
        # The scan worker is the engine's sibling (a daemonic engine cannot have children);
        # the two talk over their own pipe.
        self._scan_folder = tempfile.TemporaryDirectory(prefix="telehaptics-scans-")
        self.scan_worker = ScanWorker(self._scan_folder.name) if engine.scan_worker else None
        ctx = mp.get_context("spawn")  # a clean interpreter: no UI threads or locks inherited
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_engine_main,
            args=(
                child,
                self._shm.name,
                config_to_dict(config),
                asdict(engine),
                self._scan_folder.name,
                None if self.scan_worker is None else self.scan_worker.engine_end,
            ),
            name="telehaptics-engine",
            daemon=True,
        )
        self.process.start()
        child.close()
        if self.scan_worker is not None:
            self.scan_worker.release_engine_end()
        self.error: str | None = None
        self.info: dict[str, Any] = {}
        # The latest of each (bounded: a session runs for hours).
        self.rejected: deque[dict[str, Any]] = deque(maxlen=100)  # refused commands, with why
        self.scan: dict[str, Any] | None = None  # the latest scan the engine published
        self.scan_failures: deque[dict[str, Any]] = deque(maxlen=100)
        self.faults: deque[dict[str, Any]] = deque(maxlen=100)  # stalls the engine reported
        # The UI's graphics loop and the caller's thread both talk to the engine: a pipe read
        # (or write) interleaved with another corrupts the stream (the soak caught one).
        self._recv_lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._wait_for("ready", start_timeout_s)

    def _wait_for(self, kind: str, timeout_s: float) -> dict[str, Any]:
        with self._recv_lock:
            return self._wait_for_locked(kind, timeout_s)

    def _wait_for_locked(self, kind: str, timeout_s: float) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._conn.poll(0.05):
                try:
                    got, payload = self._conn.recv()
                except (EOFError, OSError):
                    self.process.join(5.0)
                    code = self.process.exitcode
                    self.stop()
                    raise EngineError(f"engine exited (code {code}) before '{kind}'") from None
                if got == "error":
                    self.error = payload
                    self.stop()
                    raise EngineError(f"engine failed:\n{payload}")
                if got == kind:
                    self.info.update(payload)
                    return payload
                if got == "scan":  # the first scan can come before "ready"
                    self.scan = payload
            elif not self.process.is_alive():
                code = self.process.exitcode
                self.stop()
                raise EngineError(f"engine exited (code {code}) before '{kind}'")
        self.stop()
        raise EngineError(f"engine: no '{kind}' within {timeout_s} s")

    def send(self, kind: str, payload: Any = None) -> None:
        """Sends a command: target (xyz, m), event (dict), robot (name), set (overrides), reset.

        Raises:
            EngineError: the engine is gone; the message holds its own error when it sent one.
        """
        try:
            with self._send_lock:
                self._conn.send((kind, payload))
        except (BrokenPipeError, OSError) as err:
            raise EngineError(self.poll_error() or f"engine gone ({err})") from err

    def switch_robot(self, name: str, timeout_s: float = 60.0) -> None:
        """Rebuilds the session with another robot and waits until it runs."""
        self.send("robot", name)
        self._wait_for("rebuilt", timeout_s)

    def snapshot(self) -> np.ndarray:
        """A consistent copy of the latest snapshot (see `field`)."""
        return read_snapshot(self._buf)

    def poll_error(self) -> str | None:
        """The engine's error, if it reported one or died; None while it is healthy."""
        with self._recv_lock:
            return self._poll_error_locked()

    def _poll_error_locked(self) -> str | None:
        while self.error is None and self._conn.poll():
            try:
                kind, payload = self._conn.recv()
            except (EOFError, OSError):
                break
            if kind == "error":
                self.error = payload
            elif kind in ("ready", "rebuilt", "recording"):
                self.info.update(payload)
            elif kind == "recorded":
                self.info.update(last_recording=payload)
            elif kind == "rejected":
                self.rejected.append(payload)
            elif kind == "scan":
                self.scan = payload
            elif kind == "scan_failed":
                self.scan_failures.append(payload)
            elif kind == "fault":
                self.faults.append(payload)
                _log.warning(
                    "engine fault: %s of %.0f ms at t = %.3f s; the slave holds",
                    payload.get("kind"),
                    payload.get("gap_ms", 0.0),
                    payload.get("t_s", 0.0),
                )
        if self.error is None and not self.process.is_alive():
            self.error = f"engine process exited (code {self.process.exitcode})"
        return self.error

    def alive(self) -> bool:
        """Whether the engine process runs."""
        return self.process.is_alive()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stops the engine, its scan worker, and frees the shared memory (idempotent)."""
        if self.process.is_alive():
            with contextlib.suppress(OSError, BrokenPipeError), self._send_lock:
                self._conn.send(("stop", None))
            self.process.join(timeout_s)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(timeout_s)
        if self.scan_worker is not None:
            self.scan_worker.stop(timeout_s)  # it exits once the engine's end has closed
        self._scan_folder.cleanup()
        if self._shm is not None:
            del self._buf
            self._shm.close()
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()
            self._shm = None  # type: ignore[assignment]

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
