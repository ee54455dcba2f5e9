"""`scene.frozen.fast_init`: the same frozen dataclass, built without a setattr call per field."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import pytest

from haptics.dynamics import SlaveDynamics
from haptics.renderer import RendererState, RenderOutput
from scene.contact import ContactRecord
from scene.frozen import fast_init
from teleop.master.mapping import MappingState
from teleop.session import StepSnapshot


@dataclass(frozen=True)
class _Plain:
    a: int
    b: float = 2.5
    c: list[int] = field(default_factory=list)
    total: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "total", self.a + self.b)


@fast_init
@dataclass(frozen=True)
class _Fast:
    a: int
    b: float = 2.5
    c: list[int] = field(default_factory=list)
    total: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "total", self.a + self.b)


def _values(obj: object) -> tuple[object, ...]:
    return tuple(getattr(obj, f.name) for f in dataclasses.fields(obj))  # type: ignore[arg-type]


def test_it_builds_what_the_dataclass_builds() -> None:
    for args, kwargs in (((1,), {}), ((1, 4.0), {}), ((1,), {"c": [3]}), ((), {"a": 2, "b": 1.0})):
        assert _values(_Fast(*args, **kwargs)) == _values(_Plain(*args, **kwargs))
    assert _Fast(1).total == 3.5  # __post_init__ ran
    assert _Fast(1).c is not _Fast(1).c  # a fresh default per instance
    assert _Fast(1, 2.0) == _Fast(1, 2.0) and hash(_Fast(1, 2.0, ())) == hash(_Fast(1, 2.0, ()))
    assert dataclasses.replace(_Fast(1), b=5.0).total == 6.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        _Fast(1).a = 2  # type: ignore[misc]
    with pytest.raises(TypeError):
        _Fast()  # type: ignore[call-arg]


@pytest.mark.parametrize(
    "cls", [StepSnapshot, SlaveDynamics, ContactRecord, RenderOutput, RendererState, MappingState]
)
def test_the_loops_states_take_the_fast_init(cls: type) -> None:
    """The tick's states and snapshots: no `object.__setattr__` call per field in __init__
    (the standard frozen __init__ makes one; if the decorator became a no-op, this fails)."""
    assert "__setattr__" not in cls.__init__.__code__.co_names
    assert "__setattr__" in _Plain.__init__.__code__.co_names


def test_it_refuses_what_it_cannot_build() -> None:
    @dataclass
    class Mutable:
        a: int

    @dataclass(frozen=True, slots=True)
    class Slotted:
        a: int

    @dataclass(frozen=True)
    class KwOnly:
        a: int = field(kw_only=True)

    for cls in (Mutable, Slotted, KwOnly):
        with pytest.raises(TypeError, match="fast_init"):
            fast_init(cls)
