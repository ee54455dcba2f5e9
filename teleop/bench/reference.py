"""The bench's plain reference: the same task written the way a first-day haptic loop is written.

`telehaptics bench` runs this loop beside `Session.step` so that the project's speed is read as a
ratio to a loop that does the same work on the same host at the same moment (a noisy host slows
both alike). The task is the bench's: the same robot URDF, the same floor, table and block in the
same places, the same press-and-slide script (`teleop.master.sources.press_slide_path`), the same
impedance gains (`teleop.controller`). Everything else is what a person writes on day one:

- the world is built here with plain pybullet calls (`connect`, `createCollisionShape`,
  `createMultiBody`, `loadURDF`, `changeDynamics`); only the numbers of where the block and table
  go come from `scene.world.layout_for`, so that both loops press the identical scene;
- each tick: `getJointStates` and `getLinkState`, pybullet's own `calculateJacobian`,
  `calculateMassMatrix` and `calculateInverseDynamics` (C(q, qd) qd + g(q): zero acceleration, the
  measured velocity, as the project's law compensates), a numpy Cartesian impedance law,
  `setJointMotorControlArray(TORQUE_CONTROL)`, `stepSimulation`, `getContactPoints`.

The law is the project's (`teleop.control.impedance.cartesian_impedance`) in numpy: implicit
damping, because the explicit form is unstable at 1 kHz on both arms (that function's docstring
says why), and for the redundant Panda the same weak null-space posture spring and damping. No
motion filter, mapping state, safety limits, rendering or snapshot: the script's point is the
target.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet as p

from scene.materials import Material, get_material, linearised_hertz_stiffness_n_per_m
from scene.robots import RobotModel
from scene.world import layout_for
from teleop.config import Config
from teleop.master.sources import MasterSource

REFERENCE_STAGES: tuple[str, ...] = ("state", "dynamics", "control", "physics", "contact")
_NORMAL_FORCE = 9  # getContactPoints: the normal force of a point, N


def orientation_error(
    quat_target_xyzw: npt.NDArray[np.float64], quat_xyzw: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """The rotation vector of q_target q^-1 (world frame): log3(R_target R^T)."""
    x1, y1, z1, w1 = quat_target_xyzw
    x2, y2, z2, w2 = -quat_xyzw[0], -quat_xyzw[1], -quat_xyzw[2], quat_xyzw[3]
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    v = np.array(
        (
            w1 * x2 + w2 * x1 + y1 * z2 - z1 * y2,
            w1 * y2 + w2 * y1 + z1 * x2 - x1 * z2,
            w1 * z2 + w2 * z1 + x1 * y2 - y1 * x2,
        )
    )
    if w < 0.0:  # the short way round
        w, v = -w, -v
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v
    return (2.0 * math.atan2(s, w) / s) * v


@dataclass(frozen=True)
class PlainGains:
    """The impedance gains and limits as arrays, made once from the config and the URDF."""

    stiffness: npt.NDArray[np.float64]  # (6,) K_C diagonal
    damping: npt.NDArray[np.float64]  # (6,) D_C diagonal
    null_stiffness_nm_per_rad: float
    null_damping_nm_s_per_rad: float
    q_home_rad: npt.NDArray[np.float64]  # (nq,) the null-space posture spring's rest pose
    tau_max_nm: npt.NDArray[np.float64]  # (nq,) effort limits


def impedance_torque(
    J: npt.NDArray[np.float64],
    M: npt.NDArray[np.float64],
    nle: npt.NDArray[np.float64],
    q: npt.NDArray[np.float64],
    qd: npt.NDArray[np.float64],
    error: npt.NDArray[np.float64],
    gains: PlainGains,
    dt_s: float,
) -> npt.NDArray[np.float64]:
    """Cartesian impedance with implicit damping and C qd + g compensation, in numpy.

    Args:
        J: (6, nq) tool Jacobian (world axes, linear rows first).
        M: (nq, nq) mass matrix.
        nle: (nq,) C(q, qd) qd + g(q).
        q, qd: (nq,) joint state.
        error: (6,) target minus tool: position (m) and rotation vector (rad), world frame.
        gains: the gains and limits.
        dt_s: the step.

    Returns:
        (nq,) joint torques, clamped to the effort limits.
    """
    D_q = J.T @ np.diag(gains.damping) @ J
    tau_k = J.T @ (gains.stiffness * error)
    if q.shape[0] > 6:  # redundant: a posture spring and damping in the null space
        tau_null = gains.null_stiffness_nm_per_rad * (gains.q_home_rad - q)
        tau_null -= gains.null_damping_nm_s_per_rad * qd
        MinvJT = np.linalg.solve(M, J.T)
        Lambda = np.linalg.inv(J @ MinvJT + 1e-6 * np.eye(6))
        JbarT = Lambda @ MinvJT.T
        tau_k += tau_null - J.T @ (JbarT @ tau_null)
    # Implicit damping: (M + dt D_q) qdd = tau_k - D_q qd, then damp the end-of-step velocity.
    qdd = np.linalg.solve(M + dt_s * D_q, tau_k - D_q @ qd)
    tau = tau_k - D_q @ (qd + dt_s * qdd) + nle
    return np.clip(tau, -gains.tau_max_nm, gains.tau_max_nm)


class ReferenceLoop:
    """The plain loop on its own pybullet DIRECT client; steps like a `Session` for the runners.

    Args:
        config: the bench's configuration (scene, script timing, mapping scale, gains).
        robot: the loaded robot: only its URDF path, home pose and tool-link name are used.
        source: the operator's path in the master frame (the bench's press-and-slide script).
    """

    def __init__(self, config: Config, robot: RobotModel, source: MasterSource) -> None:
        scene = config.scene
        if scene.preset != "block":
            raise ValueError(f"bench reference: knows the 'block' scene only, not {scene.preset!r}")
        self.config = config
        self.source = source
        self.dt_s = scene.dt_s
        self.stage_ns = np.zeros(len(REFERENCE_STAGES), dtype=np.int64)
        self.step_index = 0
        self._scale = config.teleop.mapping.scale
        block_material = get_material(scene.block_material, scene.material_set)
        layout = layout_for(robot, scene)
        c = self.client = p.connect(p.DIRECT)
        try:
            p.setTimeStep(scene.dt_s, physicsClientId=c)
            p.setGravity(0.0, 0.0, -scene.gravity_m_per_s2, physicsClientId=c)
            p.setPhysicsEngineParameter(
                numSolverIterations=scene.solver_iterations,
                deterministicOverlappingPairs=1,
                physicsClientId=c,
            )
            plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
            p.createMultiBody(0.0, plane, physicsClientId=c)
            wood = get_material("wood", scene.material_set)
            self._box(layout.table_center_m, layout.table_half_extents_m, wood, robot)
            self._box(layout.block_center_m, layout.block_half_extents_m, block_material, robot)
            body = self.body = p.loadURDF(
                str(robot.urdf_path),
                useFixedBase=True,
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=c,
            )
            joints, tool = [], -1
            for j in range(p.getNumJoints(body, physicsClientId=c)):
                info = p.getJointInfo(body, j, physicsClientId=c)
                if info[2] != p.JOINT_FIXED:
                    joints.append(j)
                if info[12].decode() == robot.tool_frame:
                    tool = j
                # Zero damping: the project's world sets it so, to agree with pinocchio's model.
                p.changeDynamics(
                    body,
                    j,
                    linearDamping=0.0,
                    angularDamping=0.0,
                    jointDamping=0.0,
                    physicsClientId=c,
                )
            p.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
            p.changeDynamics(body, tool, lateralFriction=scene.tool_friction, physicsClientId=c)
            self.joints, self.tool_link = joints, tool
            gains = config.teleop.controller
            self.gains = PlainGains(
                stiffness=np.array(gains.stiffness, dtype=float),
                damping=np.array(gains.damping, dtype=float),
                null_stiffness_nm_per_rad=gains.null_stiffness_nm_per_rad,
                null_damping_nm_s_per_rad=gains.null_damping_nm_s_per_rad,
                q_home_rad=np.array(robot.home_q_rad, dtype=float),
                tau_max_nm=np.array(
                    [p.getJointInfo(body, j, physicsClientId=c)[10] for j in joints]
                ),
            )
            for j, qi in zip(joints, self.gains.q_home_rad, strict=True):
                p.resetJointState(body, j, float(qi), 0.0, physicsClientId=c)
            # Switch pybullet's default velocity motors off, or they fight the torques.
            p.setJointMotorControlArray(
                body, joints, p.VELOCITY_CONTROL, forces=[0.0] * len(joints), physicsClientId=c
            )
            home = p.getLinkState(body, tool, computeForwardKinematics=True, physicsClientId=c)
            self._anchor_m = np.array(home[4]) + np.array(config.teleop.mapping.workspace_offset_m)
            self._quat_home = np.array(home[5])
            self._zeros = [0.0] * len(joints)
        except Exception:
            p.disconnect(c)
            raise

    def _box(
        self,
        center_m: tuple[float, float, float],
        half_extents_m: tuple[float, float, float],
        material: Material,
        robot: RobotModel,
    ) -> None:
        """A static box with the material's friction (and its contact spring when soft)."""
        c = self.client
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents_m, physicsClientId=c)
        body = p.createMultiBody(0.0, shape, basePosition=center_m, physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=material.friction_coefficient, physicsClientId=c)
        if material.soft:
            k = linearised_hertz_stiffness_n_per_m(
                material.effective_modulus_pa,
                robot.tool_radius_m,
                self.config.scene.soft_contact_depth_m,
            )
            b = 2.0 * material.damping_ratio * math.sqrt(k * material.effective_mass_kg)
            p.changeDynamics(body, -1, contactStiffness=k, contactDamping=b, physicsClientId=c)

    def step(self, dt_s: float) -> float:
        """One tick; returns the tool's normal contact force after the step (N)."""
        if dt_s != self.dt_s:
            raise ValueError(f"bench reference: dt_s={dt_s} but the step is fixed at {self.dt_s}")
        clock = time.perf_counter_ns
        c, body, joints, tool = self.client, self.body, self.joints, self.tool_link
        t0 = clock()
        states = p.getJointStates(body, joints, physicsClientId=c)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        link = p.getLinkState(body, tool, computeForwardKinematics=True, physicsClientId=c)
        t1 = clock()
        q_list, qd_list = q.tolist(), qd.tolist()
        linear, angular = p.calculateJacobian(
            body, tool, [0.0, 0.0, 0.0], q_list, qd_list, self._zeros, physicsClientId=c
        )
        J = np.vstack((np.array(linear), np.array(angular)))
        M = np.array(p.calculateMassMatrix(body, q_list, physicsClientId=c))
        nle = np.array(
            p.calculateInverseDynamics(body, q_list, qd_list, self._zeros, physicsClientId=c)
        )
        t2 = clock()
        target_m = self._anchor_m + self._scale * self.source.target_m(self.step_index * dt_s)
        error = np.concatenate(
            (target_m - np.array(link[4]), orientation_error(self._quat_home, np.array(link[5])))
        )
        tau = impedance_torque(J, M, nle, q, qd, error, self.gains, dt_s)
        p.setJointMotorControlArray(
            body, joints, p.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=c
        )
        t3 = clock()
        p.stepSimulation(physicsClientId=c)
        t4 = clock()
        points = p.getContactPoints(bodyA=body, linkIndexA=tool, physicsClientId=c)
        normal_force_n = sum(pt[_NORMAL_FORCE] for pt in points)
        self.step_index += 1
        t5 = clock()
        stage = self.stage_ns
        stage[0], stage[1], stage[2], stage[3], stage[4] = (
            t1 - t0,
            t2 - t1,
            t3 - t2,
            t4 - t3,
            t5 - t4,
        )
        return float(normal_force_n)

    def close(self) -> None:
        """Disconnects the pybullet client (idempotent)."""
        if self.client >= 0:
            p.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> ReferenceLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
