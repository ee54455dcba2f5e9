"""Master sources, the master read, motion filter, mapping and feedback clamp."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from haptics.feedback import clamp_force_norm
from teleop.config import ScriptConfig
from teleop.master.device import MasterState, read_master
from teleop.master.filters import sliding_average_init, sliding_average_step
from teleop.master.sources import WaypointPath, press_slide_path

finite = st.floats(-1e3, 1e3, allow_nan=False)


def test_press_slide_path_visits_its_phases() -> None:
    script = ScriptConfig()
    path = press_slide_path(script, descent_m=0.05)
    depth = -(0.05 + script.press_depth_m)
    np.testing.assert_allclose(path.target_m(0.0), [0, 0, 0])
    np.testing.assert_allclose(path.target_m(script.approach_s), [0, 0, depth])
    t_out = script.approach_s + script.press_s + script.slide_s
    np.testing.assert_allclose(path.target_m(t_out), [0, 0.08, depth])
    np.testing.assert_allclose(path.target_m(path.duration_s), [0, 0, 0])
    np.testing.assert_allclose(path.target_m(path.duration_s + 5.0), [0, 0, 0])


def test_min_jerk_blend_starts_and_ends_at_rest() -> None:
    path = WaypointPath(np.array([0.0, 1.0]), np.array([[0, 0, 0], [1.0, 0, 0]]))
    eps = 1e-4
    assert path.target_m(eps)[0] < 1e-9  # 10 s^3: ~1e-11
    assert path.target_m(0.5)[0] == pytest.approx(0.5)
    assert 1.0 - path.target_m(1.0 - eps)[0] < 1e-9


def test_looping_path_repeats() -> None:
    path = press_slide_path(ScriptConfig(), descent_m=0.05, loop=True)
    np.testing.assert_allclose(path.target_m(1.234), path.target_m(1.234 + path.duration_s))


def test_waypoint_path_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="strictly increase"):
        WaypointPath(np.array([0.0, 0.0]), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"\(k, 3\)"):
        WaypointPath(np.array([0.0, 1.0]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="unknown blend"):
        WaypointPath(np.array([0.0, 1.0]), np.zeros((2, 3)), blend="cubic")


@pytest.mark.parametrize(
    "bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf], [1.0, 2.0], "abc", None]
)
def test_read_master_rejects_and_holds_the_last_valid_target(bad: object) -> None:
    state = read_master(MasterState(np.zeros(3)), [0.01, 0.02, 0.03])
    held = read_master(state, bad)
    np.testing.assert_array_equal(held.target_m, [0.01, 0.02, 0.03])
    assert held.rejected_targets == 1
    recovered = read_master(held, [0.0, 0.0, 0.1])
    np.testing.assert_array_equal(recovered.target_m, [0.0, 0.0, 0.1])
    assert recovered.rejected_targets == 1


@given(st.integers(1, 20), st.tuples(finite, finite, finite))
def test_sliding_average_at_steady_state_returns_its_input(window: int, x: tuple) -> None:
    state = sliding_average_init(window)
    for _ in range(window + 3):
        state, y = sliding_average_step(state, np.array(x))
    np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12)


def test_sliding_average_delays_a_ramp_by_half_its_window() -> None:
    """A window of 5 samples averages samples k-4..k: the output lags a ramp by 2 samples."""
    state = sliding_average_init(5)
    for k in range(10):
        state, y = sliding_average_step(state, np.array([float(k), 0.0, 0.0]))
    assert y[0] == pytest.approx(9.0 - 2.0)


def test_sliding_average_rejects_an_empty_window() -> None:
    with pytest.raises(ValueError, match="window"):
        sliding_average_init(0)


@given(st.tuples(finite, finite, finite), st.floats(0.1, 50.0))
def test_feedback_never_exceeds_the_device_maximum(force: tuple, max_n: float) -> None:
    out, clamped = clamp_force_norm(np.array(force), max_n)
    assert np.linalg.norm(out) <= max_n * (1 + 1e-12)
    assert clamped == (np.linalg.norm(force) > max_n)


def test_clamp_keeps_the_direction() -> None:
    out, clamped = clamp_force_norm(np.array([30.0, 40.0, 0.0]), 10.0)
    assert clamped
    np.testing.assert_allclose(out, [6.0, 8.0, 0.0])
