"""Paper 002's dataset on the sweep runner: one Ray task per run, the same arrays as serial."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from teleop.experiments.seed002_dataset import (
    DatasetSpec,
    generate,
    point_spec,
    spec_point,
    sweep_runs,
)
from teleop.sweep.runner import ray_cluster

# Local Ray clusters: these modules run on one pytest-xdist worker, one after another (conftest).
pytestmark = pytest.mark.xdist_group("ray")

# Two runs of 0.1 s (25 records each): the perturbation off and on, the spreads' draws on.
SPEC = DatasetSpec(materials=("steel",), paths=("zigzag",), duration_s=0.1, seed=5)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[int]:
    """One local Ray cluster of 2 CPUs for the module (its start costs seconds), stopped after."""
    import ray

    assert not ray.is_initialized()
    with ray_cluster(2) as cpus:
        yield cpus
    assert not ray.is_initialized()  # stopped cleanly


def test_a_run_survives_the_trip_through_a_sweep_point() -> None:
    runs = SPEC.runs()
    assert len(runs) == 2 and runs[0].waviness_phase_rad != (0.0, 0.0)
    for run in runs:
        point = spec_point(run)
        assert all(isinstance(v, bool | int | float | str) for v in point.values())
        assert point_spec(point) == run


@pytest.mark.slow
def test_ray_and_serial_give_identical_arrays(local_ray: int) -> None:
    import ray

    runs = SPEC.runs()
    seen: list[tuple[int, int]] = []
    on_ray, stats = sweep_runs(runs, "ray", 2, progress=lambda d, t: seen.append((d, t)))
    assert (stats.backend, stats.computed, stats.workers) == ("ray", 2, local_ray)
    assert seen[-1] == (2, 2)
    assert ray.is_initialized()  # the module's cluster was joined, not stopped
    serial = list(generate(runs, workers=1, backend="serial"))
    legacy = list(generate(runs, workers=1, backend="process"))  # simulate_run in this process
    assert len(on_ray) == len(serial) == len(legacy) == 2
    for a, b, c in zip(on_ray, serial, legacy, strict=True):
        assert list(a) == list(b) == list(c)
        assert len(a["t_s"]) == 25
        for name in a:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
            np.testing.assert_array_equal(a[name], c[name], err_msg=name)
    # The records are the runs' own, in spec order: the unperturbed and perturbed runs' noise
    # differs, and another seed changes it.
    assert not np.array_equal(on_ray[0]["tau_measured_1_nm"], on_ray[1]["tau_measured_1_nm"])
    other, _ = sweep_runs(replace(SPEC, seed=6).runs()[:1], "ray", 2)
    assert not np.array_equal(other[0]["tau_measured_1_nm"], on_ray[0]["tau_measured_1_nm"])


def test_a_bad_backend_is_named() -> None:
    with pytest.raises(ValueError, match="backend 'dask'"):
        list(generate(SPEC.runs(), backend="dask"))
