"""Paper 001: the drive model, the sensorless estimator and the hybrid normal-force controller."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pybullet as p
import pytest

from haptics.estimation.sensorless import (
    DriveParams,
    FrictionParams,
    joint_friction_nm,
    motor_current_a,
    output_torque_nm,
)
from scene.robots import RobotModel
from teleop.config import FORCE_LAWS, FORCE_SOURCES, Config, HybridForceConfig
from teleop.config_io import config_from_dict
from teleop.control.hybrid import (
    ImpedanceState,
    impedance_step,
    orientation_step,
    predict_normal,
    profile_slopes,
)
from teleop.master.sources import WaypointPath
from teleop.session import Session


def test_001_eq2_current_and_output_torque_by_hand() -> None:
    # I = (tau_s / N + J_m N qdd) / K_t = (10 / 100 + 2e-5 * 100 * 2) / 0.1 = 1.04 A, and eq 2
    # turns it back: N (K_t I - J_m N qdd) = 100 (0.104 - 0.004) = 10 N m.
    d = DriveParams(np.array([0.1]), np.array([100.0]), np.array([2e-5]))
    current = motor_current_a(np.array([10.0]), np.array([2.0]), d)
    assert current[0] == pytest.approx(1.04)
    assert output_torque_nm(current, np.array([2.0]), d)[0] == pytest.approx(10.0)


def test_001_eq4_friction_by_hand() -> None:
    # qd = 0.1 rad/s, tau_l = 20 N m: [0.6 + (0.005 + 0.01 e^-2) 20] + 0.8 (1 - e^(-1/3))
    # = 0.6 + 0.127067 + 0.226775 = 0.953842 N m, and the sign follows qd.
    f = FrictionParams(*(np.array([v]) for v in (0.6, 0.005, 0.01, 0.05, 0.8, 0.3)))
    assert joint_friction_nm(np.array([0.1]), np.array([20.0]), f)[0] == pytest.approx(
        0.9538420, abs=1e-6
    )
    assert joint_friction_nm(np.array([-0.1]), np.array([-20.0]), f)[0] == pytest.approx(
        -0.9538420, abs=1e-6
    )
    assert joint_friction_nm(np.array([0.0]), np.array([20.0]), f)[0] == 0.0


def test_001_eq22_23_impedance_update_by_hand() -> None:
    # Table I: T = 4 ms, B = 1, D = 20, K = 1000, eta = 0.13, F_d = 50 N; b = B/T^2 = 62500,
    # D/T = 5000, b + D/T + K = 68500. Forces 0, 0, 10 N:
    # j=1: U = -50, omega = -0.026, e = (-50.026) / 68500 = -7.303066e-4
    # j=2: U = -50, omega = -0.052, e = (130000 e1 - 50.052) / 68500 = -2.116669e-3
    # j=3: U = -40, omega = -0.0728, e = (130000 e2 - 62500 e1 - 40.0728) / 68500 = -3.935703e-3
    config = HybridForceConfig(max_amendment_speed_m_s=0.0)
    state = ImpedanceState()
    expected = [-7.303066e-4, -2.116669e-3, -3.935703e-3]
    for force, want in zip((0.0, 0.0, 10.0), expected, strict=True):
        state, e = impedance_step(state, force, config)
        assert e == pytest.approx(want, rel=1e-6)
    assert state.omega_n == pytest.approx(-0.0728)


def test_the_amendment_rate_limit_and_the_integral_clamp_hold() -> None:
    # Far from the surface (no force) e walks at the speed bound and the integral is frozen
    # (conditional integration: no windup during the approach) ...
    config = HybridForceConfig(integral_limit_n=1.0)
    state = ImpedanceState()
    for _ in range(100):
        previous = state.e1_m
        state, e = impedance_step(state, 0.0, config)
        assert e - previous == pytest.approx(-config.max_amendment_speed_m_s * config.period_s)
    assert state.omega_n == 0.0
    # ... and with the bounds out of the way the integral stops at its clamp.
    free = HybridForceConfig(
        integral_limit_n=1.0, max_amendment_speed_m_s=0.0, max_amendment_m=10.0
    )
    state = ImpedanceState()
    for _ in range(100):
        state, _ = impedance_step(state, 0.0, free)
    assert state.omega_n == -1.0


def _plane_points(a_x: float, a_y: float, rng: np.random.Generator) -> np.ndarray:
    xy = rng.uniform(-0.01, 0.01, size=(100, 2)) * [1.0, 0.5]
    z = 0.3 + a_x * xy[:, 0] + a_y * xy[:, 1] + rng.normal(0.0, 1e-5, 100)
    return np.column_stack([xy, z])


def test_001_eq29_31_regression_recovers_a_known_plane() -> None:
    rng = np.random.default_rng(3)
    pts = _plane_points(0.18, -0.07, rng)  # 100 points, 10 um noise, x spread twice y's
    a_x, a_y = profile_slopes(pts)
    assert a_x == pytest.approx(0.18, abs=0.005)
    assert a_y == pytest.approx(-0.07, abs=0.005)
    # Eq 30 as printed, (L20 L22 - L10 L21) / (L11 L22 - L12 L21), has L22 where least squares
    # has L11: it misses a_y whenever the spreads differ (here by a factor of ~4).
    d = pts - pts.mean(axis=0)
    l10, l11, l12 = d[:, 0] @ d[:, 2], d[:, 0] @ d[:, 0], d[:, 0] @ d[:, 1]
    l20, l22 = d[:, 1] @ d[:, 2], d[:, 1] @ d[:, 1]
    printed = (l20 * l22 - l10 * l12) / (l11 * l22 - l12 * l12)
    assert abs(printed - (-0.07)) > 0.03


def test_the_regression_on_a_straight_path_fits_the_one_slope_it_sees() -> None:
    x = np.linspace(0.0, 0.002, 100)
    pts = np.column_stack([x, np.zeros(100), 0.1 * x])
    assert profile_slopes(pts) == pytest.approx((0.1, 0.0))
    assert profile_slopes(np.zeros((100, 3))) == (0.0, 0.0)


def test_001_eq34_37_the_normal_of_a_known_incline() -> None:
    # A 10 deg incline: the tool presses 50 N along its normal and slides up it with mu = 0.4.
    a = math.radians(10.0)
    n_in = np.array([math.sin(a), 0.0, -math.cos(a)])
    up_slope = np.array([math.cos(a), 0.0, math.sin(a)])
    force_on_surface = 50.0 * n_in + 0.4 * 50.0 * up_slope  # friction drags the surface along
    s_n = predict_normal(force_on_surface, 1e-4 * up_slope, np.array([0.0, 0.0, -1.0]), 5.0)
    np.testing.assert_allclose(s_n, n_in, atol=1e-12)
    # Not sliding: static friction says nothing, the last normal stays.
    kept = predict_normal(force_on_surface, np.zeros(3), np.array([0.0, 0.0, -1.0]), 5.0)
    np.testing.assert_array_equal(kept, [0.0, 0.0, -1.0])


def test_001_eq38_42_orientation_turns_the_tool_z_by_kp_theta() -> None:
    # z = +z, s_n 0.2 rad away about y: with k_p = 0.5 the demand's z turns 0.1 rad toward it.
    s_n = np.array([math.sin(0.2), 0.0, math.cos(0.2)])
    R = orientation_step(np.eye(3), s_n, 0.5)
    np.testing.assert_allclose(R[:, 2], [math.sin(0.1), 0.0, math.cos(0.1)], atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def _sensorless(config: Config, **overrides) -> Config:
    s = replace(config.haptics.sensorless, enabled=True, **overrides)
    return replace(config, haptics=replace(config.haptics, sensorless=s))


def test_the_estimator_recovers_a_known_external_force(panda: RobotModel) -> None:
    # The tool in free space, held by the impedance controller; a known force pushes on the
    # tool link from t = 0.5 s. The estimate (noise, 10 % friction and 2 % K_t error included)
    # settles on it.
    applied = np.array([8.0, -5.0, -15.0])
    hold = WaypointPath(np.array([0.0, 10.0]), np.zeros((2, 3)))  # at home, 5 cm over the block
    with Session(_sensorless(Config()), source=hold, robot=panda) as session:
        w = session.world
        estimates = []
        for i in range(1500):
            if i >= 500:
                state = p.getLinkState(w.robot_body, w.tool_link, physicsClientId=w.client)
                p.applyExternalForce(
                    w.robot_body,
                    w.tool_link,
                    applied.tolist(),
                    state[0],
                    p.WORLD_FRAME,
                    physicsClientId=w.client,
                )
            snap = session.step(session.dt_s)
            assert not snap.contact.in_contact
            estimates.append(snap.estimated_force_world_n)
    # The stated error: 1.5 N per axis. The identified K_t is 2 % high, and the arm's gravity
    # load (~50 N m on the shoulder) makes that a standing ~1.1 N at the tool; noise averages out.
    before = np.array(estimates[200:500])
    after = np.array(estimates[1000:])
    assert np.abs(before.mean(axis=0)).max() < 1.5
    np.testing.assert_allclose(after.mean(axis=0), applied, atol=1.5)
    assert after.std(axis=0).max() < 1.5


def test_without_noise_or_model_error_the_estimate_is_exact_in_free_space(
    panda: RobotModel,
) -> None:
    config = _sensorless(
        Config(),
        current_noise_a=0.0,
        velocity_noise_rad_s=0.0,
        friction_error=0.0,
        drive_error=0.0,
    )
    with Session(config, robot=panda) as session:
        worst = 0.0
        for _ in range(600):  # the press approach: the arm accelerates, nothing touches
            snap = session.step(session.dt_s)
            if not snap.contact.in_contact:
                worst = max(worst, float(np.abs(snap.estimated_force_world_n).max()))
    assert worst < 0.05


def test_hybrid_force_with_the_estimate_needs_the_sensorless_drives(panda: RobotModel) -> None:
    config = Config()
    controller = replace(config.teleop.controller, mode="hybrid_force")
    config = replace(config, teleop=replace(config.teleop, controller=controller))
    with pytest.raises(ValueError, match=r"needs haptics\.sensorless\.enabled"):
        Session(config, robot=panda)
    with pytest.raises(ValueError, match="mode='admittance'"):
        replace(controller, mode="admittance")  # refused by the config, before any Session


def test_an_unknown_force_law_is_refused_naming_the_choices() -> None:
    """It used to run the MPC silently (anything not impedance, cfe or gape fell through)."""
    with pytest.raises(ValueError, match=r"force_law='mcp'; use one of impedance, mpc, gape, cfe"):
        HybridForceConfig(force_law="mcp")
    with pytest.raises(ValueError, match=r"force_source='ft'; use one of estimated, sensor"):
        HybridForceConfig(force_source="ft")
    data = {"teleop": {"controller": {"hybrid": {"force_law": "mcp"}}}}
    with pytest.raises(ValueError, match=r"config\.teleop\.controller\.hybrid: .*'mcp'.*gape"):
        config_from_dict(data)  # a scenario file or the page's settings


def test_every_force_law_and_source_is_accepted() -> None:
    for law in FORCE_LAWS:
        for source in FORCE_SOURCES:
            config = HybridForceConfig(force_law=law, force_source=source)
            assert (config.force_law, config.force_source) == (law, source)
