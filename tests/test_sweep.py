"""The sweep runner: the grid, the cache (a rerun computes nothing), Ray's local cluster."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from teleop.sweep.grid import Point, grid_points, point_key
from teleop.sweep.runner import ResultCache, run_sweep

CALLS: list[Point] = []
TASK = "tests.test_sweep:counting_task"


def counting_task(point: Point) -> dict[str, Any]:
    """Squares x and counts the call (serial backend: runs in this process)."""
    CALLS.append(point)
    x = float(point["x"])
    return {"y": x * x}


def test_grid_is_the_product_with_the_fixed_values() -> None:
    points = grid_points({"a": (1, 2), "b": ("u", "v", "w")}, {"version": 3})
    assert len(points) == 6
    assert points[0] == {"version": 3, "a": 1, "b": "u"}
    assert points[-1] == {"version": 3, "a": 2, "b": "w"}
    with pytest.raises(ValueError, match="no values"):
        grid_points({"a": ()})
    with pytest.raises(ValueError, match="both swept and fixed"):
        grid_points({"a": (1,)}, {"a": 2})


def test_point_key_is_stable_and_names_every_parameter() -> None:
    key = point_key(TASK, {"a": 1.0, "b": "x"})
    assert key == point_key(TASK, {"b": "x", "a": 1.0})  # order does not matter
    assert key != point_key(TASK, {"a": 1.5, "b": "x"})
    assert key != point_key("other:task", {"a": 1.0, "b": "x"})
    with pytest.raises(ValueError, match="not finite"):
        point_key(TASK, {"a": float("nan")})


def test_second_run_computes_nothing(tmp_path: Path) -> None:
    cache = tmp_path / "cache.jsonl"
    points = grid_points({"x": (1.0, 2.0, 3.0)})
    CALLS.clear()
    rows, stats = run_sweep(TASK, points, cache, backend="serial")
    assert [r["y"] for r in rows] == [1.0, 4.0, 9.0] and rows[0]["x"] == 1.0
    assert (stats.computed, stats.cached, len(CALLS)) == (3, 0, 3)
    seen: list[tuple[int, int]] = []
    rows2, stats2 = run_sweep(
        TASK, points, cache, backend="serial", progress=lambda d, t: seen.append((d, t))
    )
    assert rows2 == rows
    assert (stats2.computed, stats2.cached, len(CALLS)) == (0, 3, 3)  # not one more call
    assert seen == [(3, 3)]
    # A grown grid computes only the new point.
    _, stats3 = run_sweep(TASK, grid_points({"x": (1.0, 2.0, 3.0, 4.0)}), cache, backend="serial")
    assert (stats3.computed, stats3.cached, len(CALLS)) == (1, 3, 4)


def test_a_line_cut_short_reruns_only_its_point(tmp_path: Path) -> None:
    cache = tmp_path / "cache.jsonl"
    points = grid_points({"x": (1.0, 2.0)})
    run_sweep(TASK, points, cache, backend="serial")
    lines = cache.read_text().splitlines()
    cache.write_text(lines[0] + "\n" + lines[1][: len(lines[1]) // 2])  # an interrupted write
    assert len(ResultCache(cache).rows) == 1
    CALLS.clear()
    _, stats = run_sweep(TASK, points, cache, backend="serial")
    assert (stats.computed, len(CALLS)) == (1, 1)


def test_bad_input_is_named() -> None:
    with pytest.raises(ValueError, match="backend"):
        run_sweep(TASK, [], backend="dask")
    with pytest.raises(ValueError, match="module:function"):
        run_sweep("no_colon", [], backend="serial")
    with pytest.raises(ValueError, match="no function"):
        run_sweep("teleop.sweep.runner:missing", [], backend="serial")


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # with the other Ray clusters, one after another (conftest)
def test_ray_local_cluster_runs_tasks_and_stops(tmp_path: Path) -> None:
    import ray

    assert not ray.is_initialized()
    cache = tmp_path / "cache.jsonl"
    points = grid_points({"i": (0, 1, 2, 3)})
    rows, stats = run_sweep(
        "teleop.sweep.runner:noop_task", points, cache, backend="ray", workers=1
    )
    assert [r["echo"] for r in rows] == [0, 1, 2, 3]
    assert (stats.backend, stats.workers, stats.computed) == ("ray", 1, 4)
    assert not ray.is_initialized()  # the cluster it started it stopped
    # Everything cached: no cluster is started at all.
    _, again = run_sweep("teleop.sweep.runner:noop_task", points, cache, backend="ray", workers=1)
    assert (again.computed, again.startup_s) == (0, 0.0)
    assert not ray.is_initialized()
