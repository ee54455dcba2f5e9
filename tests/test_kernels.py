"""The compiled kernels against the numpy formulation they replaced (haptics/jit.py, users)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from haptics.dynamics import SINGULAR_DAMPING, slave_dynamics
from haptics.jit import matmul, matvec, spd_solve_upper
from scene.robots import RobotModel
from teleop.config import Config
from teleop.control.impedance import ImpedanceGains, cartesian_impedance


def test_the_spd_solve_reads_the_upper_triangle_and_matches_lapack() -> None:
    rng = np.random.default_rng(3)
    for n in (3, 6, 7):
        G = rng.normal(size=(n, n))
        A = G @ G.T + n * np.eye(n)
        B = rng.normal(size=(n, 4))
        upper = np.triu(A)  # what pinocchio's crba fills
        np.testing.assert_allclose(spd_solve_upper(upper, B), np.linalg.solve(A, B), rtol=1e-12)
    # not positive definite: the LU fallback on the symmetrised matrix
    A = np.array([[1.0, 2.0], [2.0, 1.0]])
    B = np.array([[1.0], [0.0]])
    np.testing.assert_allclose(spd_solve_upper(np.triu(A), B), np.linalg.solve(A, B))
    M = rng.normal(size=(6, 7))
    np.testing.assert_allclose(matmul(M, M.T.copy()), M @ M.T, rtol=1e-14)
    np.testing.assert_allclose(matvec(M, np.ones(7)), M @ np.ones(7), rtol=1e-14)


def _numpy_impedance(robot, dyn, target, R_target, gains, dt):  # type: ignore[no-untyped-def]
    """The law as numpy wrote it before the kernel (teleop/control/impedance.py at 8bd6fed)."""
    J, q, qd = dyn.J, dyn.q, dyn.qd
    M = np.triu(dyn.M_upper) + np.triu(dyn.M_upper, 1).T
    e = np.concatenate((target - dyn.p_world_tool, pin.log3(R_target @ dyn.R_world_tool.T)))
    D_q = (J.T * gains.damping) @ J
    tau_k = J.T @ (gains.stiffness * e)
    if robot.redundant:
        tau_null = gains.null_stiffness * (robot.home_q_rad - q) - gains.null_damping * qd
        tau_k = tau_k + tau_null - J.T @ (dyn.JbarT @ tau_null)
    qdd = np.linalg.solve(M + dt * D_q, tau_k - D_q @ qd)
    tau_task = tau_k - D_q @ (qd + dt * qdd) + (dyn.nle - dyn.gravity)
    tau = np.clip(tau_task + dyn.gravity, -robot.tau_max_nm, robot.tau_max_nm)
    return tau, qdd, tau_task


def test_task_space_terms_and_impedance_match_numpy(robot: RobotModel) -> None:
    """200 random states per robot: M^-1 J^T, A, J^{T#}, the twist and the impedance torques
    agree with numpy to 1e-10 relative, saturated joints included."""
    gains = ImpedanceGains.from_config(Config().teleop.controller)
    data = robot.model.createData()
    rng = np.random.default_rng(1)
    saturated = 0
    for _ in range(200):
        q = robot.home_q_rad + rng.normal(0, 0.3, robot.nq)
        qd = rng.normal(0, 0.5, robot.nq)
        dyn = slave_dynamics(robot, data, q, qd)
        M = np.triu(dyn.M_upper) + np.triu(dyn.M_upper, 1).T
        MinvJT = np.linalg.solve(M, dyn.J.T)
        A = dyn.J @ MinvJT
        JbarT = np.linalg.solve(A + SINGULAR_DAMPING * np.eye(6), MinvJT.T)
        for got, want in ((dyn.MinvJT, MinvJT), (dyn.A, A), (dyn.JbarT, JbarT)):
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())
        np.testing.assert_allclose(dyn.v_world_tool, dyn.J @ qd, rtol=1e-12, atol=1e-12)
        target = dyn.p_world_tool + rng.normal(0, 0.05, 3)
        out = cartesian_impedance(robot, dyn, target, np.eye(3), gains, 1e-3)
        tau, qdd, tau_task = _numpy_impedance(robot, dyn, target, np.eye(3), gains, 1e-3)
        for got, want in ((out.tau_nm, tau), (out.qdd_desired, qdd), (out.tau_task_nm, tau_task)):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())
        over = np.abs(tau_task + dyn.gravity) > robot.tau_max_nm
        assert out.saturated_joints == int(over.sum())
        saturated += out.saturated_joints
    assert saturated > 0  # the clamp was exercised


@pytest.mark.parametrize("n", [7])
def test_a_kernel_refuses_nothing_it_was_warmed_for(n: int) -> None:
    """Readonly inputs (pinocchio's, the robot's home pose) work as writeable ones do."""
    A = np.eye(n) * 2.0
    A.flags.writeable = False
    np.testing.assert_allclose(spd_solve_upper(A, np.ones((n, 1))), np.full((n, 1), 0.5))
