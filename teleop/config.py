"""The one frozen `Config`, with a section per package, and the sections owned by `teleop/`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from haptics.config import HapticsConfig
from haptics.flexible_joint import FlexibleJointConfig
from scene.config import RobotConfig, SceneConfig
from teleop.master.device import MasterConfig
from teleop.master.filters import FilterConfig
from teleop.master.mapping import MappingConfig
from teleop.master.sources import ScriptConfig
from teleop.network.channel import NetworkConfig
from teleop.network.schemes import SchemeConfig

# The choices of HybridForceConfig's named settings: validation, the CLI and the page read these.
FORCE_SOURCES: tuple[str, ...] = ("estimated", "sensor")
FORCE_LAWS: tuple[str, ...] = ("impedance", "mpc", "gape", "cfe")


@dataclass(frozen=True)
class HybridForceConfig:
    """001 Table I, and what this implementation adds (marked "ours").

    Args:
        period_s: T, the outer loop's period (4 ms).
        stiffness_n_per_m, damping_n_s_per_m, inertia_kg: K_x, D_x, B_x of the impedance model.
        integral_gain: eta (0.13).
        desired_force_n: F_d (50 N).
        speed_m_s: v, the reference's speed in the experiments (5 mm/s).
        orientation_gain: k_p (0.01).
        history: positions in the profile regression (100).
        integral_limit_n: ours: the integral term is clamped (no windup before contact).
        max_amendment_m: ours: |e| is clamped.
        min_normal_force_n: ours: below this the normal is not re-estimated (kept).
        normal_smoothing: ours: each period the normal moves this share of the way to eq 37's
            (impacts and slip make eq 37 jump; x_d = x_r + e s_n would jump by |e| with it).
        max_amendment_speed_m_s: ours: |de/dt| is limited (the approach to the surface: without
            it e reaches -F_d/K = -5 cm within 0.1 s and the tool hits the surface at 0.3 m/s).
        soft_force_rate_n_s: ours (0 = off): on a material softer than this allows, the speed
            bound rises to the speed at which the named material's Hertz tangent at F_d gives this
            force rate, up to `max_soft_amendment_speed_m_s` (a bound on speed alone holds a tool
            sinking into a sponge back as hard as one on wood). The force laws' (cfe, gape, mpc)
            only, and the MPC's in this loop, not the engine's asynchronous one.
        max_soft_amendment_speed_m_s: ours: the raised bound's ceiling.
        joint_bandwidth_hz, joint_damping_ratio: ours: the inner joint position loop.
        joint_min_inertia_kg_m2: ours: the loop's gains use M + this on the diagonal, so the
            light wrist is not left soft (with M alone the contact's torque about the wrist tilted
            the tool 26 deg off the normal).
        ik_damping: ours: damped least squares in the inverse kinematics.
        force_source: "estimated" (the sensorless estimate; needs haptics.sensorless.enabled) or
            "sensor" (the simulation's contact force, as an F/T sensor would give it).
        adjust_orientation: turn the tool toward the predicted normal (eq 38-42).
        predict_profile: correct the reference height by the profile (eq 27-33).
        force_law: how the normal amendment is found, one of `FORCE_LAWS`: "impedance"
            (001 eq 22-23), "mpc" (000 eq 15-16), "gape" or "cfe" (000's baselines); see
            teleop/control/force_laws.py.
        gape_time_constant_s: the GaPE baseline's force time constant.
        cfe_time_constant_s: the CFE baseline's (its Hertz-depth force loop's).

    Raises:
        ValueError: `force_source` or `force_law` is not one of its choices (the message names
            them); the numbers are checked by `teleop.control.hybrid.check_hybrid`.
    """

    period_s: float = 0.004
    stiffness_n_per_m: float = 1000.0
    damping_n_s_per_m: float = 20.0
    inertia_kg: float = 1.0
    integral_gain: float = 0.13
    desired_force_n: float = 50.0
    speed_m_s: float = 0.005
    orientation_gain: float = 0.01
    history: int = 100
    integral_limit_n: float = 100.0
    max_amendment_m: float = 0.05
    min_normal_force_n: float = 5.0
    normal_smoothing: float = 0.05
    max_amendment_speed_m_s: float = 0.02
    soft_force_rate_n_s: float = 0.0
    max_soft_amendment_speed_m_s: float = 0.1
    joint_bandwidth_hz: float = 15.0
    joint_damping_ratio: float = 1.0
    joint_min_inertia_kg_m2: float = 0.0
    ik_damping: float = 1e-3
    force_source: str = "estimated"
    adjust_orientation: bool = True
    predict_profile: bool = True
    force_law: str = "impedance"
    gape_time_constant_s: float = 0.05
    cfe_time_constant_s: float = 0.05

    def __post_init__(self) -> None:
        _check_choice("hybrid force: force_source", self.force_source, FORCE_SOURCES)
        _check_choice("hybrid force: force_law", self.force_law, FORCE_LAWS)


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    """Raises ValueError naming `name`, the bad `value` and the valid `choices`."""
    if value not in choices:
        raise ValueError(f"{name}={value!r}; use one of {', '.join(choices)}")


# ControllerConfig.mode's choices: validation, the engine's snapshot and the page read these.
CONTROLLER_MODES: tuple[str, ...] = ("impedance", "hybrid_force")


@dataclass(frozen=True)
class ControllerConfig:
    """Cartesian impedance (seed 002) with null-space damping for redundant arms.

    Args:
        stiffness: K_C diagonal, (N/m x3, N m/rad x3).
        damping: D_C diagonal, (N s/m x3, N m s/rad x3).
        null_damping_nm_s_per_rad: joint damping projected into the null space (Panda only).
        null_stiffness_nm_per_rad: a weak posture spring toward home in the null space, so the
            elbow does not drift over long sessions.
        mode: one of `CONTROLLER_MODES`: "impedance" (the operator's target, Cartesian
            impedance) or "hybrid_force" (001's normal-force controller: the target gives the
            tangential motion, the controller holds `hybrid.desired_force_n` along the predicted
            normal).
        hybrid: the hybrid controller's parameters (001 Table I).

    Raises:
        ValueError: `mode` is not one of `CONTROLLER_MODES` (the message names them).
    """

    stiffness: tuple[float, ...] = (3500.0, 3500.0, 3500.0, 100.0, 100.0, 100.0)
    damping: tuple[float, ...] = (100.0, 100.0, 100.0, 18.0, 13.0, 15.0)
    null_damping_nm_s_per_rad: float = 2.0
    null_stiffness_nm_per_rad: float = 5.0
    mode: str = "impedance"
    hybrid: HybridForceConfig = field(default_factory=HybridForceConfig)

    def __post_init__(self) -> None:
        _check_choice("controller: mode", self.mode, CONTROLLER_MODES)


@dataclass(frozen=True)
class RuntimeConfig:
    """Real-time pacing.

    Args:
        period_s: the physics period (1 kHz).
        spin_s: how long before a deadline the runner stops sleeping and spins; the kernel's
            sleep overshoots by 50-100 us on this VM.
        late_threshold_s: a tick starting later than this after its deadline counts as late.
    """

    period_s: float = 1e-3
    spin_s: float = 2e-4
    late_threshold_s: float = 5e-4


@dataclass(frozen=True)
class SafetyConfig:
    """Faults and the slave's safety limits (see teleop/safety.py).

    Args:
        stall_threshold_s: a gap between two ticks' starts longer than this is a fault (a host
            pause); teleop/control/faults.py says what each tier of fault does.
        hold_gap_s: a fault this long or longer holds the slave (the feedback fades out); a
            shorter one is a late tick (the feedback dips, the slave catches up at the
            mapping's speed limit). The engine's watchdog (200 ms) by default.
        resume_distance_m: after a hold the slave follows again once the master is back
            within this distance of where it was when the fault struck (master frame).
        reanchor_after_s: a hold the master has not resumed after this much time is released
            like a clutch (the master re-anchored where it is); 0: never.
        max_contact_force_n: the slave's largest static contact force (ISO/TS 15066's
            collaborative limits are of this order): the impedance target is kept from asking
            more, backing off along the contact normal.
        joint_margin_rad: a virtual spring-damper pushes a joint back once it is this close
            to its URDF limit.
        joint_wall_stiffness_nm_per_rad, joint_wall_damping_nm_s_per_rad: that spring-damper.
        velocity_damping_nm_s_per_rad: damping on the part of a joint speed over its URDF
            limit.
    """

    stall_threshold_s: float = 0.02
    hold_gap_s: float = 0.2
    resume_distance_m: float = 0.005
    reanchor_after_s: float = 3.0
    max_contact_force_n: float = 50.0
    joint_margin_rad: float = 0.05
    joint_wall_stiffness_nm_per_rad: float = 200.0
    joint_wall_damping_nm_s_per_rad: float = 5.0
    velocity_damping_nm_s_per_rad: float = 5.0

    def __post_init__(self) -> None:
        for name in (
            "stall_threshold_s",
            "hold_gap_s",
            "resume_distance_m",
            "max_contact_force_n",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"teleop.safety: {name} must be > 0, got {value}")
        for name in (
            "reanchor_after_s",
            "joint_margin_rad",
            "joint_wall_stiffness_nm_per_rad",
            "joint_wall_damping_nm_s_per_rad",
            "velocity_damping_nm_s_per_rad",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"teleop.safety: {name} must be >= 0, got {value}")


@dataclass(frozen=True)
class RecognitionConfig:
    """Live surface recognition in sessions (002's classifier; see teleop/recognition.py).

    Args:
        model_path: a model from `telehaptics experiment seed002` (its surface_model.cbm);
            empty: off.
        period_s: a prediction every this much simulated time.
    """

    model_path: str = ""
    period_s: float = 0.1


# The channel settings a disabled network ignores (TeleopConfig refuses them), at their defaults.
_NETWORK_EFFECTS: dict[str, object] = {
    "delay_ms": 0.0,
    "jitter_ms": 0.0,
    "loss": 0.0,
    "reorder": False,
}


@dataclass(frozen=True)
class TeleopConfig:
    """Everything `teleop/` owns: script, master device, filter, mapping, controller, runtime."""

    script: ScriptConfig = field(default_factory=ScriptConfig)
    master: MasterConfig = field(default_factory=MasterConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    recognition: RecognitionConfig = field(default_factory=RecognitionConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    # The slave's joints as motor-spring-link with 003 eq 16's correction (off: rigid joints).
    flexible_joint: FlexibleJointConfig = field(default_factory=FlexibleJointConfig)
    # The channel between the master and the slave side (issue 22; off: wired directly) and the
    # bilateral scheme over it ("pf": today's position forward / force back).
    network: NetworkConfig = field(default_factory=NetworkConfig)
    bilateral: SchemeConfig = field(default_factory=SchemeConfig)

    def __post_init__(self) -> None:
        # A disabled channel delivers every packet at once: a delay, jitter, loss or reordering
        # set without `enabled` would be silently ignored, so it is refused instead of implied
        # (`enabled` stays the one switch a recording's config holds).
        net = self.network
        if not net.enabled:
            for name, default in _NETWORK_EFFECTS.items():
                value = getattr(net, name)
                if value != default:
                    raise ValueError(
                        f"teleop.network.{name}={value!r} has no effect while "
                        f"teleop.network.enabled is false: set teleop.network.enabled = true "
                        f"(or leave {name} at {default!r})"
                    )


@dataclass(frozen=True)
class WebConfig:
    """The browser session's server (read only by `web/`; it lives here as plain data)."""

    host: str = "127.0.0.1"
    port: int = 8080
    # The robot's meshes on the page: "light" (collision meshes, no shadows: a page drawn without
    # a GPU), "full" (visual meshes), "auto" (light when the browser reports software WebGL).
    visuals: str = "auto"


@dataclass(frozen=True)
class Config:
    """The whole configuration; each component takes only its own section."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    haptics: HapticsConfig = field(default_factory=HapticsConfig)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    web: WebConfig = field(default_factory=WebConfig)
