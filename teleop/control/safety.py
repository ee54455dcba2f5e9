"""The slave's safety limits as pure functions: joint limits on every command, a contact-force cap.

The order in `Session.step`: the mapping keeps the target in the workspace box, the force cap
moves it out of the surface far enough that the impedance cannot press harder than the limit,
the controller computes torques, and `enforce_joint_limits` adds virtual walls at the joint
limits and damping over the speed limits before the final clamp to the effort limits. The
feedback clamp to the device maximum stays the last step of the haptic chain (the renderer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from haptics.jit import kernel
from scene.frozen import fast_init
from teleop.config import SafetyConfig


@fast_init
@dataclass(frozen=True)
class JointLimitResult:
    """What the joint limits did to one command.

    Attributes:
        tau_nm: (nq,) the command after the walls, the speed damping and the effort clamp.
        position_hits, velocity_hits, torque_hits: joints that were in their margin, over their
            speed limit, or clamped at their effort limit.
    """

    tau_nm: npt.NDArray[np.float64]
    position_hits: int
    velocity_hits: int
    torque_hits: int


@dataclass(frozen=True)
class JointLimits:
    """The URDF's joint limits, with what the per-tick check needs computed once.

    Attributes:
        q_lower_rad, q_upper_rad, v_max_rad_s, tau_max_nm: (nq,) the limits.
        margin_rad: the virtual walls start this far inside the position limits.
        mid_rad: (nq,) the middle of each joint's range.
        bound: (3 nq,) half of each range less the margin, the speed limits, the effort limits:
            a command and state with |(q - mid, qd, tau)| < bound everywhere meets no limit.
    """

    q_lower_rad: npt.NDArray[np.float64]
    q_upper_rad: npt.NDArray[np.float64]
    v_max_rad_s: npt.NDArray[np.float64]
    tau_max_nm: npt.NDArray[np.float64]
    margin_rad: float
    mid_rad: npt.NDArray[np.float64]
    bound: npt.NDArray[np.float64]


def joint_limits(
    q_lower_rad: npt.NDArray[np.float64],
    q_upper_rad: npt.NDArray[np.float64],
    v_max_rad_s: npt.NDArray[np.float64],
    tau_max_nm: npt.NDArray[np.float64],
    margin_rad: float,
) -> JointLimits:
    """Builds `JointLimits` (once per session) from the URDF's (nq,) limits and the margin."""
    lo, hi = np.asarray(q_lower_rad, float), np.asarray(q_upper_rad, float)
    v, t = np.asarray(v_max_rad_s, float), np.asarray(tau_max_nm, float)
    assert lo.shape == hi.shape == v.shape == t.shape, (lo.shape, hi.shape, v.shape, t.shape)
    bound = np.concatenate((0.5 * (hi - lo) - margin_rad, v, t))
    return JointLimits(lo, hi, v, t, float(margin_rad), 0.5 * (lo + hi), bound)


def enforce_joint_limits(
    tau_nm: npt.NDArray[np.float64],
    q_rad: npt.NDArray[np.float64],
    qd_rad_s: npt.NDArray[np.float64],
    limits: JointLimits,
    cfg: SafetyConfig,
) -> JointLimitResult:
    """Joint position, velocity and effort limits on a torque command.

    Within `joint_margin_rad` of a limit a spring-damper pushes the joint back (damping only
    while it still moves toward the limit); over its speed limit a joint is damped on the
    excess; the result is clamped to the effort limits. The usual tick meets no limit: one
    compiled test settles that (~1 us; the full path ~15 us).

    Args:
        tau_nm, q_rad, qd_rad_s: (nq,) the command and the joint state.
        limits: the robot's limits (`joint_limits`, built with `cfg.joint_margin_rad`).
        cfg: the safety section (the walls' and the damping's gains).

    Returns:
        The limited command and what each limit did.
    """
    if _meets_no_limit(q_rad, qd_rad_s, tau_nm, limits.mid_rad, limits.bound):
        return JointLimitResult(tau_nm, 0, 0, 0)
    q_lower_rad, q_upper_rad = limits.q_lower_rad, limits.q_upper_rad
    v_max_rad_s, tau_max_nm = limits.v_max_rad_s, limits.tau_max_nm
    tau = np.asarray(tau_nm, dtype=float)
    q, qd = np.asarray(q_rad, dtype=float), np.asarray(qd_rad_s, dtype=float)
    assert tau.shape == q.shape == qd.shape == q_lower_rad.shape, (tau.shape, q.shape)
    m = limits.margin_rad
    into_lo = (q_lower_rad + m) - q  # > 0: inside the lower margin
    into_hi = q - (q_upper_rad - m)  # > 0: inside the upper margin
    lo, hi = into_lo > 0.0, into_hi > 0.0
    over = np.abs(qd) > v_max_rad_s
    extra = None
    if lo.any() or hi.any():
        k, d = cfg.joint_wall_stiffness_nm_per_rad, cfg.joint_wall_damping_nm_s_per_rad
        extra = np.zeros_like(tau)
        extra[lo] += k * into_lo[lo] - d * np.minimum(qd[lo], 0.0)
        extra[hi] -= k * into_hi[hi] + d * np.maximum(qd[hi], 0.0)
    if over.any():
        extra = np.zeros_like(tau) if extra is None else extra
        excess = qd[over] - np.sign(qd[over]) * v_max_rad_s[over]
        extra[over] -= cfg.velocity_damping_nm_s_per_rad * excess
    if extra is not None:
        tau = tau + extra
    clamped = np.abs(tau) > tau_max_nm
    if clamped.any():
        tau = np.clip(tau, -tau_max_nm, tau_max_nm)
    return JointLimitResult(
        tau, int(np.count_nonzero(lo | hi)), int(np.count_nonzero(over)), int(clamped.sum())
    )


def cap_contact_depth(
    target_world_m: npt.NDArray[np.float64],
    tool_world_m: npt.NDArray[np.float64],
    normal_world: npt.NDArray[np.float64],
    stiffness_n_per_m: npt.NDArray[np.float64],
    max_force_n: float,
) -> tuple[npt.NDArray[np.float64], bool]:
    """Moves an impedance target out of a surface so its static force stays under the limit.

    The impedance pushes with about K (target - tool); along the contact normal n (out of the
    surface, into the tool) that is k_n (tool - target) . n with k_n = n^T K n. A target deeper
    than max_force / k_n behind the tool is moved back along n to that depth.

    Args:
        target_world_m: (3,) the impedance target.
        tool_world_m: (3,) the tool's centre.
        normal_world: (3,) unit contact normal (zero: no contact, nothing to cap).
        stiffness_n_per_m: (3,) the translational stiffness diagonal.
        max_force_n: the limit.

    Returns:
        (the target, whether it was moved).
    """
    n = np.asarray(normal_world, dtype=float)
    assert n.shape == (3,), n.shape
    # On floats: three numpy calls on 3-vectors cost more than the whole test.
    nx, ny, nz = n.tolist()
    kx, ky, kz = np.asarray(stiffness_n_per_m, dtype=float).tolist()
    k_n = kx * nx * nx + ky * ny * ny + kz * nz * nz
    if k_n <= 0.0:
        return target_world_m, False
    px, py, pz = np.asarray(tool_world_m, dtype=float).tolist()
    tx, ty, tz = np.asarray(target_world_m, dtype=float).tolist()
    depth = (px - tx) * nx + (py - ty) * ny + (pz - tz) * nz
    allowed = max_force_n / k_n
    if depth <= allowed:
        return target_world_m, False
    return target_world_m + (depth - allowed) * n, True


@kernel
def _meets_no_limit(
    q: npt.NDArray[np.float64],
    qd: npt.NDArray[np.float64],
    tau: npt.NDArray[np.float64],
    mid: npt.NDArray[np.float64],
    bound: npt.NDArray[np.float64],
) -> bool:
    """|(q - mid, qd, tau)| < bound everywhere (NaN fails, so it takes the full path)."""
    n = q.shape[0]
    for i in range(n):
        if not (
            abs(q[i] - mid[i]) < bound[i]
            and abs(qd[i]) < bound[n + i]
            and abs(tau[i]) < bound[2 * n + i]
        ):
            return False
    return True
