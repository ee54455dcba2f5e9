"""Both robots: pinocchio and pybullet agree, geometry matches the datasheets, errors are clear."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from scene._urdf_tx60l import URDF_PATH, tx60l_urdf_text
from scene.config import RobotConfig, SceneConfig
from scene.errors import RobotFileError, UnknownRobotError
from scene.robots import RobotModel, load_robot
from scene.world import PhysicsWorld

N_CONFIGS = 20


def _random_configs(robot: RobotModel, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # Stay inside the limits and within +-pi (the +-270 deg TX60L wrists wrap otherwise).
    lo = np.maximum(robot.q_lower_rad, -math.pi)
    hi = np.minimum(robot.q_upper_rad, math.pi)
    return rng.uniform(lo, hi, size=(n, robot.nq))


def _pybullet_terms(world: PhysicsWorld, q: np.ndarray) -> dict[str, np.ndarray]:
    """Tool pose, tool Jacobian, mass matrix and gravity torques as pybullet computes them."""
    c, body, link = world.client, world.robot_body, world.tool_link
    world.reset(q)
    state = p.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=c)
    zeros = [0.0] * len(q)
    # The Jacobian's local position is relative to the link's centre of mass; the tool sphere's
    # inertial sits at its link origin, so [0, 0, 0] is the sphere centre.
    j_lin, j_ang = p.calculateJacobian(
        body, link, [0.0] * 3, q.tolist(), zeros, zeros, physicsClientId=c
    )
    return {
        "pos": np.array(state[4]),
        "rot": np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3),
        "J": np.vstack([np.array(j_lin), np.array(j_ang)]),
        "M": np.array(p.calculateMassMatrix(body, q.tolist(), physicsClientId=c)),
        "g": np.array(
            p.calculateInverseDynamics(body, q.tolist(), zeros, zeros, physicsClientId=c)
        ),
    }


def _pinocchio_terms(robot: RobotModel, q: np.ndarray) -> dict[str, np.ndarray]:
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    T = data.oMf[robot.tool_frame_id]
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    return {
        "pos": T.translation.copy(),
        "rot": T.rotation.copy(),
        "J": pin.getFrameJacobian(
            model, data, robot.tool_frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        ).copy(),
        "M": M,
        "g": pin.computeGeneralizedGravity(model, data, q).copy(),
    }


def test_pinocchio_and_pybullet_agree_at_random_configurations(robot: RobotModel) -> None:
    """Pose <= 1e-6 m, Jacobian <= 1e-6, mass matrix <= 1e-6 relative, gravity <= 1e-6 N m."""
    with PhysicsWorld(robot, SceneConfig()) as world:
        for q in _random_configs(robot, N_CONFIGS, seed=7):
            bullet, pino = _pybullet_terms(world, q), _pinocchio_terms(robot, q)
            np.testing.assert_allclose(bullet["pos"], pino["pos"], rtol=0, atol=1e-6)
            np.testing.assert_allclose(bullet["rot"], pino["rot"], rtol=0, atol=1e-6)
            np.testing.assert_allclose(bullet["J"], pino["J"], rtol=0, atol=1e-6)
            rel = np.linalg.norm(bullet["M"] - pino["M"]) / np.linalg.norm(pino["M"])
            assert rel <= 1e-6, f"mass matrix differs by {rel:.2e} (relative) at q={q}"
            np.testing.assert_allclose(bullet["g"], pino["g"], rtol=0, atol=1e-6)


def test_tx60l_flange_at_zero_is_0920_m_from_the_j2_axis(tx60l: RobotModel) -> None:
    """Datasheet reach: 400 + 450 + 70 mm from J2 to the flange; flange at (0, 0.02, 1.295)."""
    data = tx60l.model.createData()
    pin.framesForwardKinematics(tx60l.model, data, np.zeros(tx60l.nq))
    flange = data.oMf[tx60l.model.getFrameId(tx60l.flange_frame)].translation
    j2 = data.oMi[tx60l.model.getJointId("joint_2")]
    axis = j2.rotation[:, 1]  # joint_2 turns about its local y
    offset = flange - j2.translation
    distance = np.linalg.norm(offset - offset.dot(axis) * axis)
    assert distance == pytest.approx(0.920, abs=1e-9)
    np.testing.assert_allclose(flange, [0.0, 0.02, 1.295], atol=1e-9)


def test_tool_sphere_sits_one_radius_past_the_flange(robot: RobotModel) -> None:
    """Seed 002's steel sphere, r = 0.025 m, centred 0.025 m along the flange's z axis."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.home_q_rad)
    flange = data.oMf[robot.model.getFrameId(robot.flange_frame)]
    tool = data.oMf[robot.tool_frame_id]
    np.testing.assert_allclose(flange.actInv(tool).translation, [0.0, 0.0, 0.025], atol=1e-12)
    assert robot.tool_radius_m == 0.025
    steel_mass = 7850.0 * 4.0 / 3.0 * math.pi * 0.025**3  # 0.514 kg
    body = robot.model.frames[robot.tool_frame_id].parentJoint
    assert robot.model.inertias[body].mass > steel_mass  # the sphere is lumped into the wrist


def test_panda_carries_the_identified_gaz_2019_masses(panda: RobotModel) -> None:
    """Link masses 4.971, 0.647, 3.229, 3.588, 1.226, 1.667, 0.736 kg (+ the tool on link 7)."""
    masses = [panda.model.inertias[i].mass for i in range(1, 8)]
    tool = 7850.0 * 4.0 / 3.0 * math.pi * 0.025**3
    expected = [4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522 + tool]
    np.testing.assert_allclose(masses, expected, rtol=1e-6)
    # Not pybullet_data's placeholder: its every link has I = diag(0.1, 0.1, 0.1).
    assert panda.model.inertias[1].inertia[0, 0] != pytest.approx(0.1)


def test_limits_come_from_the_specifications(panda: RobotModel, tx60l: RobotModel) -> None:
    """Panda: Franka's spec. TX60L: the Staubli manual's degrees, converted to radians."""
    np.testing.assert_allclose(
        panda.q_upper_rad, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
    )
    np.testing.assert_allclose(panda.v_max_rad_s, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(panda.tau_max_nm, [87.0] * 4 + [12.0] * 3)
    np.testing.assert_allclose(
        np.degrees(tx60l.q_lower_rad), [-180, -127.5, -152.5, -270, -122.5, -270]
    )
    np.testing.assert_allclose(np.degrees(tx60l.q_upper_rad), [180, 127.5, 152.5, 270, 132.5, 270])
    np.testing.assert_allclose(np.degrees(tx60l.v_max_rad_s), [435, 385, 500, 995, 1065, 1445])
    np.testing.assert_allclose(tx60l.tau_max_nm, [126, 47, 32, 7, 8, 2])


def test_home_pose_points_the_tool_down_within_the_torque_limits(robot: RobotModel) -> None:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.home_q_rad)
    z_tool = data.oMf[robot.tool_frame_id].rotation[:, 2]
    np.testing.assert_allclose(z_tool, [0.0, 0.0, -1.0], atol=1e-3)
    gravity = pin.computeGeneralizedGravity(robot.model, data, robot.home_q_rad)
    assert np.all(np.abs(gravity) < 0.6 * robot.tau_max_nm)


def test_committed_tx60l_urdf_is_the_generators_output() -> None:
    assert URDF_PATH.read_text() == tx60l_urdf_text(), "run: python scripts/gen_tx60l_urdf.py"


def test_unknown_robot_name_is_named_in_the_error() -> None:
    with pytest.raises(UnknownRobotError, match=r"'ur5'.*panda, tx60l"):
        load_robot(RobotConfig(name="ur5"))


def test_missing_urdf_is_named_in_the_error(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "robot.urdf"
    with pytest.raises(RobotFileError, match=str(missing)):
        load_robot(RobotConfig(name="tx60l", urdf_path=str(missing)))


def test_malformed_urdf_is_named_in_the_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(RobotFileError, match=r"bad\.urdf.*not valid XML"):
        load_robot(RobotConfig(name="tx60l", urdf_path=str(bad)))


def test_urdf_without_the_tool_is_refused(tmp_path: Path) -> None:
    no_tool = tmp_path / "no_tool.urdf"
    text = URDF_PATH.read_text().replace('"tool_sphere"', '"something_else"')
    no_tool.write_text(text)
    with pytest.raises(RobotFileError, match="tool_sphere"):
        load_robot(RobotConfig(name="tx60l", urdf_path=str(no_tool)))
