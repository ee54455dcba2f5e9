"""Paper 002's dataset: runs over materials, paths and perturbations, in one Parquet file.

`generate` simulates runs (`seed002_sim.simulate_run`) and returns them in spec order, so a
dataset is the same for a seed whatever the backend and worker count: "ray" runs each run as one
point of the sweep runner (`teleop.sweep.runner`, one Ray task per run, a local cluster or
`address`), "serial" the runner's serial loop, "process" a spawn pool of worker processes (the
library's default: short runs in tests do not pay a Ray cluster's start).
`write_dataset` writes `DIR/seed002.parquet` (one row per recorded sample, the columns of
`COLUMN_DOCS`) and `DIR/dataset.json` (the columns' meanings, the materials' parameters and
sources, the runs). `read_dataset` checks the format version and the columns.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, fields
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from haptics.estimation.surface_columns import REFERENCE_COLUMNS, SIGNAL_COLUMNS
from scene.materials import get_material
from scene.robots import TOOL_RADIUS_M
from teleop.experiments.seed002_sim import (
    ALIKE_MATERIALS,
    MATERIALS,
    PATHS,
    RunSpec,
    hertz_gain,
    hunt_crossley_lambda,
    simulate_run,
    wall_setup,
)
from teleop.sweep.grid import Point
from teleop.sweep.runner import Progress, SweepStats, run_sweep

DATASET_VERSION = 2  # 2: issue 19's measured columns, bias drift, per-run spreads
DEFAULT_MATERIALS: tuple[str, ...] = MATERIALS + ALIKE_MATERIALS
# Per-run variation on by default (issue 19): friction x exp(0.1 N(0,1)) (wear, temperature,
# contamination: +-10 %), Young's modulus x exp(0.2 N(0,1)) (grades, grain, temperature:
# +-20 %), waviness amplitude 20 um x U(0.5, 1.5) (a machined or planed face).
FRICTION_SPREAD = 0.1
STIFFNESS_SPREAD = 0.2
WAVINESS_M = 20e-6
GENERATE_BACKENDS: tuple[str, ...] = ("ray", "serial", "process")
SWEEP_TASK = "teleop.experiments.seed002_dataset:run_point"
DATASET_FILE = "seed002.parquet"
META_FILE = "dataset.json"
META_COLUMNS: tuple[str, ...] = ("run_id", "material", "path", "perturbed")
COLUMNS: tuple[str, ...] = META_COLUMNS + REFERENCE_COLUMNS + SIGNAL_COLUMNS


class DatasetError(ValueError):
    """A dataset directory that is missing, from another version, or lacks columns."""


def _docs() -> dict[str, str]:
    """One line per column: what it is, its frame and unit."""
    docs = {
        "run_id": "index of the run in dataset.json's runs",
        "material": "the wall's material (the label)",
        "path": " | ".join(PATHS),
        "perturbed": "whether f_ext = [50, 50, 50] N acts from t = 4 s",
        "t_s": "simulated time since the run's start, s",
    }
    for a in "xyz":
        docs[f"ref_pos_{a}_m"] = f"desired tool-sphere centre, world {a}, m"
        docs[f"ee_pos_{a}_m"] = f"tool-sphere centre from the measured joints, world {a}, m"
        docs[f"ee_vel_{a}_m_s"] = f"its velocity (J times measured joint rates), world {a}, m/s"
        docs[f"ee_acc_{a}_m_s2"] = (
            f"its acceleration (measured velocity differenced between records), world {a}, m/s^2"
        )
        docs[f"ee_angvel_{a}_rad_s"] = f"tool angular velocity (measured), world {a}, rad/s"
        docs[f"ee_angacc_{a}_rad_s2"] = f"tool angular acceleration (measured), world {a}, rad/s^2"
        docs[f"f_est_{a}_n"] = (
            f"external force on the tool estimated from the measured external joint torque "
            f"(noise and sensor bias; f_ext included), world {a}, N"
        )
    for a in "xyzw":
        docs[f"ee_quat_{a}"] = f"tool orientation quaternion from the measured joints, {a} (world)"
    docs["f_est_normal_n"] = "the estimated force along the wall's normal (toward the robot), N"
    docs["f_est_tangential_n"] = "the estimated force's magnitude along the wall, N"
    docs["ee_speed_tangential_m_s"] = "the measured tool-centre speed along the wall, m/s"
    for name in SIGNAL_COLUMNS:
        if name.startswith("u_wrench_"):
            axis = name.removeprefix("u_wrench_")
            docs[name] = (
                f"direct control command K_C e - D_C v from the measured pose, world frame, {axis}"
            )
    for j in range(1, 8):
        docs[f"tau_measured_{j}_nm"] = (
            f"joint {j} torque as measured (0.05 N m noise, 0.1 N m bias drifting "
            "0.02 N m/sqrt(s)), N m"
        )
        docs[f"tau_cmd_{j}_nm"] = f"joint {j} shaped command of the impedance controller, N m"
        docs[f"q_{j}_rad"] = f"joint {j} position as measured (1e-5 rad noise), rad"
        docs[f"tau_ext_{j}_nm"] = f"joint {j} external torque (contact + perturbation), N m"
    docs |= {
        "friction_force_n": "magnitude of the wall's friction force on the tool, N",
        "normal_force_n": "the wall's normal force (Hertz spring + Hunt-Crossley damping), N",
        "spring_force_n": "the Hertz spring part of the normal force, N",
        "penetration_m": "the sphere's overlap with the wall, m",
        "penetration_vel_m_s": "its rate (> 0 into the wall), m/s",
        "slip_speed_m_s": "tangential speed of the contact point, m/s",
    }
    return {name: docs[name] for name in COLUMNS}


COLUMN_DOCS: dict[str, str] = _docs()


@dataclass(frozen=True)
class DatasetSpec:
    """Which runs a dataset holds: every material x path x perturbation, `repeats` times.

    Args:
        materials, paths: materials (002's six and issue 19's alike pairs by default) and paths.
        perturbations: (False, True) runs both conditions.
        duration_s: each run's simulated time.
        repeats: runs per combination (each with its own noise seed).
        seed: the dataset's seed; run i uses seed * 1000 + i.
        record_every: kept ticks (4: 250 Hz at 1 kHz).
        friction_spread: each run's friction coefficient is the material's times
            exp(spread * N(0, 1)), drawn from the run's seed (0: the handbook value every time).
        stiffness_spread: each run's Young's modulus is the material's times exp(spread N(0, 1)).
        waviness_m: each run's surface waviness amplitude is this times U(0.5, 1.5), its phases
            uniform (0: a flat wall).
    """

    materials: tuple[str, ...] = DEFAULT_MATERIALS
    paths: tuple[str, ...] = PATHS
    perturbations: tuple[bool, ...] = (False, True)
    duration_s: float = 10.0
    repeats: int = 1
    seed: int = 0
    record_every: int = 4
    friction_spread: float = FRICTION_SPREAD
    stiffness_spread: float = STIFFNESS_SPREAD
    waviness_m: float = WAVINESS_M

    def runs(self) -> list[RunSpec]:
        """The runs in a fixed order (material, path, perturbation, repeat)."""
        if self.repeats < 1:
            raise ValueError(f"seed002 dataset: repeats must be >= 1, got {self.repeats}")
        for name in ("friction_spread", "stiffness_spread", "waviness_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"seed002 dataset: {name} must be >= 0, got {value}")
        if not self.materials or not self.paths or not self.perturbations:
            raise ValueError("seed002 dataset: needs at least one material, path and condition")
        specs: list[RunSpec] = []
        for material in self.materials:
            for path in self.paths:
                for perturbed in self.perturbations:
                    for _ in range(self.repeats):
                        seed = self.seed * 1000 + len(specs)
                        draw = np.random.default_rng([seed, 2]).normal()
                        stiff = np.random.default_rng([seed, 3]).normal()
                        wave = np.random.default_rng([seed, 4]).uniform(size=3)
                        specs.append(
                            RunSpec(
                                material,
                                path,
                                perturbed,
                                duration_s=self.duration_s,
                                seed=seed,
                                record_every=self.record_every,
                                friction_scale=float(np.exp(self.friction_spread * draw)),
                                stiffness_scale=float(np.exp(self.stiffness_spread * stiff)),
                                waviness_m=self.waviness_m * float(0.5 + wave[0]),
                                waviness_phase_rad=(
                                    float(2 * np.pi * wave[1]),
                                    float(2 * np.pi * wave[2]),
                                ),
                            )
                        )
        return specs


def spec_point(spec: RunSpec) -> Point:
    """A run as a sweep point (scalars only: the waviness phases split in two)."""
    point: Point = {}
    for f in fields(RunSpec):
        value = getattr(spec, f.name)
        if f.name == "waviness_phase_rad":
            point["waviness_phase_x_rad"], point["waviness_phase_z_rad"] = value
        else:
            point[f.name] = value
    return point


def point_spec(point: Point) -> RunSpec:
    """The run a sweep point stands for (`spec_point`'s inverse)."""
    kw: dict[str, Any] = {k: v for k, v in point.items() if not k.startswith("waviness_phase_")}
    kw["waviness_phase_rad"] = (
        float(point["waviness_phase_x_rad"]),
        float(point["waviness_phase_z_rad"]),
    )
    return RunSpec(**kw)


def run_point(point: Point) -> dict[str, Any]:
    """One run as a sweep task: {"record": its columns} (float64 arrays, not JSON: no cache)."""
    return {"record": simulate_run(point_spec(point))}


def sweep_runs(
    specs: Sequence[RunSpec],
    backend: str = "ray",
    workers: int | None = None,
    address: str | None = None,
    progress: Progress | None = None,
) -> tuple[list[dict[str, npt.NDArray[np.float64]]], SweepStats]:
    """Simulates the runs through the sweep runner, one point (a Ray task) per run.

    Args:
        specs: the runs.
        backend: "ray" or "serial" (the runner's backends).
        workers: the local Ray cluster's CPUs (default: the machine's cores).
        address: a running Ray cluster to join instead.
        progress: called with (runs done, runs in all) as results arrive.

    Returns:
        (each run's record in spec order, what the sweep did). Nothing is cached: a record is
        megabytes of arrays, and a rerun with the same seed gives the same ones.
    """
    points = [spec_point(s) for s in specs]
    rows, stats = run_sweep(
        SWEEP_TASK, points, None, backend, workers or os.cpu_count() or 1, address, progress
    )
    return [r["record"] for r in rows], stats


def generate(
    specs: Sequence[RunSpec],
    workers: int | None = None,
    backend: str = "process",
    address: str | None = None,
    progress: Progress | None = None,
) -> Iterator[dict[str, npt.NDArray[np.float64]]]:
    """Simulates the runs, yielding records in spec order (the same for any backend).

    Args:
        specs: the runs.
        workers: processes or Ray CPUs (default: the machine's cores); with "process", 1 runs
            in this process.
        backend: "ray" or "serial" (the sweep runner: `sweep_runs`, every record held until
            all are done) or "process" (a spawn pool, records streamed).
        address: with "ray", a running cluster to join.
        progress: with "ray" or "serial", called with (runs done, runs in all).

    Yields:
        Each run's record (`simulate_run`'s columns).
    """
    if backend not in GENERATE_BACKENDS:
        raise ValueError(
            f"seed002 dataset: backend {backend!r}; use one of {', '.join(GENERATE_BACKENDS)}"
        )
    if backend != "process":
        yield from sweep_runs(specs, backend, workers, address, progress)[0]
        return
    workers = workers or os.cpu_count() or 1
    if workers <= 1 or len(specs) <= 1:
        setup = wall_setup()
        for spec in specs:
            yield simulate_run(spec, setup)
        return
    # spawn: pybullet and pinocchio state must not be forked from a parent that holds them.
    with ProcessPoolExecutor(min(workers, len(specs)), mp_context=get_context("spawn")) as pool:
        # Each run loads its own setup in its worker (~5-20 ms against the run's seconds), so no
        # per-process global keeps one.
        yield from pool.map(simulate_run, specs)


def _materials_meta(names: Sequence[str], radius_m: float) -> dict[str, Any]:
    """Each material's contact parameters as the simulation uses them, with sources."""
    out = {}
    for name in names:
        m = get_material(name)
        out[name] = {
            "youngs_modulus_pa": m.youngs_modulus_pa,
            "poisson_ratio": m.poisson_ratio,
            "friction_coefficient": m.friction_coefficient,
            "restitution": m.restitution,
            "hertz_gain_n_per_m1_5": hertz_gain(m, radius_m),
            "hunt_crossley_lambda": hunt_crossley_lambda(m, radius_m),
            "source": m.source,
        }
    return out


def write_dataset(
    out_dir: Path,
    spec: DatasetSpec,
    on_run: Callable[[int], None] | None = None,
    workers: int | None = None,
    backend: str = "process",
    address: str | None = None,
) -> dict[str, Any]:
    """Generates the dataset and writes it to `out_dir`.

    Rows are written run by run (a `ParquetWriter`), so memory holds one run at a time.

    Args:
        out_dir: created if missing; existing dataset files in it are replaced.
        spec: the runs.
        on_run: called with the run index as each run lands (a progress bar; with "ray" and
            "serial" as each run's simulation finishes, with "process" as it is written).
        workers: processes or Ray CPUs for the simulation (default: the machine's cores).
        backend: `generate`'s ("ray", "serial" or "process"); the files are the same.
        address: with "ray", a running cluster to join.

    Returns:
        The metadata written to dataset.json.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    runs = spec.runs()
    if backend not in GENERATE_BACKENDS:
        raise ValueError(
            f"seed002 dataset: backend {backend!r}; use one of {', '.join(GENERATE_BACKENDS)}"
        )
    sweep_progress: Progress | None = None
    if on_run is not None and backend != "process":
        hook = on_run

        def sweep_progress(done: int, total: int) -> None:
            """The runner's count as the run index `on_run` takes."""
            if done > 0:
                hook(done - 1)

    out_dir.mkdir(parents=True, exist_ok=True)
    columns: list[tuple[str, pa.DataType]] = [
        ("run_id", pa.int32()),
        ("material", pa.string()),
        ("path", pa.string()),
        ("perturbed", pa.bool_()),
        *((name, pa.float32()) for name in (*REFERENCE_COLUMNS, *SIGNAL_COLUMNS)),
    ]
    schema = pa.schema(columns)
    # Written under a temporary name and renamed: a cut-off run leaves no half dataset.
    tmp = out_dir / (DATASET_FILE + ".partial")
    n_rows = 0
    run_rows = []
    with pq.ParquetWriter(tmp, schema, compression="zstd") as writer:
        records = generate(runs, workers, backend, address, sweep_progress)
        for i, (run, record) in enumerate(zip(runs, records, strict=True)):
            n = len(record["t_s"])
            # Typed: mypy 2 joins the stubs' per-type array classes to `object` otherwise.
            arrays: list[pa.Array[Any]] = [
                pa.array(np.full(n, i, dtype=np.int32)),
                pa.array([run.material] * n, pa.string()),
                pa.array([run.path] * n, pa.string()),
                pa.array(np.full(n, run.perturbed)),
                *(pa.array(record[c].astype(np.float32)) for c in REFERENCE_COLUMNS),
                *(pa.array(record[c].astype(np.float32)) for c in SIGNAL_COLUMNS),
            ]
            writer.write_table(pa.Table.from_arrays(arrays, schema=schema))
            n_rows += n
            run_rows.append({"run_id": i, **asdict(run), "rows": n})
            if on_run is not None and backend == "process":
                on_run(i)
    tmp.replace(out_dir / DATASET_FILE)
    meta = {
        "format": "telehaptics-seed002-dataset",
        "version": DATASET_VERSION,
        "spec": asdict(spec),
        "rows": n_rows,
        "rate_hz": 1.0 / (runs[0].dt_s * spec.record_every),
        "columns": COLUMN_DOCS,
        "materials": _materials_meta(spec.materials, TOOL_RADIUS_M),
        "runs": run_rows,
    }
    (out_dir / META_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def dataset_summary(name: str, out_dir: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """What `telehaptics dataset` reports (its --json object).

    Args:
        name: the dataset's name ("seed002").
        out_dir: where `write_dataset` wrote it.
        meta: what `write_dataset` returned.

    Returns:
        The files, the rows, the runs, the rate and the columns.
    """
    return {
        "dataset": name,
        "path": str(out_dir / DATASET_FILE),
        "metadata": str(out_dir / META_FILE),
        "rows": meta["rows"],
        "runs": len(meta["runs"]),
        "rate_hz": meta["rate_hz"],
        "columns": list(meta["columns"]),
    }


def format_dataset_table(r: dict[str, Any]) -> str:
    """The summary `telehaptics dataset` prints.

    Args:
        r: what `dataset_summary` returned.

    Returns:
        One line of counts, then the files written.
    """
    return (
        f"dataset {r['dataset']}: {r['runs']} runs, {r['rows']} rows at {r['rate_hz']:g} Hz, "
        f"{len(r['columns'])} columns\n  wrote {r['path']}\n  wrote {r['metadata']}"
    )


@dataclass(frozen=True)
class Dataset:
    """A dataset read back: columns as arrays and its metadata."""

    columns: dict[str, npt.NDArray[Any]]  # float64 signals; run_id int32; material, path str
    meta: dict[str, Any]

    @property
    def rate_hz(self) -> float:
        """The samples' rate."""
        return float(self.meta["rate_hz"])


def read_dataset(directory: Path) -> Dataset:
    """Reads a dataset written by `write_dataset`.

    Args:
        directory: holds seed002.parquet and dataset.json.

    Returns:
        The dataset.

    Raises:
        DatasetError: naming what is missing or of another version.
    """
    import pyarrow.parquet as pq

    data_path, meta_path = directory / DATASET_FILE, directory / META_FILE
    for p in (data_path, meta_path):
        if not p.is_file():
            raise DatasetError(
                f"seed002 dataset: no {p.name} in {directory} "
                "(write one with `telehaptics dataset seed002 --out DIR`)"
            )
    meta = json.loads(meta_path.read_text())
    if meta.get("format") != "telehaptics-seed002-dataset" or meta.get("version") != (
        DATASET_VERSION
    ):
        raise DatasetError(
            f"seed002 dataset: {meta_path} is format {meta.get('format')!r} version "
            f"{meta.get('version')!r}; this version reads version {DATASET_VERSION}: regenerate it"
        )
    table = pq.read_table(data_path)
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise DatasetError(f"seed002 dataset: {data_path} lacks columns {missing}")
    columns = {c: table.column(c).to_numpy() for c in COLUMNS}
    return Dataset(columns, meta)
