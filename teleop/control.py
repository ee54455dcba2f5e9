"""Slave controllers: joint torques from the robot state and a Cartesian tool target."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv as _dposv

from scene.robots import RobotModel
from teleop.config import ControllerConfig

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _spd_solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Solves A X = B for symmetric positive definite A, reading only A's upper triangle.

    LAPACK's Cholesky solve costs ~1 us here against ~4-18 us for `np.linalg.solve`. A matrix
    that is not positive definite (it should never happen) falls back to an LU solve of the
    symmetrised matrix.
    """
    _, x, info = _dposv(A, B)
    if info == 0:
        return x
    full = np.triu(A) + np.triu(A, 1).T
    return np.linalg.solve(full, B)


@dataclass(frozen=True)
class ImpedanceGains:
    """Gains as arrays, built once from the controller section."""

    stiffness: np.ndarray  # (6,) K_C diagonal
    damping: np.ndarray  # (6,) D_C diagonal
    null_damping: float
    null_stiffness: float
    singular_damping: float

    @staticmethod
    def from_config(config: ControllerConfig) -> ImpedanceGains:
        """Checks the section's shapes and signs and converts it."""
        k = np.asarray(config.stiffness, dtype=float)
        d = np.asarray(config.damping, dtype=float)
        if k.shape != (6,) or d.shape != (6,):
            raise ValueError(
                f"controller: stiffness and damping need 6 values, got {k.size} and {d.size}"
            )
        if (k < 0).any() or (d < 0).any():
            raise ValueError("controller: stiffness and damping must be >= 0")
        return ImpedanceGains(
            k,
            d,
            config.null_damping_nm_s_per_rad,
            config.null_stiffness_nm_per_rad,
            config.singular_damping,
        )


@dataclass(frozen=True)
class ControlOutput:
    """What the controller computed this tick.

    Attributes:
        tau_nm: (nq,) commanded joint torques after the effort clamp.
        tool_world_m: (3,) tool-sphere centre before the physics step.
        tool_velocity_world_m_s: (3,) its linear velocity.
        saturated_joints: how many joints hit their effort limit this tick.
    """

    tau_nm: np.ndarray
    tool_world_m: np.ndarray
    tool_velocity_world_m_s: np.ndarray
    saturated_joints: int


def cartesian_impedance(
    robot: RobotModel,
    data: pin.Data,
    q: np.ndarray,
    qd: np.ndarray,
    target_world_m: np.ndarray,
    R_world_target: np.ndarray,
    gains: ImpedanceGains,
    dt_s: float,
) -> ControlOutput:
    """Cartesian impedance with gravity and Coriolis compensation (seed 002).

    The law is tau = J^T (K_C e - D_C J qd) + C(q, qd) qd + g(q), with e = [p_d - p; log3(R_d R^T)]
    in the world frame and J the tool Jacobian (LOCAL_WORLD_ALIGNED).

    Discretisation: the damping acts on the velocity at the end of the step (implicit damping,
    as MuJoCo does for joint damping): with D_q = J^T D_C J, solve (M + dt D_q) qdd =
    tau_K - D_q qd and command tau = tau_K - D_q (qd + dt qdd) + C qd + g. At 1 kHz the
    explicit form is unstable: max eig(dt M^-1 D_q) is 3.0 for the Panda's wrist and 114 for
    the TX60L's at home (stable needs < 2), because neither model carries the motors' reflected
    inertia.

    For a redundant arm (the Panda) tau_K also holds N^T (k_n (q_home - q) - d_n qd), with
    N^T = I - J^T Jbar^T the null-space projector of the dynamically consistent generalised
    inverse Jbar = M^-1 J^T Lambda, Lambda = (J M^-1 J^T)^-1 (001 eq 8). Lambda J M^-1 comes from
    a linear solve with lambda^2 I added to J M^-1 J^T (no pseudo-inverse). Torques are clamped
    to the URDF effort limits last.

    Args:
        robot: the loaded robot.
        data: the caller's pinocchio scratch data for `robot.model` (one per thread).
        q, qd: (nq,) joint positions and velocities.
        target_world_m: (3,) desired tool-sphere centre.
        R_world_target: (3, 3) desired tool orientation.
        gains: impedance gains.
        dt_s: the control and physics step.

    Returns:
        The commanded torques and the tool state they were computed from.
    """
    model, fid = robot.model, robot.tool_frame_id
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacement(model, data, fid)
    T = data.oMf[fid]
    p = T.translation.copy()
    J = pin.getFrameJacobian(model, data, fid, _LWA)
    v = J @ qd
    e = np.empty(6)
    e[:3] = target_world_m - p
    e[3:] = pin.log3(R_world_target @ T.rotation.T)
    M = pin.crba(model, data, q)  # upper triangle only: the SPD solves below read just that
    D_q = J.T @ (gains.damping[:, None] * J)
    tau_k = J.T @ (gains.stiffness * e)
    if robot.redundant:
        MinvJT = _spd_solve(M, J.T)  # (nq, 6)
        A = J @ MinvJT
        A.flat[:: A.shape[0] + 1] += gains.singular_damping
        LJMinv = _spd_solve(A, MinvJT.T)  # Lambda J M^-1 = Jbar^T, (6, nq)
        tau_null = gains.null_stiffness * (robot.home_q_rad - q) - gains.null_damping * qd
        tau_k += tau_null - J.T @ (LJMinv @ tau_null)
    qdd = _spd_solve(M + dt_s * D_q, tau_k - D_q @ qd)
    # M qdd = tau_k - D_q (qd + dt qdd): the commanded torque needs no product with M.
    tau = tau_k - D_q @ (qd + dt_s * qdd) + pin.nonLinearEffects(model, data, q, qd)
    limit = robot.tau_max_nm
    saturated = int(np.count_nonzero(np.abs(tau) > limit))
    if saturated:
        tau = np.clip(tau, -limit, limit)
    return ControlOutput(tau, p, v[:3], saturated)
