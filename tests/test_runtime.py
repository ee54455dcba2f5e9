"""The runners, driven by a manual clock: no sleeping, exact expectations."""

from __future__ import annotations

import numpy as np
import pytest

from teleop.runtime import ManualClock, Percentiles, run_deterministic, run_paced

MS = 1_000_000
US = 1_000


class _CostlySteps:
    """A steppable whose tick `i` costs `costs_ns.get(i, base_ns)` on the manual clock."""

    def __init__(self, clock: ManualClock, base_ns: int, costs_ns: dict[int, int] | None = None):
        self.clock, self.base_ns, self.costs_ns = clock, base_ns, costs_ns or {}
        self.dt_s = 1e-3
        self.stage_ns = np.zeros(2, dtype=np.int64)
        self.sim_time_s = 0.0
        self.started_at: list[int] = []

    def step(self, dt_s: float) -> int:
        i = len(self.started_at)
        self.started_at.append(self.clock.now_ns())
        cost = self.costs_ns.get(i, self.base_ns)
        self.stage_ns[:] = (cost // 2, cost - cost // 2)
        self.clock.advance(cost)
        self.sim_time_s += dt_s
        return i


def test_on_time_ticks_have_zero_error_and_run_at_1_khz() -> None:
    clock = ManualClock()
    steps = _CostlySteps(clock, base_ns=150 * US)
    stats = run_paced(steps, 1000, clock)
    assert stats.executed == 1000 and stats.dropped_ticks == 0
    assert stats.period_error_us == Percentiles(0.0, 0.0, 0.0)
    assert stats.late_share == 0.0
    # From the first deadline to the end of the last tick: 999 periods plus one tick's cost.
    assert stats.wall_s == pytest.approx(0.999 + 150e-6)
    assert np.all(np.diff(steps.started_at) == MS)
    assert stats.max_gap_us == pytest.approx(1000.0)


def test_an_overrun_drops_the_missed_slots_and_never_bursts() -> None:
    """Tick 10 takes 3.7 ms: slots 11 and 12 are dropped, 13 runs 0.7 ms late, then on time."""
    clock = ManualClock()
    steps = _CostlySteps(clock, base_ns=100 * US, costs_ns={10: 3700 * US})
    stats = run_paced(steps, 100, clock)
    assert stats.dropped_ticks == 2
    assert stats.executed == 98
    assert stats.lateness_ns[11] == 700 * US
    assert stats.late_share == pytest.approx(1 / 98)
    assert stats.period_error_us.max == pytest.approx(700.0)
    gaps = np.diff(steps.started_at)
    assert gaps.min() >= 300 * US, "a late tick must not be followed by a back-to-back burst"
    # Simulated time advances one fixed step per executed tick, never by the wall-clock gap.
    assert steps.sim_time_s == pytest.approx(98e-3)


def test_a_host_stall_of_200_ms_drops_its_slots() -> None:
    clock = ManualClock()
    steps = _CostlySteps(clock, base_ns=100 * US, costs_ns={50: 200 * MS + 300 * US})
    stats = run_paced(steps, 1000, clock)
    # Tick 50 ends 200.3 ms after its deadline: slots 51..249 are dropped, 250 runs 0.3 ms late.
    assert stats.dropped_ticks == 199
    assert stats.executed == 801
    assert stats.lateness_ns.max() == 300 * US
    assert stats.max_gap_us == pytest.approx(200_300.0)
    assert steps.sim_time_s == pytest.approx(0.801)


def test_slight_lateness_below_the_threshold_is_not_late() -> None:
    """Tick 5 takes 1.4 ms: slot 6 starts 0.4 ms late, under the 0.5 ms threshold; no drop."""
    clock = ManualClock()
    steps = _CostlySteps(clock, base_ns=100 * US, costs_ns={5: 1400 * US})
    stats = run_paced(steps, 10, clock)
    assert stats.dropped_ticks == 0 and stats.executed == 10
    assert stats.lateness_ns[6] == 400 * US
    assert stats.late_share == 0.0


def test_deterministic_runner_times_with_the_given_clock() -> None:
    clock = ManualClock()
    steps = _CostlySteps(clock, base_ns=250 * US)
    stats = run_deterministic(steps, 40, clock=clock.now_ns)
    assert stats.steps == 40
    assert stats.wall_s == pytest.approx(0.01)
    assert stats.steps_per_s == pytest.approx(4000.0)
    assert stats.stage_ns.shape == (40, 2) and (stats.stage_ns.sum(axis=1) == 250 * US).all()


def test_percentiles_of_known_samples() -> None:
    values = np.arange(1, 101, dtype=np.int64) * US  # 1..100 us
    pct = Percentiles.of_ns(values)
    assert pct.p50 == pytest.approx(50.5)
    assert pct.p99 == pytest.approx(99.01)
    assert pct.max == pytest.approx(100.0)


def test_paced_runner_rejects_nonsense() -> None:
    with pytest.raises(ValueError, match="slots"):
        run_paced(_CostlySteps(ManualClock(), 1), 0, ManualClock())
