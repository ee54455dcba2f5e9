"""The `telehaptics` command: the composition root. Headless subcommands call into `teleop/`."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from scene.errors import RobotFileError, UnknownRobotError
from scene.robots import ROBOT_NAMES, robot_spec

EXPERIMENTS = (
    "impact",
    "seed001-inclined",
    "seed001-curved",
    "seed000-single-point",
    "seed000-continuous",
    "seed000-palpation",
    "seed002",
)
DATASETS = ("seed002",)

# Bad input of every kind (names, numbers, files) reaches the user as one line, never a trace.
_EXPECTED_ERRORS = (UnknownRobotError, RobotFileError, ValueError, OSError)


def _add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json",
        action="store_true",
        help="print exactly one JSON object on stdout (progress and warnings go to stderr)",
    )


def _add_seed002_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--materials",
        nargs="+",
        default=None,
        metavar="NAME",
        help="seed002: materials (default all six: steel aluminium copper ice brass teflon)",
    )
    parser.add_argument(
        "--paths",
        nargs="+",
        default=None,
        metavar="NAME",
        help="seed002: paths (default all three: triangular rectangular zigzag)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed002: the noise seed (default 0)")
    parser.add_argument(
        "--friction-spread",
        type=float,
        default=0.0,
        metavar="SIGMA",
        help="seed002: vary each run's friction coefficient by exp(SIGMA N(0,1)) (wear, "
        "temperature; default 0, 002's fixed values)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="seed002: simulation processes (default: one per core)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="telehaptics",
        description=(
            "Teleoperation and haptic-rendering workbench: a simulated Franka Panda or Staubli "
            "TX60L slave follows a master device; a 1 kHz loop renders the contact force."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = sub.add_parser(
        "bench",
        help="time the 1 kHz haptic loop headless (free-running, then paced)",
        description=(
            "Runs Session.step with the tool pressing and sliding on the block: (a) free-running "
            "deterministic steps, reporting steps per second and per-stage cost p50/p99; (b) a "
            "real-time run paced to 1 kHz, reporting rate, period error p50/p99/max, the share "
            "of ticks more than 0.5 ms late and the dropped ticks."
        ),
    )
    bench.add_argument(
        "--robot", default="panda", help=f"slave robot: {', '.join(ROBOT_NAMES)} (default panda)"
    )
    bench.add_argument(
        "--steps",
        type=int,
        default=2000,
        help="free-running steps to time (default 2000, i.e. 2 s of pressing and sliding)",
    )
    bench.add_argument(
        "--seconds",
        type=float,
        default=5.0,
        help="length of the paced 1 kHz run in seconds (default 5; 0 skips it)",
    )
    bench.add_argument(
        "--fifo",
        action="store_true",
        help="run the paced loop at SCHED_FIFO priority (needs root or CAP_SYS_NICE; falls "
        "back to normal priority with a warning)",
    )
    bench.add_argument(
        "--ui",
        action="store_true",
        help="instead: start the server and a headless Chromium that drags the master at 20 Hz "
        "for --seconds (default 10): engine period error, graphics rate, drag latency",
    )
    bench.add_argument(
        "--scan",
        action="store_true",
        help="instead: scan the block scene (640 x 480), reconstruct and index it (timed, "
        "median of --repeats), the per-tick query cost, Chamfer/Hausdorff against the true "
        "boxes, and the force error of the scripted press on the scan against the true block",
    )
    bench.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="with --scan: scans to time (default 3)",
    )
    bench.add_argument(
        "--filters",
        action="store_true",
        help="instead: each motion filter on the standard tremor signal (jitter removed, delay, "
        "the rigid-contact force jitter it leaves)",
    )
    _add_json(bench)

    experiment = sub.add_parser(
        "experiment",
        help="reproduce a paper's experiment in simulation (table as JSON, plots as PNG)",
        description="Runs a scripted experiment headless and writes NAME.json and NAME.png.",
    )
    experiment.add_argument(
        "name", help=f"experiment to run: {', '.join(EXPERIMENTS)}", metavar="NAME"
    )
    experiment.add_argument(
        "--robot", default="panda", help=f"slave robot: {', '.join(ROBOT_NAMES)} (default panda)"
    )
    experiment.add_argument(
        "--out",
        default="out/experiments",
        help="folder for the table and plots (default out/experiments; created if missing)",
    )
    experiment.add_argument(
        "--length",
        type=float,
        default=0.06,
        metavar="M",
        help="seed001: how far the reference runs along +x before it returns (default 0.06 m "
        "at 001's 5 mm/s: 29 s simulated)",
    )
    experiment.add_argument(
        "--hold",
        type=float,
        default=20.0,
        metavar="S",
        help="seed000-single-point: how long each material is held at 10 N (default 20 s, 000's)",
    )
    experiment.add_argument(
        "--runs",
        type=int,
        default=4,
        help="seed000-continuous: runs per method and force (default 4, 000's four subjects)",
    )
    experiment.add_argument(
        "--speeds",
        type=float,
        nargs="+",
        default=None,
        metavar="M_PER_S",
        help="impact: approach speeds in m/s (default 0.05 0.1 0.2)",
    )
    experiment.add_argument(
        "--duration",
        type=float,
        default=8.0,
        metavar="S",
        help="seed002: simulated seconds per run (default 8; 36 runs: 6 materials x 3 paths x "
        "with and without the 50 N perturbation)",
    )
    experiment.add_argument(
        "--dataset",
        metavar="DIR",
        help="seed002: train on this dataset (from `telehaptics dataset seed002`) instead of "
        "generating one",
    )
    experiment.add_argument(
        "--feature-sets",
        nargs="+",
        default=["paper", "measured", "contact"],
        metavar="SET",
        help="seed002: feature sets to evaluate, the first one reported at the top level "
        "(paper: all of 002's signals; measured: a real arm's sensors only; contact: forces "
        "and slip only, the live recognizer's)",
    )
    _add_seed002_options(experiment)
    _add_json(experiment)

    dataset = sub.add_parser(
        "dataset",
        help="generate a paper's dataset (Parquet), in parallel over the cores",
        description=(
            "seed002: a Panda under 002's Cartesian impedance presses a steel sphere 5 mm into a "
            "wall and traces triangular, rectangular and zigzag paths over steel, aluminium, "
            "copper, ice, brass and Teflon, with and without a 50 N perturbation from t = 4 s. "
            "Writes DIR/seed002.parquet (one row per sample at 250 Hz) and DIR/dataset.json "
            "(what each column is, the materials' parameters and sources, the runs)."
        ),
    )
    dataset.add_argument("name", help=f"dataset to generate: {', '.join(DATASETS)}", metavar="NAME")
    dataset.add_argument("--out", required=True, metavar="DIR", help="folder (created if missing)")
    dataset.add_argument(
        "--duration",
        type=float,
        default=10.0,
        metavar="S",
        help="simulated seconds per run (default 10)",
    )
    dataset.add_argument(
        "--repeats", type=int, default=1, help="runs per combination, each with its own noise"
    )
    _add_seed002_options(dataset)
    _add_json(dataset)

    soak = sub.add_parser(
        "soak",
        help="run the engine, the UI and a scripted master for N minutes; report leaks and faults",
        description=(
            "Starts the browser stack (engine process, viser server and graphics loop; the scan "
            "worker with --scan-worker) with a scripted master (the standard press-and-slide, "
            "looped, material changes every 30 s) and samples each process's RSS and open files "
            "every minute (a line per minute on stderr). Target: RSS growth under 5 MB after "
            "the warm-up, no file-descriptor growth, no unhandled exception; exit status 1 "
            "when missed."
        ),
    )
    soak.add_argument("--minutes", type=float, default=10.0, help="how long (default 10)")
    soak.add_argument(
        "--robot", default="panda", help=f"slave robot: {', '.join(ROBOT_NAMES)} (default panda)"
    )
    soak.add_argument(
        "--scan-worker",
        action="store_true",
        help="also run the scan worker (each material change is a rescan; its RSS is reported "
        "too and wanders a few MB from scan to scan)",
    )
    _add_json(soak)

    serve = sub.add_parser(
        "serve",
        help="the browser teleop session (viser page; the haptic engine in its own process)",
        description=(
            "Starts the haptic engine process and a viser page. Drag the target gizmo to move the "
            "master; the slave follows; contact and feedback forces show as arrows and plots."
        ),
    )
    serve.add_argument("--robot", default="panda", help=f"slave robot: {', '.join(ROBOT_NAMES)}")
    serve.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default loopback; anything else is reachable "
        "by others, who could then drive the robot)",
    )
    serve.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    serve.add_argument(
        "--script",
        metavar="FILE",
        help="play a scripted session (TOML, see scenarios/) into the page; its settings apply",
    )
    serve.add_argument(
        "--device-master",
        action="store_true",
        help="simulate the master device and the operator's hand (the handle is "
        "pushed off the target by contact) instead of a kinematic master",
    )
    serve.add_argument(
        "--surface-model",
        metavar="FILE",
        help="name the material under the tool live with this classifier (the "
        "surface_model.cbm that `telehaptics experiment seed002` writes)",
    )

    run = sub.add_parser(
        "run",
        help="run a scripted session headless (deterministic), optionally recording it",
        description="Runs a scripted session (TOML; see scenarios/ and the README) headless.",
    )
    run.add_argument("script", help="the script file (.toml)")
    run.add_argument("--record", metavar="FILE", help="record the session to FILE (.mcap)")
    run.add_argument(
        "--surface-model",
        metavar="FILE",
        help="name the material under the tool with this classifier (see serve --surface-model)",
    )
    _add_json(run)

    replay = sub.add_parser(
        "replay",
        help="re-run a recording and compare its forces and joint positions",
        description=(
            "Re-runs a recorded session deterministically and reports the max and RMS deviation "
            "of the contact force, feedback force and joint positions from the recording. Exits "
            "with status 1 when a deviation exceeds the tolerance."
        ),
    )
    replay.add_argument("file", help="the recording (.mcap)")
    replay.add_argument(
        "--tolerance",
        type=float,
        default=1e-9,
        help="largest accepted deviation, in N and rad alike (default 1e-9; 0 = bit for bit)",
    )
    _add_json(replay)
    return parser


def _bench(args: argparse.Namespace) -> dict[str, Any]:
    from teleop.bench.loop import run_bench

    robot_spec(args.robot)  # fail fast with the list of robots
    with _progress("paced 1 kHz", "tick") as progress:
        return run_bench(args.robot, args.steps, args.seconds, args.fifo, progress)


@contextlib.contextmanager
def _progress(desc: str, unit: str) -> Iterator[Callable[[int, int], None]]:
    """A tqdm bar on stderr (hidden when stderr is not a terminal); yields its (done, total)
    hook and closes the bar however the run ends."""
    from tqdm import tqdm

    bar = tqdm(desc=desc, unit=unit, file=sys.stderr, disable=None, leave=False)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        yield progress
    finally:
        bar.close()


def _run_impact(args: argparse.Namespace, out: Path, progress: Callable) -> dict[str, Any]:
    from teleop.experiments.impact import SPEEDS_M_S, run_impact

    speeds = tuple(args.speeds) if args.speeds else SPEEDS_M_S
    return run_impact(args.robot, speeds, out, progress)


def _run_seed001(args: argparse.Namespace, out: Path, progress: Callable) -> dict[str, Any]:
    from teleop.experiments.seed001 import Seed001Case, run_seed001

    case = Seed001Case(args.name.split("-", 1)[1], args.length, robot=args.robot)
    return run_seed001(case, out, progress)


def _run_single_point(args: argparse.Namespace, out: Path, progress: Callable) -> dict[str, Any]:
    from teleop.experiments.seed000 import run_single_point

    return run_single_point(args.robot, hold_s=args.hold, out_dir=out, progress=progress)


def _run_continuous(args: argparse.Namespace, out: Path, progress: Callable) -> dict[str, Any]:
    from teleop.experiments.seed000 import run_continuous

    return run_continuous(args.robot, runs=args.runs, out_dir=out, progress=progress)


def _run_palpation(args: argparse.Namespace, out: Path, progress: Callable) -> dict[str, Any]:
    from teleop.experiments.seed000 import run_palpation

    return run_palpation(args.robot, out_dir=out)


def _seed002_spec(args: argparse.Namespace, **kw: Any) -> Any:
    from teleop.experiments.seed002_dataset import DatasetSpec

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    if args.materials:
        kw["materials"] = tuple(args.materials)
    if args.paths:
        kw["paths"] = tuple(args.paths)
    spec = DatasetSpec(
        duration_s=args.duration, seed=args.seed, friction_spread=args.friction_spread, **kw
    )
    spec.runs()  # checks names and numbers before anything runs or is written
    return spec


def _run_seed002(args: argparse.Namespace, out: Path, progress: Callable) -> dict[str, Any]:
    from teleop.experiments.seed002 import run_seed002

    if args.robot != "panda":
        raise ValueError("seed002 is paper 002's Panda experiment: --robot must be panda")
    return run_seed002(
        out,
        _seed002_spec(args),
        feature_sets=tuple(args.feature_sets),
        dataset_dir=Path(args.dataset) if args.dataset else None,
        progress=progress,
        workers=args.workers,
    )


def _dataset(args: argparse.Namespace) -> dict[str, Any]:
    from teleop.experiments.seed002_dataset import write_dataset

    if args.name not in DATASETS:
        raise ValueError(f"unknown dataset {args.name!r}; available: {', '.join(DATASETS)}")
    spec = _seed002_spec(args, repeats=args.repeats)
    runs = spec.runs()
    out = Path(args.out)
    with _progress(f"dataset {args.name}", "run") as progress:
        meta = write_dataset(out, spec, lambda i: progress(i + 1, len(runs)), args.workers)
    return {
        "dataset": args.name,
        "path": str(out / "seed002.parquet"),
        "metadata": str(out / "dataset.json"),
        "rows": meta["rows"],
        "runs": len(meta["runs"]),
        "rate_hz": meta["rate_hz"],
        "columns": list(meta["columns"]),
    }


def _dataset_table(r: dict[str, Any]) -> str:
    return (
        f"dataset {r['dataset']}: {r['runs']} runs, {r['rows']} rows at {r['rate_hz']:g} Hz, "
        f"{len(r['columns'])} columns\n  wrote {r['path']}\n  wrote {r['metadata']}"
    )


def _seed002_table(r: dict[str, Any]) -> str:
    t = r["tracking_error_cm"]
    lines = [
        f"experiment seed002: {r['dataset']['runs']} runs, {r['dataset']['rows']} samples, "
        f"windows of {r['windows']['length_s']:g} s",
        f"  {'feature set':<12}{'random 70/30':>14}{'held-out paths':>16}{'AUC held-out':>14}",
    ]
    for name, fs in r["feature_sets"].items():
        lines.append(
            f"  {name:<12}{100 * fs['accuracy_random_split']:13.1f}%"
            f"{100 * fs['accuracy_heldout_runs']:15.1f}%{fs['roc_auc_heldout_runs']:14.4f}"
        )
    lines.append(f"  002 reports {100 * r['paper']['accuracy_random_split']:.0f} % (random split)")
    lines.append(f"  per class, held-out paths ({r['feature_set']} features):")
    for c, s in r["per_class"].items():
        lines.append(f"    {c:<10} P {s['precision']:.3f}  R {s['recall']:.3f}  F1 {s['f1']:.3f}")
    lines.append(
        f"  tracking error (largest per axis): nominal {t['nominal']:.2f} cm (002: < 1.5), "
        f"50 N {t['perturbed']:.2f} cm (002: ~3)"
    )
    live = r["live_sessions"]
    lines.append(
        f"  live model in pybullet sessions: {100 * live['accuracy']:.1f} % of "
        f"{live['predictions']} predictions; latency p50 {live['latency_ms']['p50']:.2f} ms, "
        f"p99 {live['latency_ms']['p99']:.2f} ms"
    )
    lines.append(f"  live model: {r['model']}")
    lines += [f"  wrote {p}" for p in r["plots"]]
    return "\n".join(lines)


# Experiment name -> (progress unit, runner(args, output folder, progress hook)).
_EXPERIMENT_RUNNERS: dict[str, tuple[str, Callable]] = {
    "impact": ("case", _run_impact),
    "seed001-inclined": ("tick", _run_seed001),
    "seed001-curved": ("tick", _run_seed001),
    "seed000-single-point": ("material", _run_single_point),
    "seed000-continuous": ("run", _run_continuous),
    "seed000-palpation": ("phase", _run_palpation),
    "seed002": ("step", _run_seed002),
}


def _experiment(args: argparse.Namespace) -> dict[str, Any]:
    if args.name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {args.name!r}; available: {', '.join(EXPERIMENTS)}")
    robot_spec(args.robot)
    unit, runner = _EXPERIMENT_RUNNERS[args.name]
    with _progress(f"experiment {args.name}", unit) as progress:
        return runner(args, Path(args.out) / args.name, progress)


def _experiment_table(result: dict[str, Any]) -> str:
    if result.get("experiment") == "seed002":
        return _seed002_table(result)
    if "force_estimation_rmse_n" in result:
        return _seed001_table(result)
    if result.get("experiment") == "seed000-single-point":
        return _seed000_table(result)
    if result.get("experiment") == "seed000-continuous":
        return _continuous_table(result)
    if result.get("experiment") == "seed000-palpation":
        rows = [f"experiment seed000-palpation: {result['robot']}, {result['press_force_n']:g} N"]
        for ph in result["phases"]:
            rows.append(
                f"  {ph['start_s']:5.1f}-{ph['end_s']:5.1f} s {ph['material']:<20} k sim "
                f"{ph['simulated_stiffness_n_per_m']:7.0f}  est {ph['estimate_n_per_m']:7.0f} N/m"
                f"  ({100 * ph['relative_error']:.1f} %, within 20 % after {ph['settle_s']:.3f} s)"
            )
        rows.append(f"  the estimate follows every change: {result['follows']}")
        rows += [f"  wrote {path}" for path in result["plots"]]
        return "\n".join(rows)
    rows = [
        f"experiment impact: {result['robot']}, force scale {result['force_scale']}",
        f"{'speed':>6} {'ramp':>5} {'lowp':>5} {'pass':>5} {'peak N':>8} {'settle s':>9} "
        f"{'E_inj mJ':>9} {'pen mm':>7}",
    ]
    for c in result["cases"]:
        settle = "-" if c["settle_s"] is None else f"{c['settle_s']:.3f}"
        rows.append(
            f"{c['speed_m_s']:>6} {c['ramp']!s:>5} {c['lowpass']!s:>5} {c['passivity']!s:>5} "
            f"{c['peak_feedback_n']:8.3f} {settle:>9} {1e3 * c['energy_injected_j']:9.3f} "
            f"{c['penetration_mm']:7.4f}"
        )
    files = result.get("files", {})
    rows += [f"wrote {path}" for path in files.values()]
    return "\n".join(rows)


def _seed001_table(r: dict[str, Any]) -> str:
    paper = r["paper"]
    lines = [
        f"experiment {r['experiment']}: {r['robot']}, {r['duration_s']:.0f} s simulated, "
        f"F_d {r['desired_force_n']:g} N",
        f"  {'':<28}{'ours':>9}{'paper':>9}",
        f"  {'force estimation RMSE (N)':<28}{r['force_estimation_rmse_n']:9.3f}"
        f"{paper['force_estimation_rmse_n']:9.3f}",
        f"  {'force control RMSE (N)':<28}{r['force_control_rmse_n']:9.3f}"
        f"{paper['force_control_rmse_n']:9.3f}",
        f"  true force against F_d: RMSE {r['force_control_rmse_true_n']:.3f} N; normal error "
        f"median {r['normal_error_deg']['median']:.2f} deg, p95 {r['normal_error_deg']['p95']:.2f}",
    ]
    lines += [f"  wrote {path}" for path in r.get("files", {}).values()]
    return "\n".join(lines)


def _seed000_table(r: dict[str, Any]) -> str:
    lines = [
        f"experiment seed000-single-point: {r['robot']}, hold {r['hold_s']:g} s at "
        f"{r['desired_force_n']:g} N",
        f"  {'material':<12}{'E (MPa)':>10}{'k est (N/m)':>14}{'+-':>9}{'k sim (N/m)':>13}"
        f"{'err':>7}{'conv s':>8}{'F med N':>9}",
    ]
    for row in r["materials"]:
        sim = row["simulated_stiffness_n_per_m"]
        err = row["relative_error"]
        lines.append(
            f"  {row['material']:<12}{row['youngs_modulus_pa'] / 1e6:>10.3g}"
            f"{row['stiffness_n_per_m']:>14.0f}{row['stiffness_std_n_per_m']:>9.0f}"
            f"{'rigid' if sim is None else f'{sim:.0f}':>13}"
            f"{'-' if err is None else f'{100 * err:.1f}%':>7}{row['converged_s']:>8.2f}"
            f"{row['force_n']['median']:>9.2f}"
        )
    lines.append(f"  ordered by stiffness as by modulus: {r['ordered']}")
    lines += [f"  wrote {path}" for path in r.get("plots", [])]
    return "\n".join(lines)


def _continuous_table(r: dict[str, Any]) -> str:
    paper = {(p["method"], p["material"], p["f_des_n"]): p for p in r["paper_table3"]}
    lines = [
        f"experiment seed000-continuous: {r['robot']}, {r['runs']} runs each, crossing at "
        f"{r['speed_m_s'] * 100:g} cm/s; median +- SD (paper's, S1-S4 average)",
    ]
    for row in r["table3"]:
        ref = paper.get((row["method"], row["material"], row["f_des_n"]))
        theirs = "" if ref is None else f"   ({ref['median_n']:.2f} +- {ref['sd_n']:.2f})"
        lines.append(
            f"  {row['method']:<5} {row['f_des_n']:4.0f} N {row['material']:<11}"
            f"{row['median_n']:7.2f} +- {row['sd_n']:5.2f}{theirs}"
        )
    for key in ("max_fluctuation_n", "max_impact_n", "avg_force_error_n"):
        lines.append(f"  {key}: " + ", ".join(f"{m} {v:.2f}" for m, v in r[key].items()))
    if "max_impact_reduction" in r:
        lines.append(
            f"  MPC against the better baseline: peak force {100 * r['max_impact_reduction']:.0f}"
            f" % lower (paper 50 %), mean force error {100 * r['avg_force_error_reduction']:.0f}"
            " % lower (paper 42 %)"
        )
    lines += [f"  wrote {path}" for path in r.get("plots", [])]
    return "\n".join(lines)


def _run_table(r: dict[str, Any]) -> str:
    lines = [
        f"ran {r['script']!r} on the {r['robot']}: {r['steps']} steps in {r['wall_s']:.2f} s",
        f"  in contact {100 * r['contact_share']:.0f} %, max normal force "
        f"{r['max_normal_force_n']:.2f} N, rejected targets {r['rejected_targets']}",
    ]
    if r["record"]:
        lines.append(f"  recorded to {r['record']}")
    return "\n".join(lines)


def _replay_table(r: dict[str, Any]) -> str:
    lines = [
        f"replay {r['file']}: {r['steps']} steps" + (" (truncated file)" if r["truncated"] else "")
    ]
    for name, d in r["deviation"].items():
        lines.append(f"  {name:<18} max {d['max']:.3e}   rms {d['rms']:.3e}")
    verdict = "OK" if r["ok"] else "DEVIATES"
    lines.append(
        f"  {verdict} (tolerance {r['tolerance']:g}); "
        f"{'same' if r['same_packages'] else 'different'} package versions as recorded"
    )
    return "\n".join(lines)


def _with_recognition(config: Any, model_path: str) -> Any:
    """The config with live surface recognition on (the model checked first)."""
    from haptics.estimation.surface_model import load_model
    from teleop.config import RecognitionConfig

    load_model(model_path)  # a missing or stale model fails here, before anything starts
    recognition = RecognitionConfig(model_path=str(Path(model_path).resolve()))
    return replace(config, teleop=replace(config.teleop, recognition=recognition))


def _serve(args: argparse.Namespace) -> int:
    """Runs the browser session until Ctrl-C."""
    import signal
    import time

    from scene.config import RobotConfig
    from teleop.config import Config, WebConfig
    from teleop.master.device import MasterConfig

    robot_spec(args.robot)
    config = Config(robot=RobotConfig(name=args.robot), web=WebConfig(args.host, args.port))
    script = None
    if args.script:
        from teleop.record.scripted import load_script

        script = load_script(args.script)
        config = replace(script.config, web=WebConfig(args.host, args.port))
    if args.device_master:
        config = replace(config, teleop=replace(config.teleop, master=MasterConfig(kind="device")))
    if args.surface_model:
        config = _with_recognition(config, args.surface_model)
    from web.app import TeleopApp

    app = TeleopApp(config)
    if script is not None:
        from web.app import Playable

        app.play(Playable(script.name, script.master_path, script.events, script.duration_s))
    print(f"telehaptics serve: open http://{args.host}:{args.port} (Ctrl-C stops)", flush=True)
    if app.token is not None:
        print(
            f"telehaptics serve: control token {app.token} (type it into the page's Token field, "
            "then press Take control)",
            flush=True,
        )
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    try:
        while not stop:
            time.sleep(0.2)
            error = app.engine.poll_error()
            if error:
                print(f"telehaptics serve: the haptic engine failed:\n{error}", file=sys.stderr)
                return 1
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `telehaptics` console script.

    Returns:
        The process exit code: 0 on success, 2 for bad input (the error names what is wrong).
    """
    args = _parser().parse_args(argv)
    out = sys.stdout
    if getattr(args, "json", False):
        # Libraries print (viser's connection log, for one): with --json, stdout carries exactly
        # one JSON object, so everything else goes to stderr while the command runs.
        sys.stdout = sys.stderr
    try:
        return _main(args, out)
    finally:
        sys.stdout = out


def _main(args: argparse.Namespace, out: Any) -> int:
    """Runs the parsed command; results go to `out`."""
    if args.command == "serve":
        try:
            return _serve(args)
        except _EXPECTED_ERRORS as err:
            print(f"telehaptics serve: error: {err}", file=sys.stderr)
            return 2
    try:
        if args.command == "bench" and args.ui:
            from web.bench_ui import run_ui_bench, ui_table

            robot_spec(args.robot)
            result, table = run_ui_bench(args.robot, args.seconds, fifo=True), ui_table
        elif args.command == "bench" and args.scan:
            from teleop.bench.scan import run_scan_bench, scan_table

            robot_spec(args.robot)
            with _progress("scan bench", "part") as progress:
                result = run_scan_bench(args.robot, args.repeats, args.steps * 2, progress)
            table = scan_table
        elif args.command == "bench" and args.filters:
            from teleop.bench.filters import filter_table, run_filter_bench

            robot_spec(args.robot)
            result, table = run_filter_bench(args.robot), filter_table
        elif args.command == "bench":
            from teleop.bench.loop import bench_table

            result, table = _bench(args), bench_table
        elif args.command == "experiment":
            result, table = _experiment(args), _experiment_table
        elif args.command == "soak":
            from web.soak import run_soak, soak_table

            robot_spec(args.robot)
            result = run_soak(args.minutes, args.robot, scan_worker=args.scan_worker)
            table = soak_table
        elif args.command == "dataset":
            result, table = _dataset(args), _dataset_table
        elif args.command == "run":
            from teleop.record.scripted import load_script, run_script

            script = load_script(args.script)
            if args.surface_model:
                script = replace(
                    script, config=_with_recognition(script.config, args.surface_model)
                )
            result = run_script(script, Path(args.record) if args.record else None)
            table = _run_table
        else:
            from teleop.record.scripted import replay_file

            if not args.tolerance >= 0:
                raise ValueError(f"replay: --tolerance must be >= 0, got {args.tolerance}")
            result, table = replay_file(args.file, args.tolerance), _replay_table
        print(json.dumps(result) if args.json else table(result), file=out)
        if args.command in ("replay", "soak") and not result["ok"]:
            return 1
    except _EXPECTED_ERRORS as err:
        if args.json:
            print(json.dumps({"error": str(err), "type": type(err).__name__}), file=out)
        else:
            print(f"telehaptics {args.command}: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
