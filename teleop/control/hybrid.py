"""Hybrid position-based normal-force control with surface prediction (paper 001, sec III-IV).

Outer loop, every `period_s` (001 Table I: 4 ms):

- the reference x_r: the tangential reference x_r0 (a script, or the operator in the assist mode)
  with its height corrected by the predicted surface profile (eq 27-28, 33), the slopes by linear
  regression over the tool's last 100 positions (eq 29-31);
- the normal s_n predicted from the contact force less its part along the motion (eq 34-37);
- the position amendment e along the normal from the impedance model with a force-deviation
  integral (eq 15-23, discrete eq 22-23), the demand x_d = x_r + e (eq 24, 32);
- the orientation demand R_d = R_i <f_r, k_p theta_r> turning the tool's z toward s_n (eq 38-42).

Inner loop, every tick: differential inverse kinematics toward (x_d, R_d) and a joint position
controller (computed torque), "provided by the robot platform itself" in 001.

Conventions: s_n points *into* the surface (the direction the tool pushes, the tool's z when it is
square to the surface); F_R is the force the tool exerts on the surface (minus the external force
on the robot); e > 0 moves the demand out of the surface. Eq 30 as printed has L22 where the
least-squares solution has L11 (it only recovers a plane whose x and y spreads are equal);
`profile_slopes` uses the least-squares form. Eq 36 as printed, F_n = F_R + F_R . s_f, is read as
F_n = F_R - (F_R . s_f) s_f (the force less its component along the motion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from haptics.dynamics import SlaveDynamics, spd_solve
from scene.robots import RobotModel
from teleop.config import HybridForceConfig
from teleop.control.force_laws import (
    InnerLoopState,
    LawInput,
    LawState,
    MpcSolver,
    amendment_speed_bound_m_s,
    cfe_step,
    effective_stiffness,
    gape_step,
)
from teleop.control.impedance import ControlOutput

_DOWN = np.array([0.0, 0.0, -1.0])
_DIAG_6 = np.arange(6)


def _norm(v: npt.NDArray[np.float64]) -> float:
    """|v| of a 3-vector (`np.linalg.norm`'s sqrt(v . v), without its ~3 us of dispatch)."""
    return math.sqrt(float(v @ v))


def _cross(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """a x b of 3-vectors (`np.cross`'s products and differences; it takes ~10 us on these)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


@lru_cache(maxsize=8)
def _upper_mask(n: int) -> npt.NDArray[np.bool_]:
    """(n, n) True on and above the diagonal (read-only: the cache shares it)."""
    mask = np.triu(np.ones((n, n), dtype=bool))
    mask.flags.writeable = False
    return mask


def _symmetric_from_upper(upper: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The full symmetric matrix whose upper triangle `upper` holds (pinocchio fills M so).

    The same numbers as `np.triu(U) + np.triu(U, 1).T` in one call instead of seven (~20 us).
    """
    return np.where(_upper_mask(upper.shape[0]), upper, upper.T)


def check_hybrid(config: HybridForceConfig, dt_s: float) -> None:
    """Names the first unusable number (the named choices are checked when the config is made)."""
    ticks = config.period_s / dt_s
    if not (config.period_s > 0 and abs(ticks - round(ticks)) < 1e-9 and round(ticks) >= 1):
        raise ValueError(
            f"hybrid force: period_s={config.period_s} must be a whole number of {dt_s} s ticks"
        )
    for name in ("stiffness_n_per_m", "joint_bandwidth_hz", "joint_damping_ratio"):
        if not getattr(config, name) > 0:
            raise ValueError(f"hybrid force: {name} must be > 0, got {getattr(config, name)}")
    for name in (
        "damping_n_s_per_m",
        "inertia_kg",
        "integral_gain",
        "orientation_gain",
        "integral_limit_n",
        "max_amendment_m",
        "ik_damping",
        "soft_force_rate_n_s",
        "max_soft_amendment_speed_m_s",
    ):
        if not getattr(config, name) >= 0:
            raise ValueError(f"hybrid force: {name} must be >= 0, got {getattr(config, name)}")
    if config.history < 3:
        raise ValueError(f"hybrid force: history must be >= 3, got {config.history}")


# -- eq 22-23: the discrete impedance model with the force-deviation integral ------------------


@dataclass(frozen=True)
class ImpedanceState:
    """e(j-1), e(j-2) and the integral omega(j-1) of 001 eq 22-23."""

    e1_m: float = 0.0
    e2_m: float = 0.0
    omega_n: float = 0.0


def impedance_step(
    state: ImpedanceState, force_n: float, config: HybridForceConfig
) -> tuple[ImpedanceState, float]:
    """One outer period of 001 eq 22-23 along the normal.

    omega(j) = omega(j-1) + eta T (F(j) - F_d)
    e(j) = [(2B/T^2 + D/T) e(j-1) - B/T^2 e(j-2) + U(j) + omega(j)] / (B/T^2 + D/T + K)

    Args:
        state: the previous periods.
        force_n: F(j), the normal force the tool exerts now.
        config: the parameters.

    Returns:
        (new state, e(j)) with e > 0 out of the surface (U = F - F_d > 0: too much force).
    """
    T, B, D, K = (
        config.period_s,
        config.inertia_kg,
        config.damping_n_s_per_m,
        config.stiffness_n_per_m,
    )
    u = force_n - config.desired_force_n
    limit = config.integral_limit_n
    omega = min(max(state.omega_n + config.integral_gain * T * u, -limit), limit)
    b = B / (T * T)
    free = ((2.0 * b + D / T) * state.e1_m - b * state.e2_m + u + omega) / (b + D / T + K)
    e = free
    if config.max_amendment_speed_m_s > 0.0:
        step = config.max_amendment_speed_m_s * T
        e = min(max(e, state.e1_m - step), state.e1_m + step)
    e = min(max(e, -config.max_amendment_m), config.max_amendment_m)
    if e != free:
        # Conditional integration: while the amendment is held by its bounds (the approach) the
        # integral does not wind up; 2.5 s of approach wound it to -16 N and an 8 s overshoot.
        omega = state.omega_n
    return ImpedanceState(e, state.e1_m, omega), e


# -- eq 27-33: the surface profile -------------------------------------------------------------


def profile_slopes(
    points_m: npt.NDArray[np.float64], min_spread_m2: float = 1e-10
) -> tuple[float, float]:
    """001 eq 29-31: the slopes (a_x, a_y) of z = a_x x + a_y y + c over (N, 3) positions.

    Least squares on the centred sums L10, L11, L12, L20, L22; when the positions spread along
    one axis only (a straight path), that axis alone is regressed and the other slope is 0.
    """
    assert points_m.ndim == 2 and points_m.shape[1] == 3, points_m.shape
    d = points_m - points_m.sum(axis=0) / points_m.shape[0]  # the mean, as np.mean forms it
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    l10, l11, l12 = float(x @ z), float(x @ x), float(x @ y)
    l20, l22 = float(y @ z), float(y @ y)
    det = l11 * l22 - l12 * l12
    if l11 > min_spread_m2 and l22 > min_spread_m2 and det > 1e-6 * l11 * l22:
        return (l10 * l22 - l20 * l12) / det, (l20 * l11 - l10 * l12) / det
    if l11 >= l22 and l11 > min_spread_m2:
        return l10 / l11, 0.0
    if l22 > min_spread_m2:
        return 0.0, l20 / l22
    return 0.0, 0.0


# -- eq 34-37: the normal ----------------------------------------------------------------------


def predict_normal(
    force_on_surface_n: npt.NDArray[np.float64],
    motion_m: npt.NDArray[np.float64],
    previous: npt.NDArray[np.float64],
    min_force_n: float,
    min_motion_m: float = 5e-6,
) -> npt.NDArray[np.float64]:
    """001 eq 34-37: the normal from the force less its part along the motion.

    Args:
        force_on_surface_n: (3,) F_R, the force the tool exerts on the surface.
        motion_m: (3,) the reference's displacement this period (s_f's direction).
        previous: (3,) the last normal, kept when the force is too small to tell.
        min_force_n: below this normal force the previous normal is kept.
        min_motion_m: below this slip the previous normal is kept (no sliding, no direction).

    Returns:
        (3,) s_n, unit, into the surface.
    """
    moved = _norm(motion_m)
    f = np.asarray(force_on_surface_n, dtype=float)
    # Below a few micrometres a period the tool is not sliding: static friction can point
    # anywhere in its cone (after a reversal it still holds the last slide's), so the force says
    # nothing about the normal, and the last one is kept.
    if moved <= min_motion_m:
        return previous
    s_f = motion_m / moved  # eq 34
    f = f - float(f @ s_f) * s_f  # eq 35-36: the friction part along the motion removed
    norm = _norm(f)
    if norm < min_force_n:
        return previous
    return f / norm  # eq 37


# -- eq 38-42: the orientation -----------------------------------------------------------------


def orientation_step(
    R_world_tool: npt.NDArray[np.float64], s_n: npt.NDArray[np.float64], k_p: float
) -> npt.NDArray[np.float64]:
    """001 eq 38-42: R_d = R_i <f_r, k_p theta_r>, turning the tool's z toward s_n.

    f_r = R_iz x s_n (world), theta_r = acos(R_iz . s_n); the rotation is applied in the tool
    frame (R_i times a rotation about R_i^T f_r).
    """
    z = R_world_tool[:, 2]
    axis = _cross(z, s_n)  # eq 39
    sin = _norm(axis)
    theta = math.acos(max(-1.0, min(1.0, float(z @ s_n))))  # eq 40
    if sin < 1e-12 or theta < 1e-12:
        return R_world_tool.copy()
    local = R_world_tool.T @ (axis / sin)
    return R_world_tool @ pin.exp3(local * (k_p * theta))  # eq 41-42


# -- the controller's state and period ---------------------------------------------------------


def _empty() -> npt.NDArray[np.float64]:
    return np.zeros((0, 3))


@dataclass(frozen=True)
class HybridState:
    """Everything the hybrid controller carries between ticks.

    Attributes:
        tick: ticks since the start (the outer loop runs when tick % period_ticks == 0).
        impedance: eq 22-23's state.
        z_offset_m: z_r(j) - z_r(0), the profile's correction of the reference height.
        last_reference_m: (3,) x_r0 at the last period (for eq 28's increments).
        history_m: (<= history, 3) the tool's positions at the last periods.
        s_n: (3,) the predicted normal (into the surface).
        x_d_m: (3,) the demand position; R_d: (3, 3) the demand orientation.
        q_d: (nq,) the joint demand from the inverse kinematics.
        e_m: the last amendment; force_n: the last normal force used.
    """

    tick: int = 0
    impedance: ImpedanceState = field(default_factory=ImpedanceState)
    z_offset_m: float = 0.0
    last_reference_m: npt.NDArray[np.float64] | None = None
    history_m: npt.NDArray[np.float64] = field(default_factory=_empty)
    s_n: npt.NDArray[np.float64] = field(default_factory=lambda: _DOWN.copy())
    x_d_m: npt.NDArray[np.float64] | None = None
    R_d: npt.NDArray[np.float64] | None = None
    q_d: npt.NDArray[np.float64] | None = None
    e_m: float = 0.0
    force_n: float = 0.0


def outer_step(
    state: HybridState,
    config: HybridForceConfig,
    reference_m: npt.NDArray[np.float64],
    dyn: SlaveDynamics,
    force_on_surface_n: npt.NDArray[np.float64],
    tool_radius_m: float = 0.0,
    law_input: LawInput | None = None,
    mpc: MpcSolver | None = None,
) -> HybridState:
    """One outer period: profile, normal, impedance amendment and orientation demand.

    Args:
        state: the controller's state.
        config: the parameters.
        reference_m: (3,) x_r0(j), the tangential reference (its height is the starting one).
        dyn: the slave's terms now (the tool's position and orientation).
        force_on_surface_n: (3,) F_R, the force the tool exerts on the surface now.
        tool_radius_m: the tool sphere's radius (the lever from its centre to the contact).
        law_input: the measurements the "mpc", "gape" and "cfe" laws read.
        mpc: the MPC's solver ("mpc").

    Returns:
        The state with the new demands (x_d, R_d).
    """
    ref = np.asarray(reference_m, dtype=float)
    last_ref = ref if state.last_reference_m is None else state.last_reference_m
    history = np.vstack([state.history_m, dyn.p_world_tool])[-config.history :]
    z_offset = state.z_offset_m
    if config.predict_profile and history.shape[0] >= config.history:
        a_x, a_y = profile_slopes(history)  # eq 29-31
        z_offset += a_x * (ref[0] - last_ref[0]) + a_y * (ref[1] - last_ref[1])  # eq 27-28
    x_r = ref + np.array([0.0, 0.0, z_offset])  # eq 32-33
    # s_f is the direction the tool slides on the surface (eq 34: "the moving direction of the
    # end-effector"): the contact point's velocity, the sphere's centre velocity plus its spin
    # times the lever to the contact. The reference's direction misses sideways slip, and the
    # centre's misses the sphere turning in place (the orientation adjustment does that): either
    # way the friction left in F_n tilts the normal, which turns the tool, which slides it more.
    v, w = dyn.v_world_tool[:3], dyn.v_world_tool[3:]
    slip = (v + _cross(w, tool_radius_m * state.s_n)) * config.period_s
    measured = predict_normal(force_on_surface_n, slip, state.s_n, config.min_normal_force_n)
    blended = state.s_n + config.normal_smoothing * (measured - state.s_n)
    s_n = blended / _norm(blended)
    force = float(force_on_surface_n @ s_n)
    if state.x_d_m is None:
        # The first period: the demand starts where the tool is (e out of the surface by the
        # tool's height over the reference), so the bounded de/dt is the approach; starting at
        # the reference made the joint loop drop the tool onto the surface at ~1 m/s.
        start = float((x_r - dyn.p_world_tool) @ s_n)
        state = replace(state, e_m=start, impedance=ImpedanceState(start, start, 0.0))
    # How far the tool lags the demand along the normal (the MPC's inner-loop model starts
    # from it).
    loop_error = 0.0 if state.x_d_m is None else float((state.x_d_m - dyn.p_world_tool) @ s_n)
    impedance, e = _amendment(state, config, force, law_input, mpc, loop_error)
    x_d = x_r - e * s_n  # eq 24 along the normal (e > 0: out of the surface)
    # R_i of eq 41 is the last demand, not the measured orientation: the joint loop holds the
    # wrist with a small static error under the contact's torque (friction at the sphere), and
    # a demand built on the measurement ratchets along with that error (26 deg off the normal
    # in the inclined run) instead of settling on the normal.
    R_i = dyn.R_world_tool if state.R_d is None else state.R_d
    R_d = orientation_step(R_i, s_n, config.orientation_gain) if config.adjust_orientation else R_i
    return HybridState(
        state.tick, impedance, z_offset, ref, history, s_n, x_d, R_d, state.q_d, e, force
    )


def _speed_bound(config: HybridForceConfig, inp: LawInput, base_m_s: float) -> float:
    """A force law's speed bound on the material the sensor names (`base_m_s` but on a soft
    one, with `soft_force_rate_n_s` set)."""
    return amendment_speed_bound_m_s(
        base_m_s,
        inp.hertz_gain,
        config.desired_force_n,
        config.soft_force_rate_n_s,
        config.max_soft_amendment_speed_m_s,
    )


def _amendment(
    state: HybridState,
    config: HybridForceConfig,
    force: float,
    inp: LawInput | None,
    mpc: MpcSolver | None,
    loop_error_m: float = 0.0,
) -> tuple[ImpedanceState, float]:
    """The period's amendment e (> 0 out of the surface) by the configured force law."""
    law = config.force_law
    if law == "impedance":
        return impedance_step(state.impedance, force, config)
    assert inp is not None, f"force law {law!r} needs its measurements"
    depth = -state.e_m
    step = config.max_amendment_speed_m_s * config.period_s
    if not math.isfinite(inp.stiffness_n_per_m):
        return state.impedance, -(depth + step)  # no contact yet: approach at the bounded speed
    if law == "cfe":
        _, new_depth = cfe_step(
            LawState(depth),
            inp,
            config.desired_force_n,
            config.period_s,
            config.cfe_time_constant_s,
            _speed_bound(config, inp, config.max_amendment_speed_m_s),
        )
    elif law == "gape":
        _, new_depth = gape_step(
            LawState(depth),
            inp,
            config.desired_force_n,
            config.period_s,
            config.gape_time_constant_s,
            _speed_bound(config, inp, config.max_amendment_speed_m_s),
        )
    else:
        assert mpc is not None
        k_eff = effective_stiffness(inp.stiffness_n_per_m, inp.loop_stiffness_n_per_m)
        args = (depth, inp.force_n, k_eff, config.desired_force_n, config.period_s, inp.joints)
        if isinstance(mpc, MpcSolver) and mpc.config.inner_loop_model == "second_order":
            # The inner-loop model's start (the engine's asynchronous MPC poses the lag model's
            # problem only: it takes `MpcSolver.solve`'s first six arguments).
            plant = InnerLoopState(
                inp.stiffness_n_per_m,
                inp.loop_stiffness_n_per_m,
                loop_error_m,
                inp.depth_rate_m_s,
                inp.hertz_gain,
                inp.force_rate_n_s,
            )
            # The MPC's own bound (MpcConfig.max_speed_m_s), raised alike on a soft material.
            new_depth = mpc.solve(
                *args, plant, speed_bound_m_s=_speed_bound(config, inp, mpc.config.max_speed_m_s)
            )
        else:
            new_depth = mpc.solve(*args)
    new_depth = min(max(new_depth, -config.max_amendment_m), config.max_amendment_m)
    return state.impedance, -new_depth


def ik_step(
    robot: RobotModel,
    data: pin.Data,
    q_d: npt.NDArray[np.float64],
    x_d_m: npt.NDArray[np.float64],
    R_d: npt.NDArray[np.float64],
    damping: float,
    posture_gain: float = 0.05,
) -> npt.NDArray[np.float64]:
    """One damped-least-squares step of the joint demand toward the pose (x_d, R_d).

    The redundant Panda's spare motion pulls gently toward its home posture.
    """
    # computeJointJacobians runs the forward kinematics the frame placement needs.
    pin.computeJointJacobians(robot.model, data, q_d)
    T = pin.updateFramePlacement(robot.model, data, robot.tool_frame_id)
    err = np.concatenate([x_d_m - T.translation, pin.log3(R_d @ T.rotation.T)])
    J = pin.getFrameJacobian(robot.model, data, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
    JJt = J @ J.T
    JJt[_DIAG_6, _DIAG_6] += damping
    dq = J.T @ spd_solve(JJt, err)
    if robot.nq > 6:
        null = np.eye(robot.nq) - J.T @ spd_solve(JJt, J)
        dq += null @ (posture_gain * (robot.home_q_rad - q_d))
    q = q_d + dq
    return np.clip(q, robot.q_lower_rad, robot.q_upper_rad)


def joint_position_control(
    robot: RobotModel, dyn: SlaveDynamics, q_d: npt.NDArray[np.float64], config: HybridForceConfig
) -> ControlOutput:
    """The inner joint position loop: tau = M' (w^2 (q_d - q) - 2 zeta w qd) + C qd + g, clamped,
    with M' = M + joint_min_inertia I.

    `tau_task_nm` is tau - g before the clamp, as the impedance controller reports it (the
    dynamics-based contact model reads it).
    """
    w = 2.0 * math.pi * config.joint_bandwidth_hz
    acc = w * w * (q_d - dyn.q) - 2.0 * config.joint_damping_ratio * w * dyn.qd
    M = _symmetric_from_upper(dyn.M_upper)
    if config.joint_min_inertia_kg_m2:  # adding 0 would change nothing
        M[np.diag_indices_from(M)] += config.joint_min_inertia_kg_m2
    tau_task = M @ acc + (dyn.nle - dyn.gravity)
    tau = tau_task + dyn.gravity
    limit = robot.tau_max_nm
    saturated = int(np.count_nonzero(np.abs(tau) > limit))
    return ControlOutput(np.clip(tau, -limit, limit), acc, tau_task, saturated)
