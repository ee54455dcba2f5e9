"""Master-to-slave mapping: scaling, clutch (indexing), offset, workspace box, speed limits."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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

    anchor_world_m: np.ndarray
    R_world_tool: np.ndarray


@dataclass(frozen=True)
class _Bounds:
    """The config's vectors as arrays, made once per (anchor, config) pair."""

    origin: np.ndarray  # anchor + workspace offset
    lo: list[float]  # plain floats: the per-tick inside test compares scalars
    hi: list[float]


_BOUNDS_CACHE: dict[tuple[int, int], _Bounds] = {}


def _bounds(anchor: FixedMapping, config: MappingConfig) -> _Bounds:
    key = (id(anchor), id(config))
    b = _BOUNDS_CACHE.get(key)
    if b is None:
        half = np.asarray(config.slave_box_half_m, dtype=float)
        b = _Bounds(
            anchor.anchor_world_m + np.asarray(config.workspace_offset_m, dtype=float),
            (anchor.anchor_world_m - half).tolist(),
            (anchor.anchor_world_m + half).tolist(),
        )
        if len(_BOUNDS_CACHE) > 64:  # sessions come and go: keep the cache small
            _BOUNDS_CACHE.clear()
        _BOUNDS_CACHE[key] = b
    return b


@dataclass(frozen=True)
class MappingState:
    """Attributes:
    offset_m: accumulated indexing offset (what clutching has shifted).
    target_m: (3,) the last slave target, None before the first tick.
    velocity_m_s: (3,) its last velocity.
    clutched: whether the clutch was held last tick.
    master_at_clutch_m: the master position when the clutch was pressed.
    clipped: whether the last target was clipped to the slave's box.
    """

    offset_m: np.ndarray
    target_m: np.ndarray | None = None
    velocity_m_s: np.ndarray | None = None
    clutched: bool = False
    master_at_clutch_m: np.ndarray | None = None
    clipped: bool = False


def mapping_init() -> MappingState:
    """A mapping with no indexing offset yet."""
    return MappingState(offset_m=np.zeros(3))


def map_step(
    state: MappingState,
    anchor: FixedMapping,
    config: MappingConfig,
    master_m: np.ndarray,
    clutch: bool,
    dt_s: float,
) -> tuple[MappingState, np.ndarray]:
    """One tick of the mapping: returns (new state, (3,) slave target in the world frame).

    While the clutch is held the slave target stays put; on release the master's motion during
    the hold becomes an offset, so the slave resumes from where it stopped (indexing). The raw
    target is then clipped to the slave's box and rate-limited (speed, then acceleration).
    """
    offset = state.offset_m
    if clutch:
        held_at = state.master_at_clutch_m if state.clutched else master_m
        if state.target_m is not None:
            return MappingState(offset, state.target_m, np.zeros(3), True, held_at), state.target_m
        clutch = False  # nothing to hold yet: the first tick maps normally
    elif state.clutched and state.master_at_clutch_m is not None:
        offset = offset - config.scale * (master_m - state.master_at_clutch_m)
    b = _bounds(anchor, config)
    raw = b.origin + offset + config.scale * master_m
    lo, hi = b.lo, b.hi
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
    return MappingState(offset, target, velocity, False, None, not inside), target


def _limit(v: np.ndarray, max_norm: float) -> np.ndarray:
    """`v` scaled down to `max_norm` (0 = no limit)."""
    if max_norm <= 0:
        return v
    x, y, z = v.tolist()
    n = math.sqrt(x * x + y * y + z * z)
    return v if n <= max_norm else v * (max_norm / n)
