"""Paper 000's continuous runs on the sweep runner: one Ray task per crossing, the same result as
the serial loop."""

from __future__ import annotations

import json
from typing import Any

import pytest

from teleop.experiments.seed000 import crossing_points, run_continuous, sweep_crossings

# The module-scoped local cluster of paper 002's sweep test (started once here, stopped after).
from tests.test_seed002_sweep import local_ray  # noqa: F401

# A local Ray cluster: on the worker of the other Ray modules, one after another (conftest).
pytestmark = pytest.mark.xdist_group("ray")

# Wall-clock figures a run reports besides its physics: the MPC's solve times and the sweep's.
TIMING_KEYS = ("sweep", "mpc_solve_us", "plots")


def _physics(result: dict[str, Any]) -> str:
    """The result without its timings, as canonical JSON (NaN compares equal to NaN there)."""
    return json.dumps({k: v for k, v in result.items() if k not in TIMING_KEYS}, sort_keys=True)


def test_crossings_are_the_loops_cases_in_its_order() -> None:
    points = crossing_points("panda", ("mpc", "gape"), (5.0, 10.0), 2, 0.03)
    assert [(p["method"], p["f_des_n"], p["seed"]) for p in points] == [
        (m, f, r) for m in ("mpc", "gape") for f in (5.0, 10.0) for r in (0, 1)
    ]
    assert all((p["start_y_m"], p["end_y_m"]) == (-0.03, 0.03) for p in points)
    assert all(isinstance(v, bool | int | float | str) for p in points for v in p.values())


def test_a_bad_backend_is_named() -> None:
    with pytest.raises(ValueError, match="backend 'dask'"):
        run_continuous("panda", ("gape",), (10.0,), runs=1, backend="dask")
    with pytest.raises(ValueError, match="backend 'dask'"):
        sweep_crossings([], backend="dask")


@pytest.mark.slow
def test_ray_and_serial_give_the_same_result(local_ray: int) -> None:  # noqa: F811
    import ray

    # The smallest case: one crossing, one method and force, a 0.2 mm traverse after the 4 s
    # settle (~10 s of simulation on this VM; the fixed settle is the run's, not the runner's).
    case: dict[str, Any] = {
        "robot": "panda",
        "methods": ("gape",),
        "forces_n": (10.0,),
        "runs": 1,
        "span_m": 1e-4,
    }
    seen: list[tuple[int, int]] = []
    on_ray = run_continuous(
        **case, backend="ray", workers=2, progress=lambda d, t: seen.append((d, t))
    )
    assert on_ray["sweep"]["backend"] == "ray" and on_ray["sweep"]["workers"] == local_ray
    assert on_ray["sweep"]["crossings"] == 1 and seen[-1] == (1, 1)
    assert ray.is_initialized()  # the module's cluster was joined, not stopped
    serial = run_continuous(**case, backend="serial")
    assert (serial["sweep"]["backend"], serial["sweep"]["crossings"]) == ("serial", 1)
    # The crossing pressed the block: figures a failed or empty run would not have.
    assert 5.0 < on_ray["max_impact_n"]["gape"] < 30.0
    assert _physics(on_ray) == _physics(serial)
