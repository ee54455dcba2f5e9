"""The slave's rigid-body terms at one tick, computed once and shared by controller and renderer."""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from scipy.linalg.lapack import dposv as _dposv

from haptics.jit import kernel, matmul, matvec, spd_solve_upper
from scene.frozen import fast_init
from scene.robots import RobotModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

# lambda^2 added to J M^-1 J^T before inverting it: below ~1e-3 relative to its smallest
# eigenvalue in the workspace (>= 0.05 for both arms at home), it only matters near singularities,
# where it bounds Lambda instead of letting it blow up.
SINGULAR_DAMPING = 1e-6


def spd_solve(A: npt.NDArray[np.float64], B: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Solves A X = B for symmetric positive definite A, reading only A's upper triangle.

    LAPACK's Cholesky solve costs ~1 us here against 4-18 us for `np.linalg.solve`. A matrix that
    is not positive definite (it should never happen) falls back to an LU solve of the
    symmetrised matrix.
    """
    _, x, info = _dposv(A, B)
    if info == 0:
        return x
    full = np.triu(A) + np.triu(A, 1).T
    # numpy's stub widens the float64 solution to floating.
    return cast("npt.NDArray[np.float64]", np.linalg.solve(full, B))


@fast_init
@dataclass(frozen=True)
class SlaveDynamics:
    """Kinematics and dynamics of the slave at (q, qd), tool frame `tool_sphere`.

    Attributes:
        q, qd: (nq,) joint state.
        p_world_tool: (3,) tool-sphere centre; R_world_tool: (3, 3) its orientation.
        J: (6, nq) tool Jacobian, LOCAL_WORLD_ALIGNED (linear rows first).
        v_world_tool: (6,) tool twist J qd (linear first).
        M_upper: (nq, nq) mass matrix, upper triangle only (as pinocchio fills it).
        nle: (nq,) C(q, qd) qd + g(q). gravity: (nq,) g(q).
        MinvJT: (nq, 6) M^-1 J^T.
        A: (6, 6) J M^-1 J^T, the inverse Cartesian mass matrix.
        JbarT: (6, nq) Lambda J M^-1 = J^{T#}, the dynamically consistent generalised inverse of
            J^T (001 eq 8), with Lambda = (A + SINGULAR_DAMPING I)^-1.
    """

    q: npt.NDArray[np.float64]
    qd: npt.NDArray[np.float64]
    p_world_tool: npt.NDArray[np.float64]
    R_world_tool: npt.NDArray[np.float64]
    J: npt.NDArray[np.float64]
    v_world_tool: npt.NDArray[np.float64]
    M_upper: npt.NDArray[np.float64]
    nle: npt.NDArray[np.float64]
    gravity: npt.NDArray[np.float64]
    MinvJT: npt.NDArray[np.float64]
    A: npt.NDArray[np.float64]
    JbarT: npt.NDArray[np.float64]


def slave_dynamics(
    robot: RobotModel, data: pin.Data, q: npt.NDArray[np.float64], qd: npt.NDArray[np.float64]
) -> SlaveDynamics:
    """Computes the slave's terms at (q, qd) with the caller's pinocchio scratch `data`.

    Args:
        robot: the loaded robot.
        data: pinocchio data for `robot.model`, one per thread.
        q, qd: (nq,) joint positions and velocities.

    Returns:
        The terms; arrays are fresh copies (safe to keep after `data` is reused).
    """
    assert q.shape == (robot.nq,) and qd.shape == (robot.nq,)
    model, fid = robot.model, robot.tool_frame_id
    pin.computeJointJacobians(model, data, q)
    T = pin.updateFramePlacement(model, data, fid)
    J = pin.getFrameJacobian(model, data, fid, _LWA)
    # pinocchio's Python bindings return copies (crba's M, nle, g): nothing here aliases `data`.
    M = pin.crba(model, data, q)
    nle = pin.nonLinearEffects(model, data, q, qd)
    gravity = pin.computeGeneralizedGravity(model, data, q)
    MinvJT, A, JbarT, v = _task_space_terms(J, M, qd)
    return SlaveDynamics(
        q=q,
        qd=qd,
        p_world_tool=T.translation.copy(),  # views into the SE3 pinocchio keeps
        R_world_tool=T.rotation.copy(),
        J=J,
        v_world_tool=v,
        M_upper=M,
        nle=nle,
        gravity=gravity,
        MinvJT=MinvJT,
        A=A,
        JbarT=JbarT,
    )


@kernel
def _task_space_terms(
    J: npt.NDArray[np.float64], M_upper: npt.NDArray[np.float64], qd: npt.NDArray[np.float64]
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]:
    """M^-1 J^T, A = J M^-1 J^T, Jbar^T = (A + damping I)^-1 J M^-1 and the twist J qd."""
    MinvJT = spd_solve_upper(M_upper, np.ascontiguousarray(J.T))
    A = matmul(J, MinvJT)
    A_damped = A.copy()
    for i in range(6):
        A_damped[i, i] += SINGULAR_DAMPING
    JbarT = spd_solve_upper(A_damped, np.ascontiguousarray(MinvJT.T))
    return MinvJT, A, JbarT, matvec(J, qd)
