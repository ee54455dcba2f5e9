"""Cartesian impedance (seed 002) on pinocchio dynamics: the law, its discretisation, the clamp."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from haptics.dynamics import slave_dynamics
from scene.config import SceneConfig
from scene.robots import RobotModel, tool_pose
from scene.world import PhysicsWorld
from teleop.config import ControllerConfig
from teleop.control.impedance import ImpedanceGains, cartesian_impedance

GAINS = ImpedanceGains.from_config(ControllerConfig())


def _terms(robot: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = pin.getFrameJacobian(model, data, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    return J, M, pin.computeGeneralizedGravity(model, data, q)


def test_one_centimetre_error_pulls_with_35_n(robot: RobotModel) -> None:
    """Seed 002, K_C = 3500 N/m: e = 0.01 m along x at rest -> tau = J^T [35, 0, 0, 0, 0, 0] + g.

    dt = 0 removes the implicit-damping correction, leaving the continuous law.
    """
    q = robot.home_q_rad.copy()
    T = tool_pose(robot, q)
    target = T.translation + np.array([0.01, 0.0, 0.0])
    out = cartesian_impedance(
        robot,
        slave_dynamics(robot, robot.model.createData(), q, np.zeros(robot.nq)),
        target,
        T.rotation,
        GAINS,
        0.0,
    )
    J, _, g = _terms(robot, q)
    expected = J.T @ np.array([35.0, 0.0, 0.0, 0.0, 0.0, 0.0]) + g
    np.testing.assert_allclose(out.tau_nm, expected, atol=1e-9)
    assert out.saturated_joints == 0


def test_null_space_torque_does_not_move_the_tool(panda: RobotModel) -> None:
    """Dynamic consistency (001 eq 8): Lambda J M^-1 (tau - g) = 0 for a pure posture torque."""
    q = panda.home_q_rad + np.array([0.2, 0.0, -0.2, 0.1, 0.1, 0.0, 0.1])
    T = tool_pose(panda, q)
    out = cartesian_impedance(
        panda,
        slave_dynamics(panda, panda.model.createData(), q, np.zeros(7)),
        T.translation,
        T.rotation,
        GAINS,
        0.0,
    )
    J, M, g = _terms(panda, q)
    task_accel = J @ np.linalg.solve(M, out.tau_nm - g)
    assert np.linalg.norm(out.tau_nm - g) > 0.1, "the posture spring should be active"
    np.testing.assert_allclose(task_accel, 0.0, atol=1e-5)


def test_explicit_damping_would_be_unstable_at_1_khz(robot: RobotModel) -> None:
    """Why the damping is implicit: max eig(dt M^-1 J^T D_C J) > 2 at home for both robots."""
    J, M, _ = _terms(robot, robot.home_q_rad)
    D_q = J.T @ np.diag(GAINS.damping) @ J
    worst = np.linalg.eigvals(np.linalg.solve(M, D_q)).real.max() * 1e-3
    assert worst > 2.0
    assert worst == pytest.approx({"panda": 3.04, "tx60l": 113.5}[robot.name], rel=0.01)


def test_impedance_settles_on_a_free_space_target(robot: RobotModel) -> None:
    """2 cm away in free space: after 1.5 s the tool is within 0.1 mm of the target, at rest."""
    data = robot.model.createData()
    with PhysicsWorld(robot, SceneConfig()) as world:
        T = tool_pose(robot, robot.home_q_rad)
        target = T.translation + np.array([0.0, 0.02, 0.01])
        for _ in range(1500):
            q, qd = world.joint_state()
            dyn = slave_dynamics(robot, data, q, qd)
            out = cartesian_impedance(robot, dyn, target, T.rotation, GAINS, 1e-3)
            world.apply_torques(out.tau_nm)
            world.step()
        q, qd = world.joint_state()
    final = tool_pose(robot, q)
    assert np.linalg.norm(final.translation - target) < 1e-4
    assert np.linalg.norm(pin.log3(T.rotation @ final.rotation.T)) < 1e-3
    assert np.abs(qd).max() < 1e-3


def test_torques_are_clamped_to_the_effort_limits(tx60l: RobotModel) -> None:
    q = tx60l.home_q_rad.copy()
    T = tool_pose(tx60l, q)
    far = T.translation + np.array([0.0, 0.0, 1.0])  # 1 m error: 3500 N demanded
    out = cartesian_impedance(
        tx60l,
        slave_dynamics(tx60l, tx60l.model.createData(), q, np.zeros(6)),
        far,
        T.rotation,
        GAINS,
        1e-3,
    )
    assert out.saturated_joints > 0
    assert np.all(np.abs(out.tau_nm) <= tx60l.tau_max_nm)


def test_gains_need_six_values() -> None:
    with pytest.raises(ValueError, match="6 values"):
        ImpedanceGains.from_config(ControllerConfig(stiffness=(1.0, 2.0)))
    with pytest.raises(ValueError, match=">= 0"):
        ImpedanceGains.from_config(ControllerConfig(damping=(-1.0,) * 6))
