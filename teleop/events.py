"""Commands to a running session: the UI, a script or a replay records intent; the tick applies it.

Each event is a small frozen dataclass with a `kind`; `EVENT_KINDS` maps the kind to its class
(the scripted-session format and the recordings use the same names and fields).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass(frozen=True)
class Clutch:
    """Hold (engaged=True) or release the clutch (indexing)."""

    engaged: bool
    kind: str = "clutch"


@dataclass(frozen=True)
class Hold:
    """A safe hold (input lost, a fault): the slave holds its pose and the feedback fades out
    within `FADE_S`; releasing it resumes like a clutch release, so nothing jumps."""

    engaged: bool
    kind: str = "hold"


@dataclass(frozen=True)
class SetMaterial:
    """Change the material of a scene object."""

    object: str
    material: str
    kind: str = "material"


@dataclass(frozen=True)
class SetFriction:
    """Change one object's Coulomb coefficient (its material otherwise stays)."""

    object: str
    mu: float
    kind: str = "friction"


@dataclass(frozen=True)
class AddObstacle:
    """An obstacle appears: a box of `material`, centre and size in metres (world frame)."""

    name: str
    center_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    material: str = "steel"
    kind: str = "obstacle"


@dataclass(frozen=True)
class MoveObject:
    """An object moves: its centre goes to `center_m` (world frame, metres)."""

    object: str
    center_m: tuple[float, float, float]
    kind: str = "move"


@dataclass(frozen=True)
class Stall:
    """A fault: the loop's clock jumped by `gap_s` (a host pause) past the stall threshold.

    The slave holds its pose and the feedback fades out (as for `Hold`); it follows again once
    the master is back within `teleop.safety.resume_distance_m` of where it was at the fault.
    """

    gap_s: float
    kind: str = "stall"


Event = Clutch | Hold | SetMaterial | SetFriction | AddObstacle | MoveObject | Stall
EVENT_KINDS: dict[str, type] = {
    "clutch": Clutch,
    "hold": Hold,
    "stall": Stall,
    "material": SetMaterial,
    "friction": SetFriction,
    "obstacle": AddObstacle,
    "move": MoveObject,
}


def event_to_dict(event: Event) -> dict[str, Any]:
    """A JSON-ready dict of the event (lists for tuples)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(event).items()}


def event_from_dict(data: dict[str, Any]) -> Event:
    """Builds an event from its dict, naming an unknown kind or field."""
    if not isinstance(data, dict):
        raise ValueError(f"event: expected a dict with a 'kind', got {type(data).__name__}")
    kind = data.get("kind")
    cls = EVENT_KINDS.get(kind)  # type: ignore[arg-type]
    if cls is None:
        raise ValueError(f"event: unknown kind {kind!r}; use one of {', '.join(EVENT_KINDS)}")
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"event {kind!r}: unknown field(s) {', '.join(sorted(unknown))}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k != "kind"}
    try:
        return cls(**values)
    except TypeError as err:
        raise ValueError(f"event {kind!r}: {err}") from err
