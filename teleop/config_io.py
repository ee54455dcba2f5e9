"""`Config` to and from plain data (JSON, TOML), with errors that name the bad key."""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Sequence
from typing import Any

from teleop.config import Config


def config_to_dict(config: Any) -> dict[str, Any]:
    """Nested dict of a config dataclass (JSON and TOML write its tuples as lists)."""
    return dataclasses.asdict(config)


def config_from_dict(data: dict[str, Any], cls: type = Config, where: str = "config") -> Any:
    """Builds `cls` from a nested dict; unknown keys and wrong types raise, naming the key path.

    Missing keys take the defaults, so an older file still loads when a field is added.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a table of settings, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown setting(s) {', '.join(unknown)}")
    values = {}
    for name, raw in data.items():
        values[name] = _coerce(raw, hints[name], f"{where}.{name}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from err


def _coerce(raw: Any, hint: Any, where: str) -> Any:
    """Converts `raw` to the annotated type, or raises naming `where`."""
    if dataclasses.is_dataclass(hint):
        return config_from_dict(raw, typing.cast(type, hint), where)  # a hint is a class here
    origin = typing.get_origin(hint)
    if origin in (types.UnionType, typing.Union):
        args: list[Any] | tuple[Any, ...] = [
            a for a in typing.get_args(hint) if a is not type(None)
        ]
        if raw is None:
            return None
        return _coerce(raw, args[0], where)
    if origin is tuple:
        if not isinstance(raw, list | tuple):
            raise ValueError(f"{where}: expected a list, got {raw!r}")
        args = typing.get_args(hint)
        item = args[0]
        fixed_length = len(args) != 2 or args[1] is not Ellipsis
        if fixed_length and len(raw) != len(args):
            raise ValueError(f"{where}: expected {len(args)} values, got {len(raw)}")
        return tuple(_coerce(x, item, f"{where}[{i}]") for i, x in enumerate(raw))
    if hint is bool:
        if not isinstance(raw, bool):
            raise ValueError(f"{where}: expected true or false, got {raw!r}")
        return raw
    if hint is int:
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ValueError(f"{where}: expected an integer, got {raw!r}")
        return raw
    if hint is float:
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ValueError(f"{where}: expected a number, got {raw!r}")
        if not math.isfinite(raw):
            raise ValueError(f"{where}: expected a finite number, got {raw!r}")
        return float(raw)
    if hint is str:
        if not isinstance(raw, str):
            raise ValueError(f"{where}: expected text, got {raw!r}")
        return raw
    return raw


def apply_overrides(config: Config, overrides: dict[str, Any], where: str = "settings") -> Config:
    """Returns `config` with dotted-path overrides applied ("haptics.ramp_t0_s" = 0.05)."""
    if not isinstance(overrides, dict):
        raise ValueError(f"{where}: expected a table of settings, got {type(overrides).__name__}")
    data = config_to_dict(config)
    for dotted, value in overrides.items():
        if not isinstance(dotted, str):
            raise ValueError(f"{where}: a setting's name must be text, got {dotted!r}")
        node = data
        parts = dotted.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise ValueError(f"{where}: unknown setting {dotted!r}")
            node = node[part]
        if parts[-1] not in node or isinstance(node[parts[-1]], dict):
            raise ValueError(f"{where}: unknown setting {dotted!r}")
        node[parts[-1]] = value
    return config_from_dict(data, Config, where)


def parse_settings(pairs: Sequence[str], where: str = "--set") -> dict[str, Any]:
    """Command-line settings, each "dotted.key=VALUE" with VALUE a TOML value (0, 2e-4, true,
    "text", [1, 2]; a bare word is taken as text), as `apply_overrides` takes them.

    Raises:
        ValueError: a pair without "=" or with an empty key, naming it.
    """
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(
                f"{where}: expected KEY=VALUE (e.g. teleop.runtime.spin_s=0), got {pair!r}"
            )
        try:
            out[key] = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = text.strip()  # a bare word: text
    return out
