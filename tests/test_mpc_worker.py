"""000's MPC off the tick (teleop.engine.mpc_worker): the latest finished plan, its age, the
speed bound on stale plans, the worker's lifecycle, and the headless session left synchronous.

The worker is a real thread; the tests never wait on wall-clock speed: a stub solver solves only
when the test lets it (a semaphore), ages are read on a fake clock, and the waits' timeouts only
bound a hang.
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
from teleop.engine.mpc_worker import AsyncMpc, MpcPlan, apply_plan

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


@pytest.fixture
def gated() -> Iterator[tuple[AsyncMpc, _Gate, _Clock]]:
    gate, clock = _Gate(), _Clock()
    mpc = AsyncMpc(MpcConfig(), clock, solver=gate)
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
    assert mpc.wait_for_solves(1, HANG_S)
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
    assert mpc.wait_for_solves(2, HANG_S)
    assert mpc.plan is not None and mpc.plan.index == 2 and mpc.plan.posed_ns == 4_000_000
    # The worker takes the latest problem posed: the third and fourth were superseded.
    gate.step()
    assert mpc.wait_for_solves(3, HANG_S)
    assert mpc.plan is not None and mpc.plan.index == 5 and mpc.superseded == 2
    assert [e0 for e0, _ in gate.seen] == [1e-3, 1e-3 + 0.25 * STEP_M, 1e-3]


def test_a_stale_plan_never_moves_the_demand_faster_than_the_mpcs_bound() -> None:
    plan = MpcPlan(depth_m=2e-3, index=1, posed_ns=0)
    assert apply_plan(plan, 2e-3 - 0.3 * STEP_M, 0.0, 20.0, STEP_M) == 2e-3
    assert apply_plan(plan, 1e-3, 0.0, 20.0, STEP_M) == 1e-3 + STEP_M  # held to one step
    assert apply_plan(plan, 3e-3, 0.0, 20.0, STEP_M) == 3e-3 - STEP_M
    # Before the first plan: hold, or back off when pressing harder than F_d.
    assert apply_plan(None, 1e-3, 10.0, 20.0, STEP_M) == 1e-3
    assert apply_plan(None, 1e-3, 30.0, 20.0, STEP_M) == 1e-3 - STEP_M


def test_the_worker_reads_its_own_copy_of_the_problem(
    gated: tuple[AsyncMpc, _Gate, _Clock],
) -> None:
    """The session may reuse its arrays next tick; the worker solves what was posed."""
    mpc, gate, _ = gated
    q = np.zeros(7)
    joints = JointLimits(q, q - 1, q + 1, q + 0.1, q + 2, q, q + 0.5, q + 80)
    mpc.solve(1e-3, 10.0, 5e4, 20.0, PERIOD_S, joints)
    q[:] = 9.0  # overwritten in place after the call
    gate.step()
    assert mpc.wait_for_solves(1, HANG_S)
    seen = gate.seen[0][1]
    assert seen is not None and not np.shares_memory(seen.q_rad, q)
    np.testing.assert_array_equal(seen.q_rad, np.zeros(7))
    np.testing.assert_array_equal(seen.tau_max_nm, np.full(7, 80.0))


def test_the_worker_solves_as_the_synchronous_solver_does() -> None:
    args = (0.0, 10.0, 5e4, 20.0, PERIOD_S, None)
    mpc = AsyncMpc(MpcConfig())
    try:
        mpc.solve(*args)
        assert mpc.wait_for_solves(1, HANG_S)
        assert mpc.plan is not None
        assert mpc.plan.depth_m == MpcSolver(MpcConfig()).solve(*args)
        assert mpc.failures == 0
    finally:
        mpc.close()


def test_a_closed_worker_leaves_no_thread_and_refuses_more_problems() -> None:
    gate = _Gate()
    mpc = AsyncMpc(MpcConfig(), _Clock(), solver=gate)
    _pose(mpc, 0.0)
    gate.step()
    assert mpc.wait_for_solves(1, HANG_S)
    _pose(mpc, 0.0)  # a solve in progress when it is closed: it finishes, then the thread ends
    assert gate.started.acquire(timeout=HANG_S)
    gate.go.release()
    mpc.close(timeout_s=HANG_S)
    assert not mpc.alive
    assert not [t for t in threading.enumerate() if t.name == "telehaptics-mpc"]
    with pytest.raises(RuntimeError, match="closed"):
        _pose(mpc, 0.0)


def test_a_failing_solver_is_reported_to_the_tick() -> None:
    class Broken:
        def solve(self, *args: object) -> float:
            raise ValueError("no workspace")

    mpc = AsyncMpc(MpcConfig(), _Clock(), solver=Broken())
    try:
        _pose(mpc, 0.0)
        assert mpc.wait_for_solves(1, HANG_S)  # returns on the error
        with pytest.raises(RuntimeError, match="MPC worker failed") as err:
            _pose(mpc, 0.0)
        assert isinstance(err.value.__cause__, ValueError)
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
