"""Paper 000 sec 4.2.2's baselines: CFE (Hertz force control) and GaPE (EKF variable impedance)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from scene.contact_laws import hertz_gain, hertz_tangent_n_per_m
from scene.robots import RobotModel
from teleop.control.force_laws import (
    LawInput,
    LawState,
    amendment_speed_bound_m_s,
    cfe_step,
    effective_stiffness,
    gape_step,
    hertz_depth_for_force_m,
)

_K_LOOP = 2.0e4  # N/m, the inner loop along the normal
_T = 0.004


def _hertz_plant_force_n(depth_m: float, gain: float) -> float:
    """The truth: Hertz (000 eq 11, F = K d^3/2) in series with the loop's spring, solved for F."""
    if depth_m <= 0.0:
        return 0.0
    return brentq(lambda f: (f / gain) ** (2 / 3) + f / _K_LOOP - depth_m, 0.0, 1e4)


def _inp(force_n: float, gain: float, k_ekf: float = float("nan")) -> LawInput:
    return LawInput(force_n, 0.0, k_ekf, _K_LOOP, 0.0, hertz_gain=gain)


def test_hertz_depth_inverts_000_eq11_by_hand() -> None:
    # E* = 30 kPa, R = 1 cm: K = 4/3 * 3e4 * 0.1 = 4000 N/m^1.5; F = 10 N: (10/4000)^(2/3)
    # = 1.842e-2 m, plus the loop's 10 / 2e4 = 5e-4 m.
    gain = hertz_gain(3.0e4, 0.01)
    assert gain == pytest.approx(4000.0)
    assert hertz_depth_for_force_m(10.0, gain, _K_LOOP) == pytest.approx(
        (10 / 4000) ** (2 / 3) + 5e-4
    )
    assert hertz_depth_for_force_m(0.0, gain, _K_LOOP) == 0.0
    assert hertz_depth_for_force_m(10.0, math.inf, _K_LOOP) == pytest.approx(5e-4)


def test_cfe_given_the_truths_model_lands_on_f_des_as_the_model_says() -> None:
    # With the plant's own Hertz law and tau = T, one step is the model's inverse: from any
    # force the next depth gives F_d exactly. With the modulus 4x off it does not (the model
    # is what makes it exact), but the force feedback still converges over periods.
    gain = hertz_gain(3.0e4, 0.01)
    for start_depth in (0.0, 0.005, 0.03):
        f0 = _hertz_plant_force_n(start_depth, gain)
        _, e = cfe_step(LawState(start_depth), _inp(f0, gain), 10.0, _T, _T, 1e3)
        assert _hertz_plant_force_n(e, gain) == pytest.approx(10.0, rel=1e-6), start_depth
    wrong = 4.0 * gain
    _, e = cfe_step(
        LawState(0.005), _inp(_hertz_plant_force_n(0.005, gain), wrong), 10.0, _T, _T, 1e3
    )
    assert abs(_hertz_plant_force_n(e, gain) - 10.0) > 1.0
    state = LawState(0.005)
    for _ in range(200):
        state, _ = cfe_step(
            state, _inp(_hertz_plant_force_n(state.e_m, gain), wrong), 10.0, _T, 5 * _T, 1e3
        )
    assert _hertz_plant_force_n(state.e_m, gain) == pytest.approx(10.0, rel=1e-3)


def test_gape_closes_on_the_measured_force_with_the_ekf_stiffness() -> None:
    # A linear contact k in series with the loop: given k, tau = T lands on F_d in one step.
    # It reads the measured force, not k x depth: a depth of 0 in the input changes nothing.
    k = 3000.0
    k_eff = effective_stiffness(k, _K_LOOP)
    for e0 in (0.0, 0.002, 0.01):
        _, e = gape_step(LawState(e0), _inp(k_eff * e0, math.nan, k), 10.0, _T, _T, 1e3)
        assert k_eff * e == pytest.approx(10.0)
    # The estimate 4x off: one step misses (the variable impedance is what makes it exact).
    _, e = gape_step(LawState(0.0), _inp(0.0, math.nan, 4 * k), 10.0, _T, _T, 1e3)
    assert abs(k_eff * e - 10.0) > 1.0


def test_the_baselines_respect_the_speed_bound() -> None:
    gain = hertz_gain(3.0e4, 0.01)
    _, e = cfe_step(LawState(0.0), _inp(0.0, gain), 10.0, _T, _T, 0.02)
    assert e == pytest.approx(0.02 * _T)
    _, e = gape_step(LawState(0.0), _inp(50.0, math.nan, 3000.0), 10.0, _T, _T, 0.02)
    assert e == pytest.approx(-0.02 * _T)


def test_the_speed_bound_rises_only_where_the_material_is_soft() -> None:
    # 000 eq 11's tangent dF/dd = 1.5 K^(2/3) F^(1/3). The sponge by hand: E* = 30 kPa /
    # (1 - 0.34^2) = 33.92 kPa, R = 25 mm: K = 4/3 * 33921 * 0.1581 = 7151 N/m^1.5; at 15 N
    # k_t = 1.5 * 371.1 * 2.466 = 1373 N/m, and 344 N/s / 1373 N/m = 0.2506 m/s.
    sponge = hertz_gain(33921.3, 0.025)
    assert sponge == pytest.approx(7151.2, rel=1e-4)
    assert hertz_tangent_n_per_m(sponge, 15.0) == pytest.approx(1372.7, rel=1e-3)
    assert amendment_speed_bound_m_s(0.02, sponge, 15.0, 344.0, 1.0) == pytest.approx(
        0.2506, rel=1e-3
    )
    assert amendment_speed_bound_m_s(0.02, sponge, 15.0, 344.0, 0.1) == 0.1  # the ceiling
    # Silica gel (E* 2.599 MPa): k_t 24.8 kN/m at 15 N gives 0.014 m/s, under the base bound.
    gel = hertz_gain(2.5988e6, 0.025)
    assert amendment_speed_bound_m_s(0.02, gel, 15.0, 344.0, 0.1) == 0.02
    for gain in (math.inf, math.nan):  # rigid, or nothing named yet
        assert amendment_speed_bound_m_s(0.02, gain, 15.0, 344.0, 0.1) == 0.02
    assert amendment_speed_bound_m_s(0.02, sponge, 15.0, 0.0, 0.1) == 0.02  # off


def test_the_soft_bound_lets_the_tool_follow_the_foams_corner_into_the_sponge(
    panda: RobotModel,
) -> None:
    # The ablation: CFE at 15 N from the foam into the sponge (the edge at y = 7.5 cm). Rolling
    # off the foam's corner the tool has to sink ~20 mm; held to 0.02 m/s it cannot keep up with
    # the corner falling away and the force sags for ~2 cm of the sponge.
    from teleop.experiments.seed000 import run_crossing

    errors = {}
    for rate in (0.0, 344.0):
        run = run_crossing(
            panda,
            "panda",
            "cfe",
            15.0,
            start_y_m=0.05,
            end_y_m=0.10,
            vary_slabs=False,
            soft_force_rate_n_s=rate,
        )
        past = (run["t_s"] >= run["settle_s"]) & (run["y_m"] >= 0.085)
        errors[rate] = float(np.mean(np.abs(run["force_n"][past] - 15.0)))
    # Measured: mean |F - 15 N| past 8.5 cm 3.80 N without, 2.27 N with (GaPE 3.10 / 2.04, the
    # MPC 4.25 / 2.78): the corner still carries the tool there, so neither is near 15 N.
    assert errors[344.0] < 0.75 * errors[0.0], errors


def test_force_oscillation_reads_a_known_limit_cycle() -> None:
    import numpy as np

    from teleop.experiments.seed000 import force_oscillation

    t = np.arange(0.0, 4.0, 1e-3)
    cycle = force_oscillation(10.0 + 5.0 * np.sin(2 * np.pi * 16.3 * t), 1e-3)
    assert cycle["frequency_hz"] == pytest.approx(16.3, abs=0.3)
    assert cycle["amplitude_n"] == pytest.approx(5.0, rel=0.02)
    assert force_oscillation(np.full(t.size, 10.0), 1e-3)["amplitude_n"] == 0.0
