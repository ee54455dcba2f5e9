"""000's MPC off the engine's tick: `AsyncMpc` solves in its own thread, the tick applies plans.

The hybrid controller calls `solve(...)` once per outer period (every fourth tick) and uses the
depth it returns. Solved in the tick, the QP takes 0.8 ms median and 3.6 ms p99 on the 2-vCPU
VM, which a 1 ms tick cannot hold. `AsyncMpc` presents the same `solve(...)`: each call poses
the period's problem to a worker thread and returns at once the depth of the latest *finished*
plan, a period or more old; the worker solves the latest problem posed (older unsolved ones are
superseded) with its own `MpcSolver`, so warm starts carry over as before.

A thread, not a process: OSQP's C solve releases the GIL (measured: a thread that holds it
would stop the tick thread for the whole solve; during `osqp_solve` the tick ran), and the
engine process is daemonic, so it cannot start a child. The Python and scipy work around the
solve (~0.3 ms of building the QP's matrices) holds the GIL; the engine lowers the interpreter's
switch interval (`SWITCH_INTERVAL_S`) so that a tick waiting for it waits ~0.1 ms, not 5 ms.

Only the engine uses it: headless runs (`telehaptics run`, replays, experiments) keep the
synchronous `MpcSolver`, so their results stay deterministic. Nothing here reads the wall
clock except through the `now_ns` it is given.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from teleop.control.force_laws import JointLimits, MpcConfig, MpcSolver

# The interpreter's switch interval in the engine process while a worker runs: how long a
# thread waiting for the GIL (the tick, after its sleep) lets the holder (the worker building
# its QP) run before forcing a switch. Python's default is 5 ms, five ticks.
SWITCH_INTERVAL_S = 1e-4


class Solver(Protocol):
    """What the worker solves with: `MpcSolver` (tests pass stubs)."""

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


def _copied(joints: JointLimits | None) -> JointLimits | None:
    """The limits with their own arrays: the worker reads them while the session steps on."""
    if joints is None:
        return None
    return JointLimits(*(np.array(a, dtype=float) for a in vars(joints).values()))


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


class AsyncMpc:
    """The MPC solved in a worker thread; `solve` returns the latest finished plan's depth.

    Args:
        config: the MPC's settings (the session's `MpcSolver.config`).
        now_ns: the owner's clock (the engine's), for the plans' ages.
        solver: what the worker solves with (default a fresh `MpcSolver(config)`).

    Attributes:
        posed: problems posed (calls of `solve`); solves: plans finished; superseded: problems
            replaced by a newer one before the worker took them.
        error: the worker's exception, re-raised by the next `solve` (then the worker is gone).
    """

    def __init__(
        self,
        config: MpcConfig,
        now_ns: Callable[[], int] = time.perf_counter_ns,
        solver: Solver | None = None,
    ) -> None:
        self.config, self.now_ns = config, now_ns
        self.solver: Solver = solver if solver is not None else MpcSolver(config)
        self.posed = self.solves = self.superseded = 0
        self.error: BaseException | None = None
        self._plan: MpcPlan | None = None
        self._problem: MpcProblem | None = None  # posed, not yet taken by the worker
        self._stopping = False
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="telehaptics-mpc", daemon=True)
        self._thread.start()

    # -- the tick's side ------------------------------------------------------------------------

    def solve(
        self,
        e0: float,
        force_n: float,
        k_eff: float,
        desired_n: float,
        period_s: float,
        joints: JointLimits | None = None,
    ) -> float:
        """Poses this period's problem and returns the latest finished plan's depth at once
        (`MpcSolver.solve`'s arguments; see `apply_plan`).

        Raises:
            RuntimeError: the worker failed (its exception is the cause) or was closed.
        """
        if self.error is not None:
            raise RuntimeError("the MPC worker failed") from self.error
        if self._stopping:
            raise RuntimeError("the MPC worker is closed")
        self.posed += 1
        problem = MpcProblem(
            self.posed, self.now_ns(), e0, force_n, k_eff, desired_n, period_s, _copied(joints)
        )
        with self._cv:
            if self._problem is not None:
                self.superseded += 1
            self._problem = problem
            plan = self._plan
            self._cv.notify_all()
        return apply_plan(plan, e0, force_n, desired_n, self.config.max_speed_m_s * period_s)

    @property
    def plan(self) -> MpcPlan | None:
        """The latest finished plan (None before the first)."""
        return self._plan

    def plan_age_ms(self) -> float:
        """How long ago, on the owner's clock, the latest finished plan's problem was posed
        (nan before the first plan). It grows while no solve finishes."""
        plan = self._plan
        return math.nan if plan is None else 1e-6 * (self.now_ns() - plan.posed_ns)

    def plan_age_periods(self) -> int:
        """Problems posed since the latest finished plan's (-1 before the first plan)."""
        plan = self._plan
        return -1 if plan is None else self.posed - plan.index

    @property
    def failures(self) -> int:
        """Solves OSQP failed (the worker's solver's count; 0 for a stub without one)."""
        return int(getattr(self.solver, "failures", 0))

    def wait_for_solves(self, solves: int, timeout_s: float) -> bool:
        """Blocks until `solves` plans have finished (tests; never the tick).

        Returns:
            Whether they had within `timeout_s` (a bound against a hang, not a timing check).
        """
        with self._cv:
            return self._cv.wait_for(
                lambda: self.solves >= solves or self.error is not None, timeout_s
            )

    def close(self, timeout_s: float = 5.0) -> None:
        """Stops the worker and joins its thread (a solve in progress finishes first)."""
        with self._cv:
            self._stopping = True
            self._cv.notify_all()
        self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        """Whether the worker thread still runs."""
        return self._thread.is_alive()

    # -- the worker's side ----------------------------------------------------------------------

    def _run(self) -> None:
        """Solves the latest posed problem, publishes its plan, waits for the next."""
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._problem is not None or self._stopping)
                if self._stopping:
                    return
                problem, self._problem = self._problem, None
            assert problem is not None
            try:
                depth = self.solver.solve(
                    problem.e0,
                    problem.force_n,
                    problem.k_eff,
                    problem.desired_n,
                    problem.period_s,
                    problem.joints,
                )
            except BaseException as err:  # handed to the tick, which reports it and stops
                with self._cv:
                    self.error = err
                    self._cv.notify_all()
                return
            with self._cv:
                self._plan = MpcPlan(depth, problem.index, problem.posed_ns)
                self.solves += 1
                self._cv.notify_all()
