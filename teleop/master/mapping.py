"""Master-to-slave mapping: scaling, clutch (indexing), offset, workspace box, speed limits."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from scene.frozen import fast_init


@dataclass(frozen=True)
class MappingConfig:
    """How the master's handle maps to the slave's tool target.

    Args:
        scale: master-to-slave position scale.
        workspace_offset_m: added to the slave target (shifts the slave's workspace).
        slave_box_half_m: the slave target stays within this box around the tool's home pose.
        max_speed_m_s: the slave target's speed limit (0 = none).
        max_accel_m_s2: the slave target's acceleration limit (0 = none, the default: a limit
            a overshoots a stop from speed v by v^2 / (2 a)).
    """

    scale: float = 1.0
    workspace_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    slave_box_half_m: tuple[float, float, float] = (0.25, 0.25, 0.25)
    max_speed_m_s: float = 1.0
    max_accel_m_s2: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"mapping: scale must be > 0, got {self.scale}")
        if min(self.slave_box_half_m) <= 0:
            raise ValueError(f"mapping: slave_box_half_m must be > 0, got {self.slave_box_half_m}")
        if self.max_speed_m_s < 0 or self.max_accel_m_s2 < 0:
            raise ValueError("mapping: max_speed_m_s and max_accel_m_s2 must be >= 0")


@dataclass(frozen=True)
class FixedMapping:
    """Where the mapping is anchored: the tool's home pose.

    Attributes:
        anchor_world_m: (3,) slave tool position for the master at its origin.
        R_world_tool: (3, 3) the tool orientation the slave holds.
    """

    anchor_world_m: npt.NDArray[np.float64]
    R_world_tool: npt.NDArray[np.float64]


@dataclass(frozen=True)
class MappingBounds:
    """The workspace box of one (anchor, config) pair, as plain floats for the per-tick test.

    Made once per session by `mapping_bounds` and carried in `MappingState`; it holds the anchor
    and the config it was made from, so `map_step` can tell by identity (never by `id()`, which
    Python reuses for freed objects) whether it still applies.

    Attributes:
        anchor: the anchor it was made from.
        config: the mapping config it was made from.
        origin_world_m: (3,) anchor + workspace offset.
        lo_world_m, hi_world_m: the slave box's corners (anchor -/+ the box's half sizes).
    """

    anchor: FixedMapping
    config: MappingConfig
    origin_world_m: npt.NDArray[np.float64]
    lo_world_m: tuple[float, float, float]
    hi_world_m: tuple[float, float, float]


def mapping_bounds(anchor: FixedMapping, config: MappingConfig) -> MappingBounds:
    """The workspace box of `anchor` under `config`.

    Args:
        anchor: where the mapping is anchored.
        config: the mapping's settings (workspace offset, box half sizes).

    Returns:
        The bounds, for `mapping_init` or to carry in a `MappingState`.
    """
    half = np.asarray(config.slave_box_half_m, dtype=float)
    lo = anchor.anchor_world_m - half
    hi = anchor.anchor_world_m + half
    return MappingBounds(
        anchor,
        config,
        anchor.anchor_world_m + np.asarray(config.workspace_offset_m, dtype=float),
        (float(lo[0]), float(lo[1]), float(lo[2])),
        (float(hi[0]), float(hi[1]), float(hi[2])),
    )


@fast_init
@dataclass(frozen=True)
class MappingState:
    """Attributes:
    offset_m: accumulated indexing offset (what clutching has shifted).
    target_m: (3,) the last slave target, None before the first tick.
    velocity_m_s: (3,) its last velocity.
    clutched: whether the clutch was held last tick.
    master_at_clutch_m: the master position when the clutch was pressed.
    clipped: whether the last target was clipped to the slave's box.
    bounds: the workspace box, made once (by `mapping_init`, or by the first `map_step`) and
        carried from tick to tick.
    """

    offset_m: npt.NDArray[np.float64]
    target_m: npt.NDArray[np.float64] | None = None
    velocity_m_s: npt.NDArray[np.float64] | None = None
    clutched: bool = False
    master_at_clutch_m: npt.NDArray[np.float64] | None = None
    clipped: bool = False
    bounds: MappingBounds | None = None


def mapping_init(
    anchor: FixedMapping | None = None, config: MappingConfig | None = None
) -> MappingState:
    """A mapping with no indexing offset yet.

    Args:
        anchor, config: when both are given, the workspace box is made now; otherwise the first
            `map_step` makes it (once: the state carries it on).

    Returns:
        The initial state.
    """
    bounds = None if anchor is None or config is None else mapping_bounds(anchor, config)
    return MappingState(offset_m=np.zeros(3), bounds=bounds)


def map_step(
    state: MappingState,
    anchor: FixedMapping,
    config: MappingConfig,
    master_m: npt.NDArray[np.float64],
    clutch: bool,
    dt_s: float,
) -> tuple[MappingState, npt.NDArray[np.float64]]:
    """One tick of the mapping: returns (new state, (3,) slave target in the world frame).

    While the clutch is held the slave target stays put; on release the master's motion during
    the hold becomes an offset, so the slave resumes from where it stopped (indexing). The raw
    target is then clipped to the slave's box and rate-limited (speed, then acceleration).
    The box is the state's `bounds` when they were made for this `anchor` and `config` (the
    same objects), else it is made here and carried in the new state.
    """
    offset = state.offset_m
    b = state.bounds
    if b is None or b.anchor is not anchor or b.config is not config:
        b = mapping_bounds(anchor, config)
    if clutch:
        held_at = state.master_at_clutch_m if state.clutched else master_m
        if state.target_m is not None:
            held = MappingState(offset, state.target_m, np.zeros(3), True, held_at, False, b)
            return held, state.target_m
        clutch = False  # nothing to hold yet: the first tick maps normally
    elif state.clutched and state.master_at_clutch_m is not None:
        offset = offset - config.scale * (master_m - state.master_at_clutch_m)
    raw = b.origin_world_m + offset + config.scale * master_m
    lo, hi = b.lo_world_m, b.hi_world_m
    x, y, z = raw.tolist()
    inside = lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]
    target = raw if inside else np.clip(raw, lo, hi)
    velocity = np.zeros(3)
    if state.target_m is not None:
        velocity = (target - state.target_m) / dt_s
        velocity = _limit(velocity, config.max_speed_m_s)
        if state.velocity_m_s is not None and config.max_accel_m_s2 > 0:
            dv = _limit(velocity - state.velocity_m_s, config.max_accel_m_s2 * dt_s)
            velocity = state.velocity_m_s + dv
        target = state.target_m + velocity * dt_s
    return MappingState(offset, target, velocity, False, None, not inside, b), target


def _limit(v: npt.NDArray[np.float64], max_norm: float) -> npt.NDArray[np.float64]:
    """`v` scaled down to `max_norm` (0 = no limit)."""
    if max_norm <= 0:
        return v
    x, y, z = v.tolist()
    n = math.sqrt(x * x + y * y + z * z)
    return v if n <= max_norm else v * (max_norm / n)
