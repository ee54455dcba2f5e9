"""The UI side of the engine: `Engine` starts the engine process and reads what it publishes.

It owns the shared snapshot (read through the seqlock, typed by `teleop.engine.schema`) and the
command pipe (`teleop.engine.commands`): `send` a command, `snapshot()` the latest state, and
the replies (refusals, scans, faults, recordings) land in attributes as `poll_error` reads them.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict
from multiprocessing import shared_memory
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from teleop.config import Config
from teleop.config_io import config_to_dict
from teleop.engine.commands import (
    Command,
    Failed,
    Fault,
    Ready,
    Rebuilt,
    Recorded,
    Recording,
    Rejected,
    ScanFailed,
    ScanReady,
    Stop,
    SwitchRobot,
)
from teleop.engine.loop import EngineConfig, engine_main
from teleop.engine.mpc_worker import WORKER_PRIORITY, MpcWorker
from teleop.engine.scan_worker import ScanWorker
from teleop.engine.schema import SNAPSHOT_SIZE, EngineSnapshot, unpack
from teleop.engine.seqlock import SeqlockReader

_log = logging.getLogger("telehaptics.engine")
_R = TypeVar("_R")


class EngineError(RuntimeError):
    """The engine process failed (its message holds the engine's own error)."""


class Engine:
    """Starts and owns the engine process; the UI side of the snapshot and the command pipe.

    Args:
        config: the session's configuration.
        engine: the engine process's own settings.
        start_timeout_s: how long to wait for the first session to be built.

    Attributes:
        robot, scheduler: the running session's robot and the engine's scheduling policy.
        recording_path: the file being recorded to (None when not recording).
        last_recording: the last recording closed.
        rejected, faults, scan_failures: the latest refusals, faults and failed scans.
        scan: the latest scan the engine published.
    """

    def __init__(
        self, config: Config, engine: EngineConfig | None = None, start_timeout_s: float = 60.0
    ) -> None:
        self.config = config
        engine = engine or EngineConfig()
        self._shm: shared_memory.SharedMemory | None = shared_memory.SharedMemory(
            create=True, size=SNAPSHOT_SIZE * 8
        )
        buf: npt.NDArray[np.float64] = np.ndarray(
            (SNAPSHOT_SIZE,), dtype=np.float64, buffer=self._shm.buf
        )
        buf[:] = 0.0
        self._buf = buf
        self._reader = SeqlockReader(buf)
        self._empty = unpack(np.zeros(SNAPSHOT_SIZE))  # before any good read: nothing alive
        # The scan worker is the engine's sibling (a daemonic engine cannot have children);
        # the two talk over their own pipe.
        self._scan_folder = tempfile.TemporaryDirectory(prefix="telehaptics-scans-")
        self.scan_worker = ScanWorker(self._scan_folder.name) if engine.scan_worker else None
        # 000's MPC solves beside the engine too (idle unless the "mpc" force law is on), just
        # below the engine's real-time priority when the engine has one.
        priority = WORKER_PRIORITY if engine.realtime_priority else None
        self.mpc_worker = MpcWorker(priority) if engine.mpc_worker == "process" else None
        ctx = mp.get_context("spawn")  # a clean interpreter: no UI threads or locks inherited
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=engine_main,
            args=(
                child,
                self._shm.name,
                config_to_dict(config),
                asdict(engine),
                self._scan_folder.name,
                None if self.scan_worker is None else self.scan_worker.engine_end,
                None if self.mpc_worker is None else self.mpc_worker.engine_end,
            ),
            name="telehaptics-engine",
            daemon=True,
        )
        self.process.start()
        child.close()
        if self.scan_worker is not None:
            self.scan_worker.release_engine_end()
        if self.mpc_worker is not None:
            self.mpc_worker.release_engine_end()
        self.error: str | None = None
        self.robot = config.robot.name
        self.scheduler = "?"
        self.recording_path: str | None = None
        self.last_recording: Recorded | None = None
        # The latest of each (bounded: a session runs for hours).
        self.rejected: deque[Rejected] = deque(maxlen=100)  # refused commands, with why
        self.scan: ScanReady | None = None  # the latest scan the engine published
        self.scan_failures: deque[ScanFailed] = deque(maxlen=100)
        self.faults: deque[Fault] = deque(maxlen=100)  # stalls the engine reported
        # The one decoder of the engine's replies: a handler per reply type.
        self._handlers: dict[type, Callable[[Any], None]] = {
            Ready: self._on_ready,
            Rebuilt: self._on_rebuilt,
            Rejected: self.rejected.append,
            ScanReady: self._on_scan,
            ScanFailed: self.scan_failures.append,
            Fault: self._on_fault,
            Failed: self._on_failed,
            Recording: self._on_recording,
            Recorded: self._on_recorded,
        }
        # The UI's graphics loop and the caller's thread both talk to the engine: a pipe read
        # (or write) interleaved with another corrupts the stream (the soak caught one).
        self._recv_lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._wait_for(Ready, start_timeout_s)

    # -- replies --------------------------------------------------------------------------------

    def _on_ready(self, reply: Ready) -> None:
        self.robot, self.scheduler = reply.robot, reply.scheduler

    def _on_rebuilt(self, reply: Rebuilt) -> None:
        self.robot = reply.robot

    def _on_scan(self, reply: ScanReady) -> None:
        self.scan = reply

    def _on_fault(self, reply: Fault) -> None:
        self.faults.append(reply)
        _log.warning(
            "engine fault: %s of %.0f ms at t = %.3f s; the slave holds",
            reply.kind,
            reply.gap_ms,
            reply.t_s,
        )

    def _on_failed(self, reply: Failed) -> None:
        self.error = reply.error

    def _on_recording(self, reply: Recording) -> None:
        self.recording_path = reply.path

    def _on_recorded(self, reply: Recorded) -> None:
        self.recording_path = None
        self.last_recording = reply

    def _take(self, reply: object) -> None:
        """Files one reply where it belongs (an unknown one is logged and dropped)."""
        handler = self._handlers.get(type(reply))
        if handler is None:
            _log.warning("engine: unknown reply %r", reply)
            return
        handler(reply)

    def _wait_for(self, kind: type[_R], timeout_s: float) -> _R:
        """Takes replies until one of type `kind` arrives.

        Raises:
            EngineError: the engine failed or exited first, or `timeout_s` passed.
        """
        with self._recv_lock:
            deadline = time.monotonic() + timeout_s
            name = kind.__name__
            while time.monotonic() < deadline:
                if self._conn.poll(0.05):
                    try:
                        reply = self._conn.recv()
                    except (EOFError, OSError):
                        self.process.join(5.0)
                        code = self.process.exitcode
                        self.stop()
                        raise EngineError(f"engine exited (code {code}) before {name}") from None
                    self._take(reply)
                    if isinstance(reply, Failed):
                        self.stop()
                        raise EngineError(f"engine failed:\n{reply.error}")
                    if isinstance(reply, kind):
                        return reply
                elif not self.process.is_alive():
                    code = self.process.exitcode
                    self.stop()
                    raise EngineError(f"engine exited (code {code}) before {name}")
            self.stop()
            raise EngineError(f"engine: no {name} within {timeout_s} s")

    # -- commands -------------------------------------------------------------------------------

    def send(self, command: Command) -> None:
        """Sends a command (see `teleop.engine.commands`).

        Raises:
            EngineError: the engine is gone; the message holds its own error when it sent one.
        """
        try:
            with self._send_lock:
                self._conn.send(command)
        except (BrokenPipeError, OSError) as err:
            raise EngineError(self.poll_error() or f"engine gone ({err})") from err

    def switch_robot(self, name: str, timeout_s: float = 60.0) -> None:
        """Rebuilds the session with another robot and waits until it runs."""
        self.send(SwitchRobot(name))
        self._wait_for(Rebuilt, timeout_s)

    # -- state ----------------------------------------------------------------------------------

    def snapshot(self) -> EngineSnapshot:
        """The latest consistent snapshot. Never raises: a frame the engine was preempted in the
        middle of writing is skipped (the last good one is returned, see `skipped_reads`)."""
        raw = self._reader.read()
        return self._empty if raw is None else unpack(raw)

    @property
    def skipped_reads(self) -> int:
        """Snapshot reads that found a write in progress too long and returned the last one."""
        return self._reader.skipped

    def poll_error(self) -> str | None:
        """The engine's error, if it reported one or died; None while it is healthy."""
        with self._recv_lock:
            while self.error is None and self._conn.poll():
                try:
                    reply = self._conn.recv()
                except (EOFError, OSError):
                    break
                self._take(reply)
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
                self._conn.send(Stop())
            self.process.join(timeout_s)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(timeout_s)
        if self.scan_worker is not None:
            self.scan_worker.stop(timeout_s)  # it exits once the engine's end has closed
        if self.mpc_worker is not None:
            self.mpc_worker.stop(timeout_s)  # likewise
        self._scan_folder.cleanup()
        if self._shm is not None:
            # The reader's array views the shared block: swap in private arrays before closing.
            self._buf = np.zeros(SNAPSHOT_SIZE)
            self._reader = SeqlockReader(self._buf)
            self._shm.close()
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()
            self._shm = None

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
