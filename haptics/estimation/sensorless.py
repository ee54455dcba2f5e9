"""Sensorless external-force estimation from motor current (001 eq 1-4 and 8).

The simulated drive: each joint's motor drives the link through a reducer of ratio N; the output
torque tau_s is what the controller commands, joint friction (001 eq 4, the simulation's truth)
is taken off it before it reaches the link, and the motor current is what it takes to give tau_s
and accelerate the rotor (eq 2): I = (tau_s / N + J_m N qdd) / K_t, plus sensor noise.

The estimator inverts it with its own, identified parameters:
tau_ext = tau_d + tau_f - tau_s (eq 1), tau_s = N (K_t I - J_m N qdd) (eq 2),
tau_d = M qdd + C qd + g (eq 3), tau_f from the identified eq 4, and F_ext = (J^T)^# tau_ext
(eq 8) with the dynamically consistent inverse Lambda J M^-1 (the redundant Panda).

001 puts a first-order filter on qdd. qdd enters twice, through the link inertia (eq 3) and
through the rotor's (eq 2), and the current carries the true rotor term: filtering qdd alone
leaves J_m N^2 (qdd - qdd_f) in the estimate, 5.7 N m on the Panda's wrist in simulation (its
reflected rotor inertia is 20 times its link's). So the same first-order filter is applied to
tau_ext as a whole, i.e. to every input of this linear expression at once: qdd is filtered
where it enters, and so is the current it must cancel against. Pure functions over explicit
state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from haptics.config import SensorlessConfig
from haptics.dynamics import SlaveDynamics
from haptics.jit import kernel


@dataclass(frozen=True)
class FrictionParams:
    """001 eq 4 for one set of joints (each field is (nq,) or a scalar for all joints).

    tau_f = [alpha_c + (alpha_cl + alpha_sl exp(-|qd / beta_l|)) |tau_l|] sgn(qd)
            + alpha_v (1 - exp(-|qd / beta_v|)) sgn(qd)

    Attributes:
        alpha_c_nm: constant (Coulomb) friction.
        alpha_cl, alpha_sl: load-dependent friction per N m of load torque (dimensionless).
        beta_l_rad_s: velocity scale of the load-dependent (Stribeck-like) term.
        alpha_v_nm, beta_v_rad_s: the velocity-dependent term and its scale.
    """

    alpha_c_nm: npt.NDArray[np.float64]
    alpha_cl: npt.NDArray[np.float64]
    alpha_sl: npt.NDArray[np.float64]
    beta_l_rad_s: npt.NDArray[np.float64]
    alpha_v_nm: npt.NDArray[np.float64]
    beta_v_rad_s: npt.NDArray[np.float64]

    def scaled(self, factors: dict[str, float]) -> FrictionParams:
        """These parameters with some multiplied (an identified model's error)."""
        return replace(self, **{k: getattr(self, k) * f for k, f in factors.items()})


def joint_friction_nm(
    qd_rad_s: npt.NDArray[np.float64],
    tau_load_nm: npt.NDArray[np.float64],
    p: FrictionParams,
    sign_eps_rad_s: float = 0.0,
) -> npt.NDArray[np.float64]:
    """001 eq 4: joint friction torque (nq,) opposing qd.

    Args:
        qd_rad_s: (nq,) joint velocities.
        tau_load_nm: (nq,) the load torque (001: the joint's gravity torque).
        p: the friction parameters.
        sign_eps_rad_s: 0 for eq 4's sgn(qd); > 0 replaces it with tanh(qd / eps), which the
            simulated truth needs (a discontinuous friction torque chatters at rest).
    """
    # The sign outside the kernel: numpy's vectorised tanh rounds differently from the libm one
    # a kernel calls, and with numpy's the simulation's friction stays what it always was.
    sign = np.tanh(qd_rad_s / sign_eps_rad_s) if sign_eps_rad_s > 0 else np.sign(qd_rad_s)
    return _friction(
        qd_rad_s,
        sign,
        tau_load_nm,
        p.alpha_c_nm,
        p.alpha_cl,
        p.alpha_sl,
        p.beta_l_rad_s,
        p.alpha_v_nm,
        p.beta_v_rad_s,
    )


@kernel
def _friction(
    qd: npt.NDArray[np.float64],
    sign: npt.NDArray[np.float64],
    tau_load: npt.NDArray[np.float64],
    alpha_c: npt.NDArray[np.float64],
    alpha_cl: npt.NDArray[np.float64],
    alpha_sl: npt.NDArray[np.float64],
    beta_l: npt.NDArray[np.float64],
    alpha_v: npt.NDArray[np.float64],
    beta_v: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """`joint_friction_nm` on its parameters and sgn(qd) (one compiled pass, not 14 calls)."""
    minus_a = -np.abs(qd)
    coulomb = alpha_c + (alpha_cl + alpha_sl * np.exp(minus_a / beta_l)) * np.abs(tau_load)
    viscous = alpha_v * (1.0 - np.exp(minus_a / beta_v))
    return (coulomb + viscous) * sign


@dataclass(frozen=True)
class DriveParams:
    """The joint drives (001 eq 2), each field (nq,).

    Attributes:
        torque_constant_nm_per_a: K_t, motor side.
        gear_ratio: N (motor turns per joint turn).
        rotor_inertia_kg_m2: J_m, motor side.
    """

    torque_constant_nm_per_a: npt.NDArray[np.float64]
    gear_ratio: npt.NDArray[np.float64]
    rotor_inertia_kg_m2: npt.NDArray[np.float64]


def motor_current_a(
    tau_s_nm: npt.NDArray[np.float64], qdd_rad_s2: npt.NDArray[np.float64], d: DriveParams
) -> npt.NDArray[np.float64]:
    """001 eq 2 solved for I: the current that gives output torque tau_s at joint accel qdd.

    With theta = N q (motor angle), tau_s = N (K_t I - J_m theta_dd) gives
    I = (tau_s / N + J_m N qdd) / K_t.
    """
    return _motor_current(
        tau_s_nm, qdd_rad_s2, d.torque_constant_nm_per_a, d.gear_ratio, d.rotor_inertia_kg_m2
    )


@kernel
def _motor_current(
    tau_s: npt.NDArray[np.float64],
    qdd: npt.NDArray[np.float64],
    K_t: npt.NDArray[np.float64],
    n: npt.NDArray[np.float64],
    J_m: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """`motor_current_a` on the drive's arrays."""
    return (tau_s / n + J_m * n * qdd) / K_t


def output_torque_nm(
    current_a: npt.NDArray[np.float64], qdd_rad_s2: npt.NDArray[np.float64], d: DriveParams
) -> npt.NDArray[np.float64]:
    """001 eq 2: tau_s = N (K_t I - J_m N qdd)."""
    return _output_torque(
        current_a, qdd_rad_s2, d.torque_constant_nm_per_a, d.gear_ratio, d.rotor_inertia_kg_m2
    )


@kernel
def _output_torque(
    current: npt.NDArray[np.float64],
    qdd: npt.NDArray[np.float64],
    K_t: npt.NDArray[np.float64],
    n: npt.NDArray[np.float64],
    J_m: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """`output_torque_nm` on the drive's arrays."""
    return n * (K_t * current - J_m * n * qdd)


def _zeros() -> npt.NDArray[np.float64]:
    return np.zeros(0)


@dataclass(frozen=True)
class EstimatorState:
    """The estimator between ticks: the previous velocity and the filtered external torque."""

    qd_prev: npt.NDArray[np.float64] = field(default_factory=_zeros)
    tau_ext_filtered: npt.NDArray[np.float64] = field(default_factory=_zeros)


@dataclass(frozen=True)
class ForceEstimate:
    """One tick's estimate.

    Attributes:
        tau_ext_nm: (nq,) estimated external joint torque (001 eq 1).
        force_world_n: (3,) estimated external force on the tool (eq 8's linear part).
        wrench_world: (6,) the whole (J^T)^# tau_ext.
    """

    tau_ext_nm: npt.NDArray[np.float64]
    force_world_n: npt.NDArray[np.float64]
    wrench_world: npt.NDArray[np.float64]


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """The smoothing factor of a first-order low-pass y += alpha (x - y) at this cut-off."""
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (rc + dt_s)


def estimate_external_force(
    state: EstimatorState,
    dyn: SlaveDynamics,
    current_a: npt.NDArray[np.float64],
    qd_next_rad_s: npt.NDArray[np.float64],
    drive: DriveParams,
    friction: FrictionParams,
    dt_s: float,
    alpha: float,
    sign_eps_rad_s: float = 0.0,
    qd_start_rad_s: npt.NDArray[np.float64] | None = None,
) -> tuple[EstimatorState, ForceEstimate]:
    """001 eq 1-4 and 8 for the tick that started at `dyn`.

    Args:
        state: the previous tick's estimator state.
        dyn: the slave's terms at the tick's start (q, qd, M, C qd + g, J, (J^T)^#).
        current_a: (nq,) the measured motor currents during the tick.
        qd_next_rad_s: (nq,) the measured velocity at the tick's end (its qdd is the difference).
        drive: the identified drive parameters.
        friction: the identified friction model.
        dt_s: the tick.
        alpha: the first-order low-pass factor (`lowpass_alpha`); 1 = no filter.
        sign_eps_rad_s: the friction model's smoothed sgn (see `joint_friction_nm`): with a
            hard sgn a joint creeping at 1e-4 rad/s is charged its full Coulomb friction, which
            came out as a standing 12 N error at the Panda's tool.
        qd_start_rad_s: (nq,) the measured velocity at the tick's start, where it is not
            `dyn.qd` (a robot measures it with noise); it sets qdd and the friction's velocity.

    Returns:
        (new state, estimate).
    """
    qd = dyn.qd if qd_start_rad_s is None else qd_start_rad_s
    tau_f = joint_friction_nm(qd, dyn.gravity, friction, sign_eps_rad_s)  # eq 4, identified
    tau_ext, wrench = _external_wrench(
        qd,
        qd_next_rad_s,
        dt_s,
        dyn.M_upper,
        dyn.nle,
        tau_f,
        current_a,
        drive.torque_constant_nm_per_a,
        drive.gear_ratio,
        drive.rotor_inertia_kg_m2,
        state.tau_ext_filtered,
        alpha,
        dyn.JbarT,
    )
    return EstimatorState(qd_next_rad_s.copy(), tau_ext), ForceEstimate(tau_ext, wrench[:3], wrench)


@kernel
def _external_wrench(
    qd: npt.NDArray[np.float64],
    qd_next: npt.NDArray[np.float64],
    dt: float,
    M_upper: npt.NDArray[np.float64],
    nle: npt.NDArray[np.float64],
    tau_f: npt.NDArray[np.float64],
    current: npt.NDArray[np.float64],
    K_t: npt.NDArray[np.float64],
    n: npt.NDArray[np.float64],
    J_m: npt.NDArray[np.float64],
    previous: npt.NDArray[np.float64],
    alpha: float,
    JbarT: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """001 eq 1-3 and 8 with the friction tau_f: (tau_ext low-passed from `previous` (empty on
    the first tick), (J^T)^# tau_ext), qdd from the two velocities."""
    qdd = (qd_next - qd) / dt
    M = np.triu(M_upper) + np.triu(M_upper, 1).T
    tau_d = M @ qdd + nle  # eq 3
    raw = tau_d + tau_f - _output_torque(current, qdd, K_t, n, J_m)  # eq 1, with eq 2
    tau_ext = raw if previous.shape[0] == 0 else previous + alpha * (raw - previous)
    return tau_ext, JbarT @ tau_ext  # eq 8


@kernel
def _drive_readings(
    tau_s: npt.NDArray[np.float64],
    qd: npt.NDArray[np.float64],
    qd_next: npt.NDArray[np.float64],
    dt: float,
    K_t: npt.NDArray[np.float64],
    n: npt.NDArray[np.float64],
    J_m: npt.NDArray[np.float64],
    noise: npt.NDArray[np.float64],
    current_std_a: float,
    velocity_std_rad_s: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The drives' sensors over a tick: (the currents eq 2 needs for tau_s at the tick's true
    qdd, the end velocity), with `noise` (2 nq,) standard normal (the currents' first) scaled
    by their SDs."""
    nq = qd.shape[0]
    current = _motor_current(tau_s, (qd_next - qd) / dt, K_t, n, J_m)
    return current + current_std_a * noise[:nq], qd_next + velocity_std_rad_s * noise[nq:]


def drive_models(
    config: SensorlessConfig, tau_max_nm: npt.NDArray[np.float64]
) -> tuple[DriveParams, FrictionParams, DriveParams, FrictionParams]:
    """(true drive, true friction, identified drive, identified friction) for a robot whose
    joints have these torque limits (friction scales with the limit; 87 N m is 1)."""
    nq = tau_max_nm.shape[0]
    ones = np.ones(nq)
    scale = np.asarray(tau_max_nm, dtype=float) / 87.0
    drive = DriveParams(
        config.torque_constant_nm_per_a * ones,
        config.gear_ratio * ones,
        config.rotor_inertia_kg_m2 * ones,
    )
    friction = FrictionParams(
        config.alpha_c_nm * scale,
        config.alpha_cl * ones,
        config.alpha_sl * ones,
        config.beta_l_rad_s * ones,
        config.alpha_v_nm * scale,
        config.beta_v_rad_s * ones,
    )
    e = config.friction_error
    identified_friction = friction.scaled(
        {"alpha_c_nm": 1 + e, "alpha_v_nm": 1 + e, "alpha_cl": 1 - e, "alpha_sl": 1 - e}
    )
    identified_drive = replace(
        drive, torque_constant_nm_per_a=drive.torque_constant_nm_per_a * (1 + config.drive_error)
    )
    return drive, friction, identified_drive, identified_friction


def check_sensorless(config: SensorlessConfig) -> None:
    """Names the first unusable setting."""
    for name in (
        "gear_ratio",
        "torque_constant_nm_per_a",
        "beta_l_rad_s",
        "beta_v_rad_s",
        "qdd_cutoff_hz",
        "sign_eps_rad_s",
    ):
        value = getattr(config, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"haptics.sensorless: {name} must be > 0, got {value}")
    for name in (
        "rotor_inertia_kg_m2",
        "alpha_c_nm",
        "alpha_cl",
        "alpha_sl",
        "alpha_v_nm",
        "current_noise_a",
        "velocity_noise_rad_s",
    ):
        value = getattr(config, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"haptics.sensorless: {name} must be >= 0, got {value}")
    if not -1.0 < config.friction_error < 1.0 or not -1.0 < config.drive_error < 1.0:
        raise ValueError("haptics.sensorless: friction_error and drive_error must be in (-1, 1)")


class DriveSimulation:
    """The session's simulated drives and its estimator (holds the noise generator and state).

    Args:
        config: the sensorless section.
        tau_max_nm: (nq,) the robot's torque limits.
        dt_s: the tick.
    """

    def __init__(
        self, config: SensorlessConfig, tau_max_nm: npt.NDArray[np.float64], dt_s: float
    ) -> None:
        check_sensorless(config)
        self.config, self.dt_s = config, dt_s
        self.drive, self.friction, self.id_drive, self.id_friction = drive_models(
            config, tau_max_nm
        )
        self.alpha = lowpass_alpha(config.qdd_cutoff_hz, dt_s)
        self.rng = np.random.default_rng(config.seed)
        self.state = EstimatorState()
        self._tau_s = np.zeros(tau_max_nm.shape[0])
        self._dyn: SlaveDynamics | None = None
        self.friction_nm = np.zeros(tau_max_nm.shape[0])
        self._warm_kernels()

    def _warm_kernels(self) -> None:
        """Runs the drive's kernels once (numba compiles them, or loads them from its disk cache,
        on a first call), so that no tick waits for a compile."""
        zeros, nq = np.zeros_like(self._tau_s), self._tau_s.shape[0]
        joint_friction_nm(zeros, zeros, self.friction, self.config.sign_eps_rad_s)
        d = self.drive
        K_t, n, J_m = d.torque_constant_nm_per_a, d.gear_ratio, d.rotor_inertia_kg_m2
        _drive_readings(zeros, zeros, zeros, self.dt_s, K_t, n, J_m, np.zeros(2 * nq), 0.0, 0.0)
        M, JbarT = np.eye(nq), np.zeros((6, nq))
        _external_wrench(
            zeros, zeros, self.dt_s, M, zeros, zeros, zeros, K_t, n, J_m, zeros, 0.5, JbarT
        )

    def link_torque(
        self, tau_s_nm: npt.NDArray[np.float64], dyn: SlaveDynamics
    ) -> npt.NDArray[np.float64]:
        """What reaches the links of the commanded output torque: less the true friction."""
        self._tau_s, self._dyn = tau_s_nm, dyn
        self.friction_nm = joint_friction_nm(
            dyn.qd, dyn.gravity, self.friction, self.config.sign_eps_rad_s
        )
        return tau_s_nm - self.friction_nm

    def estimate(self, qd_next_rad_s: npt.NDArray[np.float64]) -> ForceEstimate:
        """Measures the tick's currents and velocity (with noise) and estimates the force."""
        dyn = self._dyn
        assert dyn is not None, "link_torque runs first in a tick"
        c, dt, d = self.config, self.dt_s, self.drive
        # One draw for both sensors: the generator fills it in order, the currents' noise
        # first, so the numbers are those of two draws in that order.
        noise = self.rng.standard_normal(2 * qd_next_rad_s.shape[0])
        current, qd_meas = _drive_readings(
            self._tau_s,
            dyn.qd,
            qd_next_rad_s,
            dt,
            d.torque_constant_nm_per_a,
            d.gear_ratio,
            d.rotor_inertia_kg_m2,
            noise,
            c.current_noise_a,
            c.velocity_noise_rad_s,
        )
        # The tick's start velocity is last tick's measurement (the same noise), as on a robot.
        start = self.state.qd_prev if self.state.qd_prev.size else dyn.qd
        self.state, estimate = estimate_external_force(
            self.state,
            dyn,
            current,
            qd_meas,
            self.id_drive,
            self.id_friction,
            dt,
            self.alpha,
            c.sign_eps_rad_s,
            qd_start_rad_s=start,
        )
        return estimate
