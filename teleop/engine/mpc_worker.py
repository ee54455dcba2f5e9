"""000's MPC off the engine's tick: `AsyncMpc` poses each period's problem, a worker solves it.

The hybrid controller calls `solve(...)` once per outer period (every fourth tick) and uses the
depth it returns. In the tick, the QP takes 0.8 ms median and 3.6 ms p99 on the 2-vCPU VM (idle),
which a 1 ms tick cannot hold. `AsyncMpc` presents the same `solve(...)`: each call hands the
period's problem to a worker and returns at once the depth of the latest *finished* plan (a
period or more old, held to the MPC's speed bound about the current depth: `apply_plan`); the
worker solves the latest problem handed to it (older unsolved ones are superseded) with its own
`MpcSolver`, whose warm starts carry over as before. The plan's age is counted on the engine's
clock (`plan_age_ms`) and in periods (`plan_age_periods`).

Two workers, one interface (`Backend`):

- `PipeBackend`: a process (`MpcWorker`), started by the UI process beside the engine as the scan
  worker is (a daemonic engine cannot start children), at SCHED_FIFO `WORKER_PRIORITY`, below the
  engine's tick, its solves held to `WORKER_MAX_DUTY` of a CPU. The engine's default.
- `ThreadBackend`: a thread in the engine process. OSQP's C solve does release the GIL (measured:
  with the switch interval at 2 s, the main thread ran on during `osqp_solve` and stopped dead
  while a pure-Python thread ran), but the ~0.3-0.5 ms of Python and scipy that build the QP
  around it hold the GIL, so the tick waits for them or is interleaved with them.

Measured on an `EngineLoop` paced in real time at SCHED_FIFO, pressing the block (the loaded
2-vCPU VM, three interleaved rounds of 8 s each, when the MPC was written): in the tick, p99
period error 952-977 us, 20-30 % of ticks late and the tick's p99 7-8.6 ms; a thread, p99
901-965 us, 8-21 % late, the tick's p50 up to 891 us and only 606-778 plans in 2000 periods
(27-37 ms old); a process at the normal policy, p99 480-831 us, 1-6 % late, but starved: 199-363
plans (41-73 ms old); a process at SCHED_FIFO 40, p99 440-971 us, 0.8-21 % late, 1314-1660
plans, 4.7-8.6 ms old (p50); held to half a CPU (where a solve took ~4 ms of CPU, as then),
p99 619-889 us, 2-8 % late, 871-945 plans, 9-13 ms old.

Only the engine uses them: headless runs (`telehaptics run`, replays, experiments) keep the
synchronous `MpcSolver`, so their results stay deterministic. Nothing here reads the wall clock
except through the `now_ns` it is given.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing as mp
import pickle
import struct
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np

from teleop.control.force_laws import JointLimits, MpcConfig, MpcSolver
from teleop.engine.scan_worker import stop_process
from teleop.runtime import request_realtime_priority

WORKER_PRIORITY = 40  # the worker process's SCHED_FIFO priority: below the engine's 50
# At that priority the worker preempts every normal process (the UI, the browser); on the
# loaded VM one solve took ~4 ms of CPU, a whole CPU at one solve a period taken from them.
# After a solve it rests as long as this share allows before taking the next problem.
WORKER_MAX_DUTY = 0.5
_HEADER = struct.Struct("<qqq")  # (session, problem index, posed at ns) before each message
_JOINT_FIELDS = tuple(f.name for f in fields(JointLimits))


class Solver(Protocol):
    """What a worker solves with: `MpcSolver` (tests pass stubs)."""

    def solve(
        self,
        e0: float,
        force_n: float,
        k_eff: float,
        desired_n: float,
        period_s: float,
        joints: JointLimits | None = None,
    ) -> float:
        """The first depth of the optimal plan."""
        ...


@dataclass(frozen=True)
class MpcProblem:
    """One period's problem, as the tick posed it (the arguments of `MpcSolver.solve`).

    Attributes:
        index: the problem's number (1 for the first posed).
        posed_ns: when it was posed, on the owner's clock.
    """

    index: int
    posed_ns: int
    e0: float
    force_n: float
    k_eff: float
    desired_n: float
    period_s: float
    joints: JointLimits | None


@dataclass(frozen=True)
class MpcPlan:
    """A finished solve: the plan's first depth and the problem it answers.

    Attributes:
        depth_m: the first depth of the optimal plan (past the contact point, m).
        index, posed_ns: the problem's number and when it was posed.
    """

    depth_m: float
    index: int
    posed_ns: int


def apply_plan(
    plan: MpcPlan | None, e0: float, force_n: float, desired_n: float, step_m: float
) -> float:
    """The depth the tick applies this period from the latest finished plan.

    A plan answers a problem posed a period or more ago, from an older depth: its depth is held
    within one speed-bound step of the current one, so the demand never moves faster than the
    MPC's own hard bound. Before any plan: the solver's own fallback (hold the depth, or back
    off when pressing harder than F_d).

    Args:
        plan: the latest finished plan (None before the first).
        e0: the current depth (the last period's demand).
        force_n: the measured normal force.
        desired_n: F_d.
        step_m: the speed bound times the period.

    Returns:
        The depth (m past the contact point).
    """
    if plan is None:
        return e0 - step_m if force_n > desired_n else e0
    return min(max(plan.depth_m, e0 - step_m), e0 + step_m)


# -- the wire: tagged bytes; a problem is one float64 array, no pickling in the tick -------------

_PROBLEM, _PLAN, _CONTROL = b"P", b"R", b"C"  # the first byte of every message


def encode_problem(session: int, p: MpcProblem) -> bytes:
    """The problem as bytes: tag, header, then e0, F, k_eff, F_d, T and the joints' rows."""
    head = _PROBLEM + _HEADER.pack(session, p.index, p.posed_ns)
    scalars = np.array((p.e0, p.force_n, p.k_eff, p.desired_n, p.period_s))
    if p.joints is None:
        return head + scalars.tobytes()
    rows = [scalars, *(np.asarray(getattr(p.joints, n), dtype=float) for n in _JOINT_FIELDS)]
    return head + np.concatenate(rows).tobytes()


def decode_problem(data: bytes) -> tuple[int, MpcProblem]:
    """(session, problem) from `encode_problem`'s bytes."""
    session, index, posed_ns = _HEADER.unpack_from(data, 1)
    values = np.frombuffer(data, dtype=np.float64, offset=1 + _HEADER.size)
    e0, force_n, k_eff, desired_n, period_s = (float(x) for x in values[:5])
    joints = None
    if values.size > 5:
        rows = values[5:].reshape(len(_JOINT_FIELDS), -1).copy()
        joints = JointLimits(*rows)
    return session, MpcProblem(index, posed_ns, e0, force_n, k_eff, desired_n, period_s, joints)


def _encode_plan(session: int, plan: MpcPlan) -> bytes:
    return (
        _PLAN + _HEADER.pack(session, plan.index, plan.posed_ns) + struct.pack("<d", plan.depth_m)
    )


def _decode_plan(data: bytes) -> tuple[int, MpcPlan]:
    session, index, posed_ns = _HEADER.unpack_from(data, 1)
    (depth,) = struct.unpack_from("<d", data, 1 + _HEADER.size)
    return session, MpcPlan(depth, index, posed_ns)


def _send_control(conn: Any, *message: Any) -> None:
    """A control message (session, stop, error), pickled behind its tag."""
    conn.send_bytes(_CONTROL + pickle.dumps(message, protocol=5))


def _copied(joints: JointLimits | None) -> JointLimits | None:
    """The limits with their own arrays: the worker reads them while the session steps on."""
    if joints is None:
        return None
    return JointLimits(*(np.array(getattr(joints, n), dtype=float) for n in _JOINT_FIELDS))


# -- the workers ---------------------------------------------------------------------------------


class Backend(Protocol):
    """Where `AsyncMpc` hands its problems and takes its plans."""

    superseded: int  # problems replaced by a newer one before the worker took them

    def post(self, problem: MpcProblem) -> None:
        """Hands the worker the period's problem (replacing one it has not taken). Never
        blocks."""
        ...

    def take(self) -> tuple[MpcPlan | None, int]:
        """The latest plan finished since the last call (None: none) and how many finished.

        Raises:
            RuntimeError: the worker failed.
        """
        ...

    def close(self) -> None:
        """Stops using the worker (a thread is joined; a process is told this session ended)."""
        ...

    @property
    def alive(self) -> bool:
        """Whether the worker still serves."""
        ...


class ThreadBackend:
    """A worker thread in this process (see the module's note on the GIL).

    Args:
        solver: what it solves with.
    """

    def __init__(self, solver: Solver) -> None:
        self.solver = solver
        self.superseded = 0
        self._problem: MpcProblem | None = None  # posed, not yet taken
        self._plan: MpcPlan | None = None  # finished, not yet taken by the tick
        self._finished = 0
        self._error: str | None = None
        self._stopping = False
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="telehaptics-mpc", daemon=True)
        self._thread.start()

    def post(self, problem: MpcProblem) -> None:
        """Hands the thread the problem (with its own copy of the joint limits)."""
        copy = MpcProblem(
            problem.index,
            problem.posed_ns,
            problem.e0,
            problem.force_n,
            problem.k_eff,
            problem.desired_n,
            problem.period_s,
            _copied(problem.joints),
        )
        with self._cv:
            if self._problem is not None:
                self.superseded += 1
            self._problem = copy
            self._cv.notify_all()

    def take(self) -> tuple[MpcPlan | None, int]:
        """The latest finished plan since the last call, and how many finished."""
        with self._cv:
            if self._error is not None:
                raise RuntimeError(f"the MPC worker failed:\n{self._error}")
            plan, n = self._plan, self._finished
            self._plan, self._finished = None, 0
        return plan, n

    def wait_for_plan(self, timeout_s: float) -> bool:
        """Blocks until a plan (or the worker's error) is there to take (tests; never the
        tick). Returns whether one was, within `timeout_s` (a bound against a hang)."""
        with self._cv:
            return self._cv.wait_for(
                lambda: self._plan is not None or self._error is not None, timeout_s
            )

    def close(self, timeout_s: float = 5.0) -> None:
        """Stops the thread and joins it (a solve in progress finishes first)."""
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        """Whether the thread still runs."""
        return self._thread.is_alive()

    def _run(self) -> None:
        """Solves the latest posed problem, publishes its plan, waits for the next."""
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._problem is not None or self._stopping)
                if self._stopping:
                    return
                p, self._problem = self._problem, None
            assert p is not None
            try:
                depth = self.solver.solve(
                    p.e0, p.force_n, p.k_eff, p.desired_n, p.period_s, p.joints
                )
            except Exception:  # handed to the tick, which raises it
                with self._cv:
                    self._error = traceback.format_exc()
                    self._cv.notify_all()
                return
            with self._cv:
                self._plan = MpcPlan(depth, p.index, p.posed_ns)
                self._finished += 1
                self._cv.notify_all()


def mpc_worker_main(
    conn: Any, priority: int | None = None, max_duty: float = WORKER_MAX_DUTY
) -> None:
    """The MPC worker process: serves one session at a time until told to stop or the engine's
    end closes. In: a control ("session", id, MpcConfig) (a fresh solver for that session) or
    ("stop",), and problems (`encode_problem`). Out: a plan per problem solved, or a control
    ("error", session, traceback).

    Args:
        conn: its end of the engine's pipe.
        priority: its SCHED_FIFO priority (None: the normal policy).
        max_duty: the share of a CPU its solves may take (it rests after each accordingly).
    """
    if priority is not None:
        request_realtime_priority(priority)  # refused: it runs at the normal policy
    solver: MpcSolver | None = None
    session = -1
    rest_s = 0.0
    while True:
        time.sleep(rest_s)
        try:
            messages = [conn.recv_bytes()]
            while conn.poll():  # all that queued during the last solve: the latest problem wins
                messages.append(conn.recv_bytes())
        except (EOFError, OSError):
            return
        latest: MpcProblem | None = None
        for m in messages:
            if m[:1] == _CONTROL:
                control = pickle.loads(m[1:])
                if control[0] == "stop":
                    return
                session, solver, latest = control[1], MpcSolver(control[2]), None
            elif m[:1] == _PROBLEM:
                s, problem = decode_problem(m)
                if s == session:
                    latest = problem
        if latest is None or solver is None:
            rest_s = 0.0
            continue
        p = latest
        cpu0 = time.thread_time()  # its own CPU time: what the others lose to it
        try:
            depth = solver.solve(p.e0, p.force_n, p.k_eff, p.desired_n, p.period_s, p.joints)
        except Exception:
            with contextlib.suppress(OSError):
                _send_control(conn, "error", session, traceback.format_exc())
            continue
        rest_s = (time.thread_time() - cpu0) * (1.0 / max_duty - 1.0)
        try:
            conn.send_bytes(_encode_plan(session, MpcPlan(depth, p.index, p.posed_ns)))
        except OSError:  # the engine is gone
            return


class MpcWorker:
    """Starts the MPC worker process; `engine_end` is the pipe end to hand to the engine.

    The UI process starts it beside the engine (a daemonic process cannot have children).

    Args:
        priority: its SCHED_FIFO priority, below the engine's (None: the normal policy, where
            on the loaded VM it waited for the CPU: 199-363 plans in 2000 periods).
    """

    def __init__(self, priority: int | None = None) -> None:
        ctx = mp.get_context("spawn")
        self.engine_end, worker_end = ctx.Pipe()
        self.process = ctx.Process(
            target=mpc_worker_main,
            args=(worker_end, priority),
            name="telehaptics-mpc",
            daemon=True,
        )
        self.process.start()
        worker_end.close()

    def release_engine_end(self) -> None:
        """Closes this process's copy of the engine's end once the engine holds it."""
        self.engine_end.close()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stops the worker (idempotent): it exits once the engine's end has closed; one in a
        solve (milliseconds) is terminated after a short wait."""
        with contextlib.suppress(OSError):  # still ours (not handed to an engine): say so
            _send_control(self.engine_end, "stop")
        stop_process(self.process, self.engine_end, timeout_s)


class PipeBackend:
    """The engine's side of the MPC worker process, for one session.

    One problem is in flight at a time: a newer one waits here (the latest wins) until the
    worker answers, so the pipe never fills and `post` never blocks the tick.

    Args:
        conn: the engine's end of the worker's pipe.
        session: this session's number (the worker's answers for another are dropped).
        config: the MPC's settings (the worker builds a fresh solver with them).
    """

    def __init__(self, conn: Any, session: int, config: MpcConfig) -> None:
        self.conn, self.session = conn, session
        self.superseded = 0
        self._in_flight = False
        self._pending: MpcProblem | None = None
        self._closed = False
        _send_control(conn, "session", session, config)

    def post(self, problem: MpcProblem) -> None:
        """Sends the problem (~60 floats), or keeps it until the one in flight is answered."""
        if self._in_flight:
            if self._pending is not None:
                self.superseded += 1
            self._pending = problem
            return
        self.conn.send_bytes(encode_problem(self.session, problem))
        self._in_flight = True

    def take(self) -> tuple[MpcPlan | None, int]:
        """Drains the worker's answers (this session's latest plan, and how many) and sends
        the problem that waited, if any."""
        plan, n, conn = None, 0, self.conn
        try:
            while conn.poll():
                message = conn.recv_bytes()
                if message[:1] == _CONTROL:  # ("error", session, traceback)
                    control = pickle.loads(message[1:])
                    if control[1] == self.session:
                        raise RuntimeError(f"the MPC worker failed:\n{control[2]}")
                    continue
                session, answer = _decode_plan(message)
                if session == self.session:
                    plan, n = answer, n + 1
                    self._in_flight = False
        except (EOFError, OSError) as err:
            raise RuntimeError(f"the MPC worker is gone ({err!r})") from err
        if not self._in_flight and self._pending is not None:
            self.conn.send_bytes(encode_problem(self.session, self._pending))
            self._pending, self._in_flight = None, True
        return plan, n

    def close(self) -> None:
        """This session ends (the process serves the next one; it stops with the engine)."""
        self._closed = True

    @property
    def alive(self) -> bool:
        """Whether this session still uses the worker."""
        return not self._closed


# -- the tick's side -----------------------------------------------------------------------------


class AsyncMpc:
    """The MPC solved by a worker; `solve` returns the latest finished plan's depth at once.

    Args:
        config: the MPC's settings (the session's `MpcSolver.config`).
        backend: the worker (`PipeBackend` or `ThreadBackend`).
        now_ns: the owner's clock (the engine's), for the plans' ages.

    Attributes:
        posed: problems posed (calls of `solve`); solves: plans the tick received.
    """

    def __init__(
        self,
        config: MpcConfig,
        backend: Backend,
        now_ns: Callable[[], int] = time.perf_counter_ns,
    ) -> None:
        self.config, self.backend, self.now_ns = config, backend, now_ns
        self.posed = self.solves = 0
        self.plan: MpcPlan | None = None  # the latest the tick received

    def solve(
        self,
        e0: float,
        force_n: float,
        k_eff: float,
        desired_n: float,
        period_s: float,
        joints: JointLimits | None = None,
    ) -> float:
        """Poses this period's problem, takes the plans finished since the last period and
        returns the latest plan's depth (`MpcSolver.solve`'s arguments; see `apply_plan`).

        Raises:
            RuntimeError: the worker failed or was closed.
        """
        if not self.backend.alive:
            self.poll()  # a worker that failed says why
            raise RuntimeError("the MPC worker is closed")
        self.posed += 1
        problem = MpcProblem(
            self.posed, self.now_ns(), e0, force_n, k_eff, desired_n, period_s, joints
        )
        self.backend.post(problem)  # first: a worker free again takes this one, the latest
        self.poll()
        return apply_plan(self.plan, e0, force_n, desired_n, self.config.max_speed_m_s * period_s)

    def poll(self) -> None:
        """Takes the plans that finished (`solve` does; tests call it to see one land).

        Raises:
            RuntimeError: the worker failed.
        """
        plan, n = self.backend.take()
        if plan is not None:
            self.plan = plan
            self.solves += n

    def plan_age_ms(self) -> float:
        """How long ago, on the owner's clock, the problem of the plan in force was posed (nan
        before the first plan). It grows while no newer plan arrives."""
        plan = self.plan
        return math.nan if plan is None else 1e-6 * (self.now_ns() - plan.posed_ns)

    def plan_age_periods(self) -> int:
        """Problems posed since the plan in force's (-1 before the first plan)."""
        plan = self.plan
        return -1 if plan is None else self.posed - plan.index

    @property
    def superseded(self) -> int:
        """Problems a newer one replaced before the worker took them (thread worker)."""
        return self.backend.superseded

    @property
    def alive(self) -> bool:
        """Whether the worker still serves this session."""
        return self.backend.alive

    def close(self) -> None:
        """Stops the worker (a thread) or ends this session on it (a process)."""
        self.backend.close()


def thread_mpc(
    config: MpcConfig,
    now_ns: Callable[[], int] = time.perf_counter_ns,
    solver: Solver | None = None,
) -> AsyncMpc:
    """An `AsyncMpc` on a worker thread (default solver: a fresh `MpcSolver(config)`)."""
    return AsyncMpc(config, ThreadBackend(solver or MpcSolver(config)), now_ns)
