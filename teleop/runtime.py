"""Runners for `Session.step`: deterministic (no pacing) and real-time (paced to 1 kHz).

The real-time runner schedules ticks on a fixed deadline grid. It sleeps until shortly before a
deadline, then spins; it never runs ticks back to back to catch up: when a tick overruns, the
grid slots it missed are dropped and counted, and simulated time advances by one fixed step per
executed tick only. Clocks are injected, so tests drive the runner with a `ManualClock`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TypeVar

import numpy as np
import numpy.typing as npt

_SnapshotT_co = TypeVar("_SnapshotT_co", covariant=True)
_SnapshotT = TypeVar("_SnapshotT")


class Steppable(Protocol[_SnapshotT_co]):
    """What a runner drives: `Session` and test doubles alike; `step` returns a snapshot."""

    dt_s: float
    stage_ns: npt.NDArray[np.int64]  # (n_stages,) cost of the last tick per stage

    def step(self, dt_s: float) -> _SnapshotT_co:
        """Runs one tick."""
        ...


class Clock(Protocol):
    """A monotonic clock in integer nanoseconds that can wait for a deadline."""

    def now_ns(self) -> int:
        """Current time."""
        ...

    def sleep_until(self, deadline_ns: int) -> None:
        """Returns at (or as soon as possible after) `deadline_ns`."""
        ...


class MonotonicClock:
    """The host's monotonic clock with a hybrid wait: sleep, then spin the last `spin_ns`.

    Args:
        spin_ns: how long before the deadline to stop sleeping (covers the kernel's overshoot).
    """

    def __init__(self, spin_ns: int = 200_000) -> None:
        self.spin_ns = spin_ns

    def now_ns(self) -> int:
        """Current time from `time.perf_counter_ns` (CLOCK_MONOTONIC on Linux)."""
        return time.perf_counter_ns()

    def sleep_until(self, deadline_ns: int) -> None:
        """Sleeps until `spin_ns` before the deadline, then busy-waits for it."""
        now = time.perf_counter_ns()
        coarse = deadline_ns - self.spin_ns - now
        if coarse > 0:
            time.sleep(coarse * 1e-9)
        while time.perf_counter_ns() < deadline_ns:
            pass


class ManualClock:
    """A clock that moves only when told: `sleep_until` jumps to the deadline, `advance` adds."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now = start_ns

    def now_ns(self) -> int:
        """Current fake time."""
        return self._now

    def sleep_until(self, deadline_ns: int) -> None:
        """Jumps to the deadline when it is in the future."""
        self._now = max(self._now, deadline_ns)

    def advance(self, ns: int) -> None:
        """Moves time forward by `ns` (a tick's cost, or a host stall)."""
        self._now += ns


@dataclass(frozen=True)
class Percentiles:
    """p50 / p99 / max of a sample, in microseconds."""

    p50: float
    p99: float
    max: float

    @staticmethod
    def of_ns(values_ns: npt.NDArray[np.int64]) -> Percentiles:
        """Percentiles of nanosecond samples, reported in microseconds (zeros when empty)."""
        if values_ns.size == 0:
            return Percentiles(0.0, 0.0, 0.0)
        p50, p99 = np.percentile(values_ns, (50.0, 99.0))
        return Percentiles(float(p50) / 1e3, float(p99) / 1e3, float(values_ns.max()) / 1e3)


def stage_stats(
    stage_names: tuple[str, ...], stage_ns: npt.NDArray[np.int64]
) -> dict[str, Percentiles]:
    """Per-stage cost percentiles from an (n_ticks, n_stages) array of nanoseconds."""
    assert stage_ns.ndim == 2 and stage_ns.shape[1] == len(stage_names)
    return {name: Percentiles.of_ns(stage_ns[:, i]) for i, name in enumerate(stage_names)}


@dataclass(frozen=True)
class FreeRunStats:
    """What a deterministic run measured."""

    steps: int
    wall_s: float
    stage_ns: npt.NDArray[np.int64]  # (steps, n_stages)

    @property
    def steps_per_s(self) -> float:
        """Executed steps per wall-clock second."""
        return self.steps / self.wall_s if self.wall_s > 0 else 0.0


def run_deterministic(
    session: Steppable[_SnapshotT],
    steps: int,
    on_step: Callable[[_SnapshotT], None] | None = None,
    clock: Callable[[], int] = time.perf_counter_ns,
) -> FreeRunStats:
    """Runs `steps` ticks back to back with no pacing (bench, tests, replay, experiments).

    Args:
        session: what to step; each tick is `session.step(session.dt_s)`.
        steps: number of ticks.
        on_step: called with each tick's snapshot (to record trajectories).
        clock: nanosecond clock for the wall time (only timing, never the simulation).

    Returns:
        Wall time and the per-stage cost of every tick.
    """
    stage_ns = np.zeros((steps, session.stage_ns.shape[0]), dtype=np.int64)
    dt_s = session.dt_s
    start = clock()
    for i in range(steps):
        snapshot = session.step(dt_s)
        stage_ns[i] = session.stage_ns
        if on_step is not None:
            on_step(snapshot)
    return FreeRunStats(steps=steps, wall_s=(clock() - start) * 1e-9, stage_ns=stage_ns)


@dataclass(frozen=True)
class PacedStats:
    """What a paced run measured.

    Attributes:
        slots: deadline-grid slots that elapsed (executed + dropped).
        executed: ticks that ran.
        dropped_ticks: slots skipped because a tick (or a host stall) overran them.
        lateness_ns: (executed,) start time minus deadline of each tick: the period error. It
            stays under one period by construction (later slots are dropped instead).
        start_ns: (executed,) clock time at which each tick started.
        late_threshold_ns: the lateness above which a tick counts as late.
        wall_s: elapsed wall time from the first deadline to the end of the last tick.
        stage_ns: (executed, n_stages) per-stage cost.
    """

    slots: int
    executed: int
    dropped_ticks: int
    lateness_ns: npt.NDArray[np.int64]
    start_ns: npt.NDArray[np.int64]
    late_threshold_ns: int
    wall_s: float
    stage_ns: npt.NDArray[np.int64]

    @property
    def rate_hz(self) -> float:
        """Executed ticks per wall-clock second."""
        return self.executed / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def late_share(self) -> float:
        """Share of executed ticks that started more than the threshold after their deadline."""
        if self.executed == 0:
            return 0.0
        return float(np.count_nonzero(self.lateness_ns > self.late_threshold_ns)) / self.executed

    @property
    def max_gap_us(self) -> float:
        """Longest interval between two executed tick starts (a host stall shows here)."""
        if self.executed < 2:
            return 0.0
        return float(np.diff(self.start_ns).max()) / 1e3

    @property
    def period_error_us(self) -> Percentiles:
        """p50 / p99 / max of the tick lateness."""
        return Percentiles.of_ns(self.lateness_ns)


def request_realtime_priority(priority: int = 50) -> str:
    """Asks for SCHED_FIFO for this process (root or CAP_SYS_NICE).

    Returns:
        "fifo" when granted, else "other (SCHED_FIFO refused: ...)"; never raises.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return "fifo"
    except (PermissionError, OSError, AttributeError) as err:
        return f"other (SCHED_FIFO refused: {err})"


def stall_gap_ns(previous_start_ns: int | None, start_ns: int, threshold_ns: int) -> int:
    """The gap between two ticks' starts when it is a stall (over `threshold_ns`), else 0.

    A stall is a fault, not lateness: the whole host paused (tens to hundreds of ms here), so
    the slave must not act on a master sample that old.
    """
    if previous_start_ns is None:
        return 0
    gap = start_ns - previous_start_ns
    return gap if gap > threshold_ns else 0


class DeadlineGrid:
    """The 1 kHz deadline grid: wait for the next slot, never burst, count the slots skipped.

    `wait()` sleeps until the current slot's deadline and returns (start, lateness). A tick is
    never more than one period late: when a whole period or more has passed (a long tick, a host
    stall), the slots behind the newest elapsed deadline are dropped and counted. `advance()`
    moves to the next slot after the tick ran. Shared by `run_paced` and the engine process.

    Args:
        clock: the time source.
        period_ns: the grid period.
    """

    def __init__(self, clock: Clock, period_ns: int) -> None:
        if period_ns < 1:
            raise ValueError(f"deadline grid: period_ns must be >= 1, got {period_ns}")
        self.clock, self.period_ns = clock, period_ns
        self.first_deadline = clock.now_ns() + period_ns
        self.slot = 0
        self.dropped = 0

    def wait(self, limit_slot: int | None = None) -> tuple[int, int] | None:
        """Waits for the slot; returns (start_ns, lateness_ns), or None once past `limit_slot`."""
        clock, period = self.clock, self.period_ns
        clock.sleep_until(self.first_deadline + self.slot * period)
        start = clock.now_ns()
        newest = (start - self.first_deadline) // period
        if newest > self.slot:
            stop = newest if limit_slot is None else min(newest, limit_slot)
            self.dropped += stop - self.slot
            self.slot = newest
        if limit_slot is not None and self.slot >= limit_slot:
            return None
        return start, start - (self.first_deadline + self.slot * period)

    def advance(self) -> None:
        """The tick for the current slot is done."""
        self.slot += 1

    def restart(self) -> None:
        """Starts the grid afresh from now (after a deliberate pause, e.g. a robot switch)."""
        self.first_deadline = self.clock.now_ns() + self.period_ns
        self.slot = 0


def run_paced(
    session: Steppable[object],
    slots: int,
    clock: Clock,
    period_ns: int = 1_000_000,
    late_threshold_ns: int = 500_000,
    on_tick: Callable[[int], None] | None = None,
) -> PacedStats:
    """Runs `session` on a fixed deadline grid for `slots` periods.

    Each tick starts at its deadline (after `clock.sleep_until`), or at once when the previous
    tick ended late. A tick is never more than one period late: when a whole period or more has
    passed (a long tick, a host stall), the slots behind the newest elapsed deadline are dropped
    and counted, so the runner never bursts ticks to catch up.

    Args:
        session: what to step, one `session.step(session.dt_s)` per executed tick.
        slots: how many grid periods to run for.
        clock: the time source (a `MonotonicClock`, or a `ManualClock` in tests).
        period_ns: the grid period (1 ms at 1 kHz).
        late_threshold_ns: lateness that counts a tick as late.
        on_tick: called with the slot index after each executed tick (progress display).

    Returns:
        The run's statistics.
    """
    if slots < 1 or period_ns < 1:
        raise ValueError(f"paced run: slots ({slots}) and period_ns ({period_ns}) must be >= 1")
    n_stages = session.stage_ns.shape[0]
    stage_ns = np.zeros((slots, n_stages), dtype=np.int64)
    lateness = np.zeros(slots, dtype=np.int64)
    starts = np.zeros(slots, dtype=np.int64)
    dt_s = session.dt_s
    grid = DeadlineGrid(clock, period_ns)
    executed = 0
    end = grid.first_deadline
    while True:
        timing = grid.wait(limit_slot=slots)
        if timing is None:
            break
        start, late = timing
        session.step(dt_s)
        end = clock.now_ns()
        lateness[executed] = late
        starts[executed] = start
        stage_ns[executed] = session.stage_ns
        executed += 1
        grid.advance()
        if on_tick is not None:
            on_tick(grid.slot)
    first_deadline = grid.first_deadline
    return PacedStats(
        slots=slots,
        executed=executed,
        dropped_ticks=grid.dropped,
        lateness_ns=lateness[:executed],
        start_ns=starts[:executed],
        late_threshold_ns=late_threshold_ns,
        wall_s=(end - first_deadline) * 1e-9 if executed else 0.0,
        stage_ns=stage_ns[:executed],
    )
