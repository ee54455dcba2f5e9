"""What a tick spends inside pybullet and pinocchio: the floor under any loop on this stack.

Every function of the two libraries' modules is wrapped with a timer for one run (the project's
modules call them as `p.name` / `pin.name`, so the wrapped attribute is what they call), and
the run's per-tick time inside them is the *external* cost. The rest of the tick is the
project's own code (its numpy, its compiled kernels, its Python). The reference loop's step
over the project's external cost is the ratio a project loop would reach if its own code took
no time at all: the ceiling on `ratio_vs_reference` on this host.
"""

from __future__ import annotations

import time
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pybullet as p

from teleop.runtime import Steppable

TOP_CALLS = 8  # the costliest calls listed in the result


@dataclass
class CallTally:
    """Nanoseconds and calls per wrapped function, accumulated while `timed_calls` is open."""

    ns: dict[str, int] = field(default_factory=dict)
    calls: dict[str, int] = field(default_factory=dict)

    def total_ns(self) -> int:
        """All wrapped time so far."""
        return sum(self.ns.values())


def _library_functions(module: types.ModuleType) -> dict[str, Callable[..., Any]]:
    """The module's plain functions: pybullet's C builtins, pinocchio's Boost.Python ones
    (classes and constants are left alone, so isinstance checks and enums still work)."""
    out = {}
    for name in dir(module):
        if name.startswith("_"):
            continue
        value = getattr(module, name)
        kind = type(value)
        if kind is types.BuiltinFunctionType or (
            kind.__module__ == "Boost.Python" and kind.__name__ == "function"
        ):
            out[name] = value
    return out


@contextmanager
def timed_calls(
    modules: tuple[types.ModuleType, ...] = (p, pin),
) -> Iterator[CallTally]:
    """Wraps the libraries' functions with timers while open; restores them on exit.

    Args:
        modules: the modules whose functions to time (default pybullet and pinocchio).

    Yields:
        The tally the wrappers add to (keys "pybullet.stepSimulation", ...).
    """
    tally = CallTally()
    saved: list[tuple[types.ModuleType, str, Callable[..., Any]]] = []
    clock = time.perf_counter_ns
    for module in modules:
        prefix = module.__name__.split(".")[0]
        for name, fn in _library_functions(module).items():
            key = f"{prefix}.{name}"

            def timed(*args: Any, _fn: Any = fn, _key: str = key, **kwargs: Any) -> Any:
                t0 = clock()
                try:
                    return _fn(*args, **kwargs)
                finally:
                    tally.ns[_key] = tally.ns.get(_key, 0) + clock() - t0
                    tally.calls[_key] = tally.calls.get(_key, 0) + 1

            saved.append((module, name, fn))
            setattr(module, name, timed)
    try:
        yield tally
    finally:
        for module, name, fn in saved:
            setattr(module, name, fn)


@dataclass(frozen=True)
class FloorRun:
    """One loop's run with the libraries timed."""

    steps: int
    tick_ns: npt.NDArray[np.int64]  # (steps,) the tick's stage total
    external_ns: npt.NDArray[np.int64]  # (steps,) of which inside pybullet / pinocchio
    tally: CallTally


def run_timed(loop: Steppable[Any], steps: int) -> FloorRun:
    """Steps `loop` `steps` times with the libraries' calls timed.

    Args:
        loop: a session or the reference loop (its `stage_ns` sums to the tick's cost).
        steps: ticks to run.

    Returns:
        Per tick: its cost and the part of it spent inside the libraries.
    """
    if steps < 1:
        raise ValueError(f"bench floor: steps must be >= 1, got {steps}")
    tick_ns = np.zeros(steps, dtype=np.int64)
    external_ns = np.zeros(steps, dtype=np.int64)
    dt_s = loop.dt_s
    with timed_calls() as tally:
        for i in range(steps):
            before = tally.total_ns()
            loop.step(dt_s)
            tick_ns[i] = int(loop.stage_ns.sum())
            external_ns[i] = tally.total_ns() - before
    return FloorRun(steps, tick_ns, external_ns, tally)


def _loop_json(run: FloorRun) -> dict[str, Any]:
    """A run's external and own cost per tick (p50, us) and its costliest calls."""
    libraries: dict[str, float] = {}
    for key, ns in run.tally.ns.items():
        lib = key.split(".")[0]
        libraries[lib] = libraries.get(lib, 0.0) + ns
    top = sorted(run.tally.ns.items(), key=lambda kv: -kv[1])[:TOP_CALLS]
    return {
        "tick_us_p50": round(float(np.median(run.tick_ns)) / 1e3, 2),
        "external_us_p50": round(float(np.median(run.external_ns)) / 1e3, 2),
        "own_us_p50": round(float(np.median(run.tick_ns - run.external_ns)) / 1e3, 2),
        "external_us_per_tick_by_library": {
            lib: round(ns / run.steps / 1e3, 2) for lib, ns in sorted(libraries.items())
        },
        "calls_per_tick": round(sum(run.tally.calls.values()) / run.steps, 2),
        "top_calls_us_per_tick": {key: round(ns / run.steps / 1e3, 2) for key, ns in top},
    }


def floor_json(project: FloorRun, reference: FloorRun) -> dict[str, Any]:
    """The floor section of the bench's result.

    Args:
        project: the project's session, timed.
        reference: the plain reference loop on the same task, timed.

    Returns:
        Each loop's external and own cost, and `ratio_ceiling`: the reference's tick over the
        project's external cost (p50s), the ratio the project would reach with its own code free.
    """
    proj, ref = _loop_json(project), _loop_json(reference)
    return {
        "project": proj,
        "reference": ref,
        "ratio_ceiling": round(ref["tick_us_p50"] / max(proj["external_us_p50"], 1e-9), 3),
    }
