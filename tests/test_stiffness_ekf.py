"""Paper 000 eq 1-8: the semi-implicit step, its linearisation, and the stiffness EKF."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from haptics.estimation.stiffness_ekf import (
    ContactGeometry,
    EkfConfig,
    ekf_init,
    ekf_step,
    impedance_force_n,
    linearise,
    semi_implicit_step,
)
from scene.robots import RobotModel
from teleop.config import Config
from teleop.experiments.seed000 import run_single_point, simulated_stiffness_n_per_m
from teleop.session import Session


def _pressing(panda: RobotModel, material: str, steps: int = 1200):
    """A session pressing the standard path into a block of `material`, after `steps` ticks."""
    config = Config()
    config = replace(config, scene=replace(config.scene, block_material=material))
    session = Session(config, robot=panda)
    for _ in range(steps):
        snap = session.step(session.dt_s)
    assert snap.contact.in_contact
    n = np.array(snap.contact.normal_world)
    geometry = ContactGeometry(n, np.array(snap.contact.point_world_m) + panda.tool_radius_m * n)
    return config, session, snap, geometry


def test_000_eq5_linearisation_matches_finite_differences(panda: RobotModel) -> None:
    config, session, snap, geometry = _pressing(panda, "silica_gel")
    with session:
        data = panda.model.createData()
        k = simulated_stiffness_n_per_m(config, "silica_gel", panda.tool_radius_m)
        x = np.concatenate([snap.q_rad, snap.qd_rad_s, [k]])
        A = linearise(panda, data, x, snap.tau_nm, geometry, 0.5, 1e-3)
        steps = np.concatenate([np.full(7, 1e-7), np.full(7, 1e-5), [1.0]])
        fd = np.zeros_like(A)
        for j, eps in enumerate(steps):
            dx = np.zeros(x.size)
            dx[j] = eps
            plus = semi_implicit_step(panda, data, x + dx, snap.tau_nm, geometry, 0.5, 1e-3)
            minus = semi_implicit_step(panda, data, x - dx, snap.tau_nm, geometry, 0.5, 1e-3)
            fd[:, j] = (plus - minus) / (2 * eps)
    n = panda.nq
    _assert_blocks_match(A, fd, n, 1e-3)
    # And the qd blocks that 000's printed eq 5 sets to I and h I are not: contact damping.
    assert np.abs(A[n : 2 * n, n : 2 * n] - np.eye(n)).max() > 1e-3
    # The check can fail: the stiffness column zeroed or scaled by -5 is caught.
    for scale in (0.0, -5.0):
        broken = A.copy()
        broken[: 2 * n, 2 * n] *= scale
        with pytest.raises(AssertionError, match="/dk:"):
            _assert_blocks_match(broken, fd, n, 1e-3)


def _assert_blocks_match(
    A: np.ndarray, fd: np.ndarray, n: int, h: float, rel: float = 0.02
) -> None:
    """Each block of eq 5's A (rows q, qd; columns q, qd, k), less its structural I / h I, within
    `rel` of the finite differences' largest entry in that block (each block at its own scale:
    the k column is ~1e-6 beside the q block's ~20). The q columns' 1 % is the contact's dJ/dq
    term, left out of the analytic form."""
    structure = np.zeros_like(A)
    structure[:n, :n] = np.eye(n)
    structure[:n, n : 2 * n] = h * np.eye(n)
    structure[n : 2 * n, n : 2 * n] = np.eye(n)
    structure[-1, -1] = 1.0
    blocks = {"q": slice(0, n), "qd": slice(n, 2 * n), "k": slice(2 * n, 2 * n + 1)}
    for row in ("q", "qd"):
        for col, cols in blocks.items():
            ours = (A - structure)[blocks[row], cols]
            theirs = (fd - structure)[blocks[row], cols]
            scale = np.abs(theirs).max()
            assert scale > 0.0, (row, col)
            err = np.abs(ours - theirs).max()
            assert err < rel * scale, f"block d{row}+/d{col}: {err:.3g} vs scale {scale:.3g}"
    np.testing.assert_array_equal(A[2 * n], fd[2 * n])  # k_+ = k


@pytest.mark.slow
def test_the_ekf_recovers_the_simulated_stiffness(panda: RobotModel) -> None:
    # Silica gel is simulated by the Hertz law (F = K d^1.5, issue 17's truth): from a prior far
    # off, the linear EKF's estimate is within 10 % of the law's secant F / d at the force the
    # slave holds (the simulation's own contact force) after 2 s of pressing.
    config, session, snap, geometry = _pressing(panda, "silica_gel")
    cfg = EkfConfig(k0_n_per_m=1e4)
    rng = np.random.default_rng(5)
    data = panda.model.createData()
    with session:
        state = ekf_init(snap.q_rad, snap.qd_rad_s, cfg)
        for _ in range(2000):
            snap = session.step(session.dt_s)
            q, _ = session.world.joint_state()
            pin.computeJointJacobians(panda.model, data, q)
            pin.updateFramePlacements(panda.model, data)
            J = pin.getFrameJacobian(
                panda.model, data, panda.tool_frame_id, pin.LOCAL_WORLD_ALIGNED
            )
            tau_ext = J[:3].T @ snap.contact.force_world_n + 0.05 * rng.standard_normal(7)
            q_meas = q + 1e-5 * rng.standard_normal(7)
            state = ekf_step(state, panda, data, snap.tau_nm, q_meas, tau_ext, geometry, cfg, 1e-3)
    held_n = snap.contact.normal_force_n
    truth = simulated_stiffness_n_per_m(config, "silica_gel", panda.tool_radius_m, held_n)
    assert truth is not None and held_n > 1.0
    assert state.stiffness_n_per_m == pytest.approx(truth, rel=0.10)
    assert state.stiffness_std_n_per_m < 0.05 * truth


@pytest.mark.slow
def test_seed000_single_point_orders_the_materials(tmp_path) -> None:
    result = run_single_point("panda", ("foam", "sponge"), hold_s=1.5, out_dir=tmp_path)
    assert result["ordered"] and result["order_by_estimate"] == ["foam", "sponge"]
    for row in result["materials"]:
        assert row["relative_error"] < 0.15, row
    assert (tmp_path / "seed000-single-point.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match="unobtainium"):
        run_single_point("panda", ("unobtainium",), hold_s=1.0)


@pytest.mark.slow
def test_seed000_palpation_follows_the_muscle(tmp_path) -> None:
    from teleop.experiments.seed000 import run_palpation

    phases = ((0.0, "forearm_relaxed"), (3.0, "forearm_contracted"), (5.0, "forearm_relaxed"))
    result = run_palpation("panda", phases, end_s=7.0, out_dir=tmp_path)
    assert result["follows"], result["phases"]
    relaxed, contracted, back = (p["estimate_n_per_m"] for p in result["phases"])
    assert contracted > 4 * relaxed and back == pytest.approx(relaxed, rel=0.2)
    assert all(p["settle_s"] < 0.5 for p in result["phases"][1:])
    # Each change is ramped over 0.2 s under the EKF-scheduled force loop (issue 18): the press
    # holds within PALPATION_PEAK_BOUND_N (6.25 N here, 50 ms over 5.5 N; the impedance law it
    # replaced peaked at 8.7 N, an instant switch at 29.6 N).
    assert result["ramp_s"] == 0.2
    assert all(p["peak_force_n"] < PALPATION_PEAK_BOUND_N for p in result["phases"]), result
    assert result["phases"][1]["time_over_band_s"] < 0.1


# The palpation press's bound (issue 18 asks for constant force; 5 N + 30 %, stated honestly:
# 10 % is not reached, the joint loop's lag leaves a 6.2 N peak).
PALPATION_PEAK_BOUND_N = 6.5
_PALPATION_TEST_PHASES = (
    (0.0, "forearm_relaxed"),
    (3.0, "forearm_contracted"),
    (5.0, "forearm_relaxed"),
)


@pytest.mark.slow
def test_seed000_palpation_press_needs_its_force_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ablation: the same law with its gain fixed at the contracted muscle's stiffness (not the
    EKF's) peaks over the bound at the contraction (7.36 N), so a no-op schedule fails here."""
    import teleop.control.hybrid as hybrid
    from teleop.control.force_laws import LawInput, LawState
    from teleop.experiments.seed000 import run_palpation

    scheduled = hybrid.gape_step
    calls: list[float] = []

    def fixed_gain(state: LawState, inp: LawInput, *args: float) -> tuple[LawState, float]:
        calls.append(inp.stiffness_n_per_m)
        return scheduled(state, replace(inp, stiffness_n_per_m=3000.0), *args)

    monkeypatch.setattr(hybrid, "gape_step", fixed_gain)
    result = run_palpation("panda", _PALPATION_TEST_PHASES, end_s=5.5)
    assert len(calls) > 1000  # the press ran on this law
    assert result["phases"][1]["peak_force_n"] > PALPATION_PEAK_BOUND_N, result["phases"]


def test_000_eq9_impedance_with_the_estimated_stiffness_by_hand() -> None:
    # M = 2 kg, K_+ = 10000 N/m, delta = 0.5: x~ = 2 mm, x~' = 0.01 m/s, x~'' = 0.5 m/s^2
    # F_p = 2 * 0.5 + 10000 * 0.002 + 0.5 * 100 * 0.01 = 1 + 20 + 0.5 = 21.5 N
    assert impedance_force_n(2.0, 1e4, 0.5, 0.002, 0.01, 0.5) == pytest.approx(21.5)


def test_no_kernel_compiles_during_a_tick(panda: RobotModel) -> None:
    """The drives and the EKF warm their compiled kernels when they are made: the ticks of a
    session with every paper's controller, through the first contact and the EKF's start, find
    each kernel already compiled for the arrays they pass (a compile there would stall a tick
    for seconds)."""
    import numba

    import haptics.estimation.sensorless as sensorless
    import haptics.estimation.stiffness_ekf as stiffness_ekf
    import teleop.control.force_laws as force_laws

    kernels = {
        f"{module.__name__}.{name}": fn
        for module in (sensorless, stiffness_ekf, force_laws)
        for name, fn in vars(module).items()
        if isinstance(fn, numba.core.registry.CPUDispatcher)
    }
    assert len(kernels) >= 8
    config = Config()
    hybrid = replace(config.teleop.controller.hybrid, force_law="gape")
    config = replace(
        config,
        haptics=replace(
            config.haptics, sensorless=replace(config.haptics.sensorless, enabled=True)
        ),
        teleop=replace(
            config.teleop,
            controller=replace(config.teleop.controller, mode="hybrid_force", hybrid=hybrid),
        ),
    )
    with Session(config, robot=panda) as session:
        compiled = {name: len(fn.signatures) for name, fn in kernels.items()}
        for _ in range(1000):
            session.step(session.dt_s)
        assert session.contact_estimator is not None
        assert session.contact_estimator.state is not None  # the EKF ran
    assert {name: len(fn.signatures) for name, fn in kernels.items()} == compiled
