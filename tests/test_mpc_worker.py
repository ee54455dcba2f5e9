"""000's MPC off the tick (teleop.engine.mpc_worker): the latest finished plan, its age, the
speed bound on stale plans, the thread and process workers' lifecycles, and the headless
session left synchronous.

The workers are a real thread and a real process; the tests never wait on wall-clock speed: a
stub solver solves only when the test lets it (a semaphore), ages are read on a fake clock, and
the waits' timeouts only bound a hang.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator

import numpy as np
import pytest

from teleop.config import Config
from teleop.config_io import apply_overrides
from teleop.control.force_laws import JointLimits, MpcConfig, MpcSolver
from teleop.engine.mpc_worker import (
    AsyncMpc,
    MpcPlan,
    MpcProblem,
    MpcWorker,
    PipeBackend,
    ThreadBackend,
    apply_plan,
    decode_problem,
    encode_problem,
    thread_mpc,
)

HANG_S = 30.0  # a bound against a hang, never a timing check
PERIOD_S = 0.004
STEP_M = MpcConfig().max_speed_m_s * PERIOD_S  # the MPC's speed bound over one period


class _Gate:
    """A solver that solves only when the test lets it: each call announces itself on
    `started`, waits for `go`, and returns the depth it was given plus `offset_m`."""

    def __init__(self, offset_m: float = 0.5 * STEP_M) -> None:
        self.offset_m = offset_m
        self.started = threading.Semaphore(0)
        self.go = threading.Semaphore(0)
        self.seen: list[tuple[float, JointLimits | None]] = []

    def solve(
        self,
        e0: float,
        force_n: float,
        k_eff: float,
        desired_n: float,
        period_s: float,
        joints: JointLimits | None = None,
    ) -> float:
        self.seen.append((e0, joints))
        self.started.release()
        assert self.go.acquire(timeout=HANG_S), "the test never let the solve finish"
        return e0 + self.offset_m

    def in_solve(self) -> None:
        """Waits until the worker is in a solve (it has taken a problem)."""
        assert self.started.acquire(timeout=HANG_S), "the worker never started a solve"

    def step(self) -> None:
        """Waits for the worker to be in a solve, then lets it finish."""
        self.in_solve()
        self.go.release()


class _Clock:
    """A fake nanosecond clock that moves only when told."""

    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        return self.ns


def _pose(mpc: AsyncMpc, e0: float, force_n: float = 10.0) -> float:
    """One period's call, as the hybrid controller makes it."""
    return mpc.solve(e0, force_n, 5e4, 20.0, PERIOD_S, None)


def _land(mpc: AsyncMpc) -> None:
    """Waits for the thread's next plan and lets the tick take it."""
    assert isinstance(mpc.backend, ThreadBackend)
    assert mpc.backend.wait_for_plan(HANG_S)
    mpc.poll()


def _joints(value: float = 0.0) -> JointLimits:
    q = np.full(7, value)
    return JointLimits(q, q - 1, q + 1, q + 0.1, q + 2, q + 3, q + 0.5, q + 80)


@pytest.fixture
def gated() -> Iterator[tuple[AsyncMpc, _Gate, _Clock]]:
    gate, clock = _Gate(), _Clock()
    mpc = thread_mpc(MpcConfig(), clock, gate)
    yield mpc, gate, clock
    gate.go.release(100)  # whatever it waits on, let it go
    mpc.close()


def test_the_tick_gets_the_latest_finished_plan_and_its_age_grows_until_the_next(
    gated: tuple[AsyncMpc, _Gate, _Clock],
) -> None:
    mpc, gate, clock = gated
    # No plan yet: the solver's own fallback (hold the depth below F_d), and no age.
    assert _pose(mpc, 1e-3) == 1e-3
    assert math.isnan(mpc.plan_age_ms()) and mpc.plan_age_periods() == -1
    gate.step()  # the first problem solved
    _land(mpc)
    assert mpc.plan == MpcPlan(1e-3 + 0.5 * STEP_M, 1, 0)
    clock.ns += 4_000_000
    assert mpc.plan_age_ms() == 4.0
    # The next period applies that plan at once; the worker takes the second problem.
    assert _pose(mpc, 1e-3 + 0.25 * STEP_M) == 1e-3 + 0.5 * STEP_M
    assert mpc.plan_age_periods() == 1
    gate.in_solve()
    # While no solve finishes, the plan in force ages, by the clock and in periods posed.
    for k in range(2, 5):
        clock.ns += 4_000_000
        _pose(mpc, 1e-3)
        assert mpc.plan_age_ms() == 4.0 * k and mpc.plan_age_periods() == k
    assert mpc.solves == 1 and mpc.posed == 5
    gate.go.release()  # the second problem (posed at 4 ms) done
    _land(mpc)
    assert mpc.plan is not None and mpc.plan.index == 2 and mpc.plan.posed_ns == 4_000_000
    # The worker takes the latest problem posed: the third and fourth were superseded.
    gate.step()
    _land(mpc)
    assert mpc.plan is not None and mpc.plan.index == 5 and mpc.superseded == 2
    assert mpc.solves == 3
    assert [e0 for e0, _ in gate.seen] == [1e-3, 1e-3 + 0.25 * STEP_M, 1e-3]


def test_a_stale_plan_never_moves_the_demand_faster_than_the_mpcs_bound() -> None:
    plan = MpcPlan(depth_m=2e-3, index=1, posed_ns=0)
    assert apply_plan(plan, 2e-3 - 0.3 * STEP_M, 0.0, 20.0, STEP_M) == 2e-3
    assert apply_plan(plan, 1e-3, 0.0, 20.0, STEP_M) == 1e-3 + STEP_M  # held to one step
    assert apply_plan(plan, 3e-3, 0.0, 20.0, STEP_M) == 3e-3 - STEP_M
    # Before the first plan: hold, or back off when pressing harder than F_d.
    assert apply_plan(None, 1e-3, 10.0, 20.0, STEP_M) == 1e-3
    assert apply_plan(None, 1e-3, 30.0, 20.0, STEP_M) == 1e-3 - STEP_M


def test_the_thread_reads_its_own_copy_of_the_problem(
    gated: tuple[AsyncMpc, _Gate, _Clock],
) -> None:
    """The session may reuse its arrays next tick; the worker solves what was posed."""
    mpc, gate, _ = gated
    joints = _joints()
    mpc.solve(1e-3, 10.0, 5e4, 20.0, PERIOD_S, joints)
    joints.q_rad[:] = 9.0  # overwritten in place after the call
    gate.step()
    _land(mpc)
    seen = gate.seen[0][1]
    assert seen is not None and not np.shares_memory(seen.q_rad, joints.q_rad)
    np.testing.assert_array_equal(seen.q_rad, np.zeros(7))
    np.testing.assert_array_equal(seen.tau_max_nm, np.full(7, 80.0))


def test_a_problem_travels_to_the_process_bit_for_bit() -> None:
    problem = MpcProblem(7, 123_456_789_012, 1e-3 / 3, 12.5, 4.2e4, 20.0, PERIOD_S, _joints(0.1))
    session, back = decode_problem(encode_problem(3, problem))
    assert session == 3 and back.joints is not None and problem.joints is not None
    assert (back.index, back.posed_ns, back.e0, back.force_n, back.k_eff) == (
        7,
        123_456_789_012,
        1e-3 / 3,
        12.5,
        4.2e4,
    )
    for name in ("q_rad", "q_min_rad", "dq_de", "tau_gravity_nm", "tau_max_nm"):
        np.testing.assert_array_equal(getattr(back.joints, name), getattr(problem.joints, name))
    _, bare = decode_problem(encode_problem(3, MpcProblem(1, 0, 0.0, 0.0, 1.0, 1.0, 1.0, None)))
    assert bare.joints is None


@pytest.fixture
def process() -> Iterator[MpcWorker]:
    worker = MpcWorker()
    yield worker
    worker.stop()
    assert not worker.process.is_alive()


def _answer(backend: PipeBackend) -> MpcPlan:
    """Waits for the process's next answer for this session."""
    while True:
        assert backend.conn.poll(HANG_S), "the worker process never answered"
        plan, _ = backend.take()
        if plan is not None:
            return plan


def test_the_process_solves_as_the_synchronous_solver_does_one_problem_at_a_time(
    process: MpcWorker,
) -> None:
    config = MpcConfig()
    backend = PipeBackend(process.engine_end, 1, config)
    args = (0.0, 10.0, 5e4, 20.0, PERIOD_S, _joints())
    backend.post(MpcProblem(1, 0, *args))
    # Posted while the first is in flight: they wait here, the latest replacing the other,
    # so the pipe never fills whatever the worker's pace.
    backend.post(MpcProblem(2, 4, *args))
    backend.post(MpcProblem(3, 8, 1e-4, *args[1:]))
    assert backend.superseded == 1
    first = _answer(backend)  # and the third goes out
    assert first == MpcPlan(MpcSolver(config).solve(*args), 1, 0)
    assert _answer(backend).index == 3
    # A new session (a rebuilt engine session): a fresh solver; the old session's answers
    # are dropped.
    backend.post(MpcProblem(4, 12, *args))
    fresh = PipeBackend(process.engine_end, 2, config)
    fresh.post(MpcProblem(1, 16, *args))
    plan = _answer(fresh)
    assert plan.index == 1 and plan.posed_ns == 16 and plan.depth_m == first.depth_m


def test_a_closed_thread_leaves_no_thread_and_refuses_more_problems() -> None:
    gate = _Gate()
    mpc = thread_mpc(MpcConfig(), _Clock(), gate)
    _pose(mpc, 0.0)
    gate.step()
    _land(mpc)
    _pose(mpc, 0.0)  # a solve in progress when it is closed: it finishes, then the thread ends
    gate.in_solve()
    gate.go.release()
    mpc.close()
    assert not mpc.alive
    assert not [t for t in threading.enumerate() if t.name == "telehaptics-mpc"]
    with pytest.raises(RuntimeError, match="closed"):
        _pose(mpc, 0.0)


def test_a_failing_solver_is_reported_to_the_tick() -> None:
    class Broken:
        def solve(self, *args: object) -> float:
            raise ValueError("no workspace")

    mpc = thread_mpc(MpcConfig(), _Clock(), Broken())
    try:
        _pose(mpc, 0.0)
        assert isinstance(mpc.backend, ThreadBackend) and mpc.backend.wait_for_plan(HANG_S)
        with pytest.raises(RuntimeError, match=r"(?s)MPC worker failed.*no workspace"):
            _pose(mpc, 0.0)
    finally:
        mpc.close()
    assert not mpc.alive


def test_a_headless_session_keeps_the_synchronous_solver() -> None:
    """`telehaptics run`, replays and experiments build the session alone: the MPC stays in
    the tick (only the engine swaps it), so their results stay deterministic."""
    from teleop.session import Session

    config = apply_overrides(
        Config(),
        {
            "teleop.controller.mode": "hybrid_force",
            "haptics.sensorless.enabled": True,
            "teleop.controller.hybrid.force_law": "mpc",
        },
        "test",
    )
    with Session(config) as session:
        assert session.contact_estimator is not None
        assert type(session.contact_estimator.mpc) is MpcSolver
