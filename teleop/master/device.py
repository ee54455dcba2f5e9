"""The virtual master device (Omega.3-like) and the operator's hand that holds it.

The operator's hand is a spring-damper pulling the handle toward the operator's target; the
handle has mass and damping; the feedback force pushes it back. So a contact pushes the handle
off the target ("the master hand pops up", 003) and S(t) visibly softens that. A `kinematic`
master skips the dynamics: the handle is the target (an ideal position source, for scripts that
must track a path exactly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from scene.frozen import fast_init

MASTER_KINDS = ("kinematic", "device")


@dataclass(frozen=True)
class MasterConfig:
    """The master device and the operator's hand.

    Args:
        kind: "kinematic" (the handle follows the target exactly) or "device".
        handle_mass_kg: effective mass of the handle (Omega.3: ~0.2 kg).
        device_damping_n_s_per_m: the device's own viscous damping.
        arm_stiffness_n_per_m: the operator's arm stiffness (relaxed grip: 200-500 N/m).
        arm_damping_n_s_per_m: the operator's arm damping.
        workspace_half_m: half extents of the device's workspace box (Omega.3: ~160 x 110 mm).
        stream_delay_s: latency of upsampling a 20 Hz browser stream to 1 kHz (the fixed
            delay, and the adaptive one's until the stream's gaps are known).
        stream_delay: "adaptive" (the delay follows the measured inter-arrival times) or
            "fixed" (always `stream_delay_s`).
    """

    kind: str = "kinematic"
    handle_mass_kg: float = 0.2
    device_damping_n_s_per_m: float = 2.0
    arm_stiffness_n_per_m: float = 300.0
    arm_damping_n_s_per_m: float = 8.0
    workspace_half_m: tuple[float, float, float] = (0.08, 0.055, 0.055)
    stream_delay_s: float = 0.05
    stream_delay: str = "adaptive"

    def __post_init__(self) -> None:
        if self.kind not in MASTER_KINDS:
            raise ValueError(f"master: kind={self.kind!r}; use one of {', '.join(MASTER_KINDS)}")
        if self.stream_delay not in ("adaptive", "fixed"):
            raise ValueError(f"master: stream_delay={self.stream_delay!r}; use adaptive or fixed")
        for name in ("handle_mass_kg", "arm_stiffness_n_per_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"master: {name} must be > 0, got {value}")
        for name in ("device_damping_n_s_per_m", "arm_damping_n_s_per_m", "stream_delay_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"master: {name} must be >= 0, got {value}")
        if len(self.workspace_half_m) != 3 or min(self.workspace_half_m) <= 0:
            raise ValueError(
                f"master: workspace_half_m needs 3 values > 0, got {self.workspace_half_m}"
            )


@fast_init
@dataclass(frozen=True)
class DeviceState:
    """The handle: position and velocity in the master frame (origin at the workspace centre)."""

    position_m: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    velocity_m_s: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))


def device_step(
    state: DeviceState,
    config: MasterConfig,
    target_m: npt.NDArray[np.float64],
    target_velocity_m_s: npt.NDArray[np.float64],
    feedback_force_n: npt.NDArray[np.float64],
    dt_s: float,
) -> DeviceState:
    """Integrates the handle one tick (semi-implicit Euler), kept inside the workspace box.

    m a = k_arm (x_target - x) + b_arm (v_target - v) - b_dev v + F_feedback. At the workspace
    wall the handle stops: the position is clamped and the outward velocity zeroed.
    """
    if config.kind == "kinematic":
        clamped = _clamp_box(target_m, config.workspace_half_m)
        return DeviceState(clamped, target_velocity_m_s)
    x, v = state.position_m, state.velocity_m_s
    force = (
        config.arm_stiffness_n_per_m * (target_m - x)
        + config.arm_damping_n_s_per_m * (target_velocity_m_s - v)
        - config.device_damping_n_s_per_m * v
        + feedback_force_n
    )
    v_new = v + (dt_s / config.handle_mass_kg) * force
    x_new = x + dt_s * v_new
    clamped = _clamp_box(x_new, config.workspace_half_m)
    if clamped is not x_new:
        v_new = np.where(clamped != x_new, 0.0, v_new)
    return DeviceState(clamped, v_new)


def _clamp_box(
    x: npt.NDArray[np.float64], half: tuple[float, float, float]
) -> npt.NDArray[np.float64]:
    """`x` itself when inside the box (no copy), else the nearest point of the box."""
    hx, hy, hz = half
    px, py, pz = x.tolist()
    if -hx <= px <= hx and -hy <= py <= hy and -hz <= pz <= hz:
        return x
    # np.clip on floats, without its ~5 us of argument conversion (the handle rests on the
    # box's wall in a press).
    return np.array((_clip(px, -hx, hx), _clip(py, -hy, hy), _clip(pz, -hz, hz)), dtype=float)


def _clip(v: float, lo: float, hi: float) -> float:
    """np.clip's rule for one float, tie and NaN included: NaN stays, else max then min, each
    taking the bound unless `v` is strictly inside it."""
    if v != v:
        return v
    v = v if v > lo else lo
    return v if v < hi else hi


@fast_init
@dataclass(frozen=True)
class MasterState:
    """The master after a read: its last valid target and what it rejected.

    Attributes:
        target_m: (3,) the last valid operator target (held when a bad one arrives).
        rejected_targets: how many non-finite or malformed targets were refused so far.
        feedback_force_n: (3,) the force the device renders (set by the feedback stage).
    """

    target_m: npt.NDArray[np.float64]
    rejected_targets: int = 0
    feedback_force_n: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))


def read_master(state: MasterState, raw_target_m: object) -> MasterState:
    """Accepts a finite (3,) target, or holds the last valid one and counts the rejection."""
    try:
        target = np.asarray(raw_target_m, dtype=float)
    except (TypeError, ValueError):
        target = None
    # x . x is finite iff every component is finite and |x| < 1e154 m: one cheap check.
    if target is None or target.shape != (3,) or not math.isfinite(float(target @ target)):
        return MasterState(state.target_m, state.rejected_targets + 1, state.feedback_force_n)
    return MasterState(target, state.rejected_targets, state.feedback_force_n)


def apply_feedback(state: MasterState, feedback_force_n: npt.NDArray[np.float64]) -> MasterState:
    """Sets the force the device renders on its next tick."""
    return MasterState(state.target_m, state.rejected_targets, feedback_force_n)
