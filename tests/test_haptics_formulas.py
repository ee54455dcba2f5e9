"""Every formula of the haptics package against a hand-computed value (paper and equation named)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from haptics.dynamics import slave_dynamics
from haptics.feedback import (
    RampState,
    clamp_force_norm,
    design_lowpass,
    lowpass_init,
    lowpass_step,
    ramp_step,
    ramp_value,
    rate_limit,
)
from haptics.friction import coulomb_threshold_friction, hertz_corrected_friction
from haptics.passivity import PassivityState, passivity_step
from haptics.rigid import (
    dynamics_based_force,
    impact_force_n,
    normal_component,
    normal_effective_mass_kg,
)
from haptics.soft import hertz_force_n, hertz_normal_force_n, kelvin_voigt_force_n
from haptics.spectrum import force_spectrum, lowpass_delay_s
from scene.robots import RobotModel


def _dyn(robot: RobotModel):
    q = robot.home_q_rad.copy()
    return slave_dynamics(robot, robot.model.createData(), q, np.zeros(robot.nq))


def test_003_eq6_dynamics_based_force_inverts_the_jacobian_transpose(robot: RobotModel) -> None:
    """003 eq 6 with tau = J^T w: F = -J^{T#} J^T w = -w (J^{T#} of 001 eq 8 for the Panda)."""
    dyn = _dyn(robot)
    w = np.array([1.0, 2.0, 3.0, 0.1, -0.2, 0.3])
    np.testing.assert_allclose(dynamics_based_force(dyn, dyn.J.T @ w), -w, atol=1e-4)


def test_003_eq6_only_the_pushing_normal_component_is_kept() -> None:
    n = np.array([0.0, 0.0, 1.0])
    assert normal_component(np.array([1.0, 2.0, 3.0]), n) == 3.0
    assert normal_component(np.array([1.0, 2.0, -3.0]), n) == 0.0


def test_003_eq8_11_impulse_reverses_the_normal_velocity() -> None:
    """M_x = 2 kg, v_n = -0.1 m/s, e = 0.5, T = 1 ms: F = 2 (1.5)(0.1) / 0.001 = 300 N."""
    assert impact_force_n(2.0, -0.1, 0.5, 1e-3) == pytest.approx(300.0)
    assert impact_force_n(2.0, 0.05, 0.5, 1e-3) == 0.0  # separating: no impulse


def test_003_eq10_effective_mass_along_the_normal(robot: RobotModel) -> None:
    """1 / (n^T J_v M^-1 J_v^T n), checked against an explicit inverse of the mass matrix."""
    dyn = _dyn(robot)
    data = robot.model.createData()
    M = pin.crba(robot.model, data, robot.home_q_rad)
    M = np.triu(M) + np.triu(M, 1).T
    n = np.array([0.0, 0.6, 0.8])
    Jv = dyn.J[:3]
    expected = 1.0 / (n @ Jv @ np.linalg.inv(M) @ Jv.T @ n)
    assert normal_effective_mass_kg(dyn, n) == pytest.approx(expected, rel=1e-9)


def test_003_eq13_kelvin_voigt() -> None:
    """m = 0.1 kg, b = 20 N s/m, k = 1000 N/m; x = 1 cm, xd = 0.1, xdd = 2: f = 0.2 + 2 + 10."""
    assert kelvin_voigt_force_n(0.1, 20.0, 1000.0, 0.01, 0.1, 2.0) == pytest.approx(12.2)
    assert kelvin_voigt_force_n(0.1, 20.0, 1000.0, 0.0, -1.0, 0.0) == 0.0  # not touching
    assert kelvin_voigt_force_n(0.1, 20.0, 1000.0, 0.001, -5.0, 0.0) == 0.0  # never pulls


def test_000_eq11_hertz() -> None:
    """E_2 = 2 MPa, nu = 0.48, R = 25 mm, d = 2 mm: E = 2.5988e6 Pa, F_c = 49.00 N."""
    modulus = 2e6 / (1 - 0.48**2)
    expected = 4 * modulus / 3 * math.sqrt(0.025) * 0.002**1.5
    assert expected == pytest.approx(49.00, abs=0.01)
    assert hertz_force_n(2e6, 0.48, 0.025, 0.002) == pytest.approx(expected, rel=1e-12)
    assert hertz_force_n(2e6, 0.48, 0.025, -0.001) == 0.0


def test_000_hertz_normal_force_subtracts_the_projected_deformation_force() -> None:
    """F_n = F_e - F_c cos(theta): 20 - 10 cos(60 deg) = 15 N."""
    assert hertz_normal_force_n(20.0, 10.0, math.radians(60.0)) == pytest.approx(15.0)


def test_003_eq12_coulomb_with_a_velocity_threshold() -> None:
    """mu = 0.5, F_n = 10 N, v_sigma = 5 mm/s: 5 N against 10 mm/s, 2.5 N against 2.5 mm/s."""
    f = coulomb_threshold_friction(0.5, 10.0, np.array([0.01, 0.0, 0.0]), 0.005)
    np.testing.assert_allclose(f, [-5.0, 0.0, 0.0])
    f = coulomb_threshold_friction(0.5, 10.0, np.array([0.0, -0.0025, 0.0]), 0.005)
    np.testing.assert_allclose(f, [0.0, 2.5, 0.0])
    np.testing.assert_array_equal(coulomb_threshold_friction(0.5, 10.0, np.zeros(3), 0.005), 0)


def test_000_eq13_hertz_corrected_friction() -> None:
    """mu 0.5, F_n 10, nu 0.3, R 25 mm, d 2 mm, v 10 mm/s, delta 0.1, K 1e4:
    a^2 = 5e-5, factor 1 - 0.4 * 3 * 5e-5 / (10 * 6.25e-4) = 0.9904; F = -4.952 - 0.1 = -5.052."""
    f = hertz_corrected_friction(
        0.5, 10.0, 0.3, 0.025, 0.002, np.array([0.01, 0.0, 0.0]), 0.1, 1e4, 0.005
    )
    np.testing.assert_allclose(f, [-5.052, 0.0, 0.0], atol=1e-12)


def test_003_eq17_variable_stiffness_shapes() -> None:
    """t0 = 50 ms: linear S(25 ms) = 0.5; smoothstep S(12.5 ms) = 0.25^2 (3 - 0.5) = 0.15625."""
    assert ramp_value(0.025, 0.05, "linear") == pytest.approx(0.5)
    assert ramp_value(0.0125, 0.05, "smoothstep") == pytest.approx(0.15625)
    assert ramp_value(-0.01, 0.05) == 0.0 and ramp_value(0.2, 0.05) == 1.0
    with pytest.raises(ValueError, match=r"t0_s must be in \(0, 0.1\]"):
        ramp_value(0.01, 0.2)


def test_003_eq17_ramp_restarts_only_after_a_real_separation() -> None:
    """1 ms ticks, t0 = 50 ms, release 20 ms: a 5 ms flicker keeps S rising; 35 ms apart resets."""
    contact = [True] * 25 + [False] * 5 + [True] * 10 + [False] * 35 + [True] * 2
    state, trace = RampState(), []
    for k, touching in enumerate(contact):
        state, s, onset = ramp_step(state, touching, k * 1e-3, 0.05, 0.02, "linear")
        trace.append((s, onset))
    assert trace[0] == (0.0, True)
    assert trace[24][0] == pytest.approx(0.48)
    assert trace[30] == (pytest.approx(0.6), False)  # after the flicker: t = 30 ms since onset
    assert trace[75] == (0.0, True)  # a new contact after 35 ms apart


def test_lowpass_is_3_db_down_at_its_cutoff_and_delays_by_the_butterworth_figure() -> None:
    """2nd-order Butterworth at 35 Hz (003): |H| = 1/sqrt(2) at 35 Hz; group delay at low
    frequency sqrt(2) / (2 pi 35) = 6.43 ms (analogue prototype; the digital one is within 3 %)."""
    lp = design_lowpass(35.0, 1e-3, order=2)
    n = 4000
    t = np.arange(n) * 1e-3
    x = np.sin(2 * np.pi * 35.0 * t)
    z, y = lowpass_init(lp), np.zeros(n)
    for i in range(n):
        z, out = lowpass_step(lp, z, np.array([x[i], 0.0, 0.0]))
        y[i] = out[0]
    assert np.abs(y[n // 2 :]).max() == pytest.approx(1 / math.sqrt(2), rel=0.02)
    assert lowpass_delay_s(lp) == pytest.approx(math.sqrt(2) / (2 * math.pi * 35.0), rel=0.03)


def test_spectrum_finds_a_10_hz_tremor() -> None:
    """2 N at 10 Hz sampled at 2 kHz (003 sampled its force at 2000 Hz for Fig 8)."""
    t = np.arange(4000) / 2000.0
    freqs, amp = force_spectrum(5.0 + 2.0 * np.sin(2 * np.pi * 10.0 * t), 1 / 2000.0)
    assert freqs.max() <= 50.0
    assert freqs[np.argmax(amp)] == pytest.approx(10.0)
    assert amp.max() == pytest.approx(2.0, rel=0.01)


def test_passivity_controller_damps_exactly_the_generated_energy() -> None:
    """f = 5 N along the hand's 0.1 m/s for 1 ms: -0.5 mJ observed; alpha = 5e-4 / (0.01 * 1e-3)
    = 50 N s/m removes the whole force, and the balance returns to 0."""
    f, v = np.array([0.0, 0.0, 5.0]), np.array([0.0, 0.0, 0.1])
    observed, out, alpha = passivity_step(PassivityState(), f, v, 1e-3, control=False)
    assert observed.energy_j == pytest.approx(-5e-4) and alpha == 0.0
    controlled, out, alpha = passivity_step(PassivityState(), f, v, 1e-3, control=True)
    assert alpha == pytest.approx(50.0)
    np.testing.assert_allclose(out, 0.0, atol=1e-12)
    assert controlled.energy_j == 0.0 and controlled.dissipated_j == pytest.approx(5e-4)


def test_clamp_and_rate_limit() -> None:
    out, clamped = clamp_force_norm(np.array([30.0, 40.0, 0.0]), 10.0)
    assert clamped
    np.testing.assert_allclose(out, [6.0, 8.0, 0.0])
    np.testing.assert_allclose(
        rate_limit(np.zeros(3), np.array([3.0, 4.0, 0.0]), 1.0), [0.6, 0.8, 0.0]
    )


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: kelvin_voigt_force_n(0.1, 1.0, -5.0, 0.01, 0.0, 0.0), "stiffness_n_per_m"),
        (lambda: hertz_force_n(1e6, 0.3, 0.0, 0.001), "radius_m"),
        (lambda: coulomb_threshold_friction(0.5, 1.0, np.array([np.nan, 0, 0]), 0.005), "v_t_m_s"),
        (lambda: impact_force_n(1.0, math.inf, 0.5, 1e-3), "normal_velocity_m_s"),
        (lambda: design_lowpass(600.0, 1e-3), "Nyquist"),
    ],
)
def test_bad_input_names_the_field(call, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        call()
