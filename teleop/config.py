"""The one frozen `Config`, with a section per package, and the sections owned by `teleop/`."""

from __future__ import annotations

from dataclasses import dataclass, field

from haptics.config import HapticsConfig
from scene.config import RobotConfig, SceneConfig
from teleop.master.device import MasterConfig
from teleop.master.filters import FilterConfig
from teleop.master.mapping import MappingConfig
from teleop.master.sources import ScriptConfig


@dataclass(frozen=True)
class ControllerConfig:
    """Cartesian impedance (seed 002) with null-space damping for redundant arms.

    Args:
        stiffness: K_C diagonal, (N/m x3, N m/rad x3).
        damping: D_C diagonal, (N s/m x3, N m s/rad x3).
        null_damping_nm_s_per_rad: joint damping projected into the null space (Panda only).
        null_stiffness_nm_per_rad: a weak posture spring toward home in the null space, so the
            elbow does not drift over long sessions.
    """

    stiffness: tuple[float, ...] = (3500.0, 3500.0, 3500.0, 100.0, 100.0, 100.0)
    damping: tuple[float, ...] = (100.0, 100.0, 100.0, 18.0, 13.0, 15.0)
    null_damping_nm_s_per_rad: float = 2.0
    null_stiffness_nm_per_rad: float = 5.0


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
class TeleopConfig:
    """Everything `teleop/` owns: script, master device, filter, mapping, controller, runtime."""

    script: ScriptConfig = field(default_factory=ScriptConfig)
    master: MasterConfig = field(default_factory=MasterConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)


@dataclass(frozen=True)
class WebConfig:
    """The browser session's server (read only by `web/`; it lives here as plain data)."""

    host: str = "127.0.0.1"
    port: int = 8080


@dataclass(frozen=True)
class Config:
    """The whole configuration; each component takes only its own section."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    haptics: HapticsConfig = field(default_factory=HapticsConfig)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    web: WebConfig = field(default_factory=WebConfig)
