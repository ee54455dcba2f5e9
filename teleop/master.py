"""The master side: input sources behind one protocol, and the per-tick master read.

In this version the master is kinematic: the handle is wherever the source puts it, and the
feedback force is recorded on the master state but moves nothing. The device model with mass,
damping and an operator-hand spring (so feedback pushes the handle) replaces this later.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from teleop.config import ScriptConfig


class MasterSource(Protocol):
    """Anything that gives the operator's target at a simulated time."""

    def target_m(self, t_s: float) -> np.ndarray:
        """(3,) operator target in the master frame at `t_s` (may be non-finite: it is checked)."""
        ...


def _min_jerk(s: float) -> float:
    """Minimum-jerk blend: zero velocity and acceleration at both ends."""
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _linear(s: float) -> float:
    return s


_BLENDS: dict[str, Callable[[float], float]] = {"min_jerk": _min_jerk, "linear": _linear}


@dataclass(frozen=True)
class WaypointPath:
    """A path through timed waypoints, blended between them; a `MasterSource`.

    Args:
        times_s: (k,) strictly increasing waypoint times, the first one 0.
        points_m: (k, 3) waypoint positions in the master frame.
        blend: "min_jerk" (scripted motion) or "linear" (sampled input such as a recording).
        loop: repeat the path after its last waypoint instead of holding it.
    """

    times_s: np.ndarray
    points_m: np.ndarray
    blend: str = "min_jerk"
    loop: bool = False
    _blend_fn: Callable[[float], float] = field(init=False, repr=False, compare=False)
    _times: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        times = np.asarray(self.times_s, dtype=float)
        points = np.asarray(self.points_m, dtype=float)
        if times.ndim != 1 or points.shape != (times.shape[0], 3) or times.shape[0] < 2:
            raise ValueError(
                f"waypoint path: need times (k,) and points (k, 3) with k >= 2, got "
                f"{times.shape} and {points.shape}"
            )
        if times[0] != 0.0 or np.any(np.diff(times) <= 0.0):
            raise ValueError("waypoint path: times must start at 0 and strictly increase")
        if self.blend not in _BLENDS:
            raise ValueError(f"waypoint path: unknown blend {self.blend!r}; use {sorted(_BLENDS)}")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "points_m", points)
        object.__setattr__(self, "_blend_fn", _BLENDS[self.blend])
        # bisect on a tuple is ~20x cheaper than np.searchsorted for a handful of waypoints.
        object.__setattr__(self, "_times", tuple(times.tolist()))

    @property
    def duration_s(self) -> float:
        """Time of the last waypoint."""
        return float(self.times_s[-1])

    def target_m(self, t_s: float) -> np.ndarray:
        """(3,) position on the path at `t_s`."""
        times = self._times
        if self.loop:
            t_s = math.fmod(t_s, times[-1])
        if t_s <= 0.0:
            return self.points_m[0].copy()
        if t_s >= times[-1]:
            return self.points_m[-1].copy()
        i = bisect.bisect_right(times, t_s) - 1
        s = self._blend_fn((t_s - times[i]) / (times[i + 1] - times[i]))
        return self.points_m[i] + s * (self.points_m[i + 1] - self.points_m[i])


def press_slide_path(script: ScriptConfig, descent_m: float, loop: bool = False) -> WaypointPath:
    """The standard script: approach, press, slide out and back, retreat to the start.

    Args:
        script: timing, press depth and slide vector.
        descent_m: how far down the master moves to reach the surface (before the press depth).
        loop: repeat the cycle (it starts and ends at the origin, so the loop is seamless).

    Returns:
        The path in the master frame, starting at the origin.
    """
    down = np.array((0.0, 0.0, -(descent_m + script.press_depth_m)))
    slide = down + np.asarray(script.slide_m, dtype=float)
    t_press = script.approach_s
    t_slide = t_press + script.press_s
    t_back = t_slide + script.slide_s
    t_retreat = t_back + script.slide_s
    t_end = t_retreat + script.retreat_s
    return WaypointPath(
        times_s=np.array((0.0, t_press, t_slide, t_back, t_retreat, t_end)),
        points_m=np.array((np.zeros(3), down, down, slide, down, np.zeros(3))),
        loop=loop,
    )


@dataclass(frozen=True)
class MasterState:
    """The master after a read: its last valid target and what it rejected.

    Attributes:
        target_m: (3,) the last valid operator target (held when a bad one arrives).
        rejected_targets: how many non-finite or malformed targets were refused so far.
        feedback_force_n: (3,) the force the device renders (set by the feedback stage).
    """

    target_m: np.ndarray
    rejected_targets: int = 0
    feedback_force_n: np.ndarray = field(default_factory=lambda: np.zeros(3))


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


def apply_feedback(state: MasterState, feedback_force_n: np.ndarray) -> MasterState:
    """Sets the force the device renders (a kinematic master records it; nothing moves)."""
    return MasterState(state.target_m, state.rejected_targets, feedback_force_n)
