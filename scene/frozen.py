"""`fast_init`: a frozen dataclass whose `__init__` costs a third of the standard one.

A frozen dataclass's generated `__init__` sets each field through `object.__setattr__`, a
call per field (~0.15 us here); the haptic loop builds some fifteen such states and snapshots a
tick, ~115 fields. The instance dictionary takes the same values directly, and everything else
(`__setattr__` refusing writes, `__eq__`, `__hash__`, `__repr__`, `replace`) is the dataclass's
own, untouched. Only plain frozen dataclasses are accepted: no slots, no keyword-only fields,
no `init=False` fields, no `InitVar`s (the decorator says so rather than guessing).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")

_MISSING = object()  # a default_factory field left out by the caller


def fast_init(cls: type[T]) -> type[T]:
    """Gives the frozen dataclass `cls` an `__init__` that fills `__dict__` directly.

    Args:
        cls: a class already decorated with `@dataclass(frozen=True)`.

    Returns:
        The same class, its `__init__` replaced (same parameters, defaults and `__post_init__`).

    Raises:
        TypeError: `cls` is not a plain frozen dataclass (see the module docstring).
    """
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"fast_init: {cls.__name__} is not a frozen dataclass")
    if "__slots__" in cls.__dict__:
        raise TypeError(f"fast_init: {cls.__name__} has slots (no instance __dict__ to fill)")
    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    bad = [f.name for f in fields if not f.init or f.kw_only]
    if bad or any(isinstance(v, dataclasses.InitVar) for v in cls.__annotations__.values()):
        raise TypeError(f"fast_init: {cls.__name__} has init=False, kw_only or InitVar fields")
    env: dict[str, Any] = {"_MISSING": _MISSING}
    args, body = ["self"], ["    d = self.__dict__"]
    for f in fields:
        if f.default is not dataclasses.MISSING:
            env[f"_default_{f.name}"] = f.default
            args.append(f"{f.name}=_default_{f.name}")
        elif f.default_factory is not dataclasses.MISSING:
            env[f"_factory_{f.name}"] = f.default_factory
            args.append(f"{f.name}=_MISSING")
            body.append(f"    if {f.name} is _MISSING: {f.name} = _factory_{f.name}()")
        else:
            args.append(f.name)
        body.append(f"    d[{f.name!r}] = {f.name}")
    if hasattr(cls, "__post_init__"):
        body.append("    self.__post_init__()")
    source = f"def __init__({', '.join(args)}):\n" + "\n".join(body) + "\n"
    exec(source, env)  # the same technique dataclasses itself uses to make __init__
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init  # type: ignore[method-assign]
    return cls
