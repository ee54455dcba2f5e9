"""The `telehaptics` command, the composition root: it parses the command line and dispatches.

Each experiment module owns its runner and its result table (`format_table` and the like), the
record and bench modules theirs; here each command, experiment and dataset is one registry entry
that maps the options onto them.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from scene.errors import RobotFileError, UnknownRobotError
from scene.robots import ROBOT_NAMES, robot_spec

# Bad input of every kind (names, numbers, files) reaches the user as one line, never a trace.
_EXPECTED_ERRORS = (UnknownRobotError, RobotFileError, ValueError, OSError)
# `bench --session`: the keys of teleop.bench.loop.SESSION_PRESETS (not imported here: the
# parser must not load the simulation; a test keeps the two equal).
BENCH_SESSIONS: tuple[str, ...] = ("default", "full")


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
        help="seed002: materials (default 002's six, steel aluminium copper ice brass teflon, and "
        "issue 19's alike pairs oak fir acetal nylon)",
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
        default=0.1,
        metavar="SIGMA",
        help="seed002: vary each run's friction coefficient by exp(SIGMA N(0,1)) (wear, "
        "temperature; default 0.1; 0: 002's fixed values)",
    )
    parser.add_argument(
        "--stiffness-spread",
        type=float,
        default=0.2,
        metavar="SIGMA",
        help="seed002: vary each run's Young's modulus by exp(SIGMA N(0,1)) (default 0.2)",
    )
    parser.add_argument(
        "--waviness-um",
        type=float,
        default=20.0,
        metavar="UM",
        help="seed002: each run's surface waviness amplitude, UM x U(0.5, 1.5) over a 20 mm "
        "wavelength (default 20; 0: a flat wall)",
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
            "deterministic steps, reporting steps per second and per-stage cost p50/p99, "
            "alternating in rounds with a plain reference loop on the same task (pybullet's "
            "Jacobian and mass matrix, a numpy impedance law) and reporting the ratio of the two "
            "speeds; (b) a real-time run paced to --rate (1 kHz), reporting rate, period error "
            "p50/p99/max, the share of late ticks (0.5 ms, or half the period above 1 kHz) and "
            "the dropped ticks."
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
        help="length of the paced run in seconds (default 5; 0 skips it)",
    )
    bench.add_argument(
        "--session",
        choices=BENCH_SESSIONS,
        default="default",
        help="which controllers run: default (Cartesian impedance) or full (every paper's "
        "controller: 001's sensorless drives and hybrid force controller on the estimated "
        "force, 000's MPC force law with its stiffness EKF; headless, the MPC solves in the "
        "tick every 4 ms and the result also reports the ticks without a solve; with --ui "
        "the engine runs it in a worker process off the tick)",
    )
    bench.add_argument(
        "--rate",
        type=float,
        default=1000.0,
        metavar="HZ",
        help="loop rate: the physics step and the paced period are 1/HZ (default 1000; "
        "> 0 and <= 10000)",
    )
    _add_set(bench, 'the benched session (loop bench and --ui; the result lists them as "set")')
    bench.add_argument(
        "--fifo",
        action="store_true",
        help="run the paced loop at SCHED_FIFO priority (needs root or CAP_SYS_NICE; falls "
        "back to normal priority with a warning)",
    )
    bench.add_argument(
        "--ui",
        action="store_true",
        help="instead: start the server and a headless Chromium that drags the master (mouse "
        "moves at 60 Hz) for --seconds (default 10): engine period error, graphics rate, the "
        "page's frame rate, drag latency and samples a second",
    )
    _add_visuals(bench, " (with --ui)")
    bench.add_argument(
        "--foxglove",
        action="store_true",
        help="with --ui: also publish the session live to Foxglove (its WebSocket server on a "
        "free loopback port), to see that the engine's rate does not change with it on",
    )
    bench.add_argument(
        "--stream-delay",
        choices=("adaptive", "fixed"),
        default="adaptive",
        help="with --ui: the engine's input upsampler (teleop.master.stream_delay): adaptive "
        "(the delay follows the drags' measured gaps) or fixed (stream_delay_s, 50 ms)",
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
        "--ramp-s",
        type=float,
        default=None,
        metavar="S",
        help="seed000-palpation: how long each change of the muscle takes (default 0.2 s, "
        "PALPATION_RAMP_S; 0: an instant switch at constant depth, as before issue 18)",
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
        help="seed002: simulated seconds per run (default 8; 60 runs: 10 materials x 3 paths x "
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
    experiment.add_argument(
        "--quick",
        action="store_true",
        help="zwidth: the small grid CI runs (16 points); delay: 16 cases",
    )
    experiment.add_argument(
        "--pipeline",
        action="store_true",
        help="zwidth: also the full loop's map (a real Session with the device master pressing "
        "wood, steel, foam, silica gel and sponge at 1, 2 and 4 kHz, b 0.5/2/5, passivity "
        "controller off and on: 90 points; with --quick 4)",
    )
    experiment.add_argument(
        "--backend",
        choices=("ray", "serial"),
        default="ray",
        help="zwidth, delay, seed000-continuous: run the sweep's points (seed000-continuous: each "
        "method, force and run's crossing) as Ray tasks (default) or in a serial loop; "
        "seed000-continuous's result is the same either way",
    )
    experiment.add_argument(
        "--address",
        default=None,
        help="zwidth, delay, seed000-continuous: join this Ray cluster (e.g. auto, "
        "ray://HOST:10001) instead of starting a local one of --workers CPUs (default 2; "
        "seed000-continuous: one per core)",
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
    dataset.add_argument(
        "--backend",
        choices=("ray", "serial", "process"),
        default="ray",
        help="seed002: each run one Ray task of the sweep runner (default), the runner's serial "
        "loop, or a pool of --workers processes; the files are the same for a seed",
    )
    dataset.add_argument(
        "--address",
        default=None,
        help="with --backend ray: join this Ray cluster (e.g. auto, ray://HOST:10001) instead of "
        "starting a local one of --workers CPUs",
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
    _add_visuals(serve)
    _add_set(serve, "the session (after --script's)")
    _add_foxglove(serve)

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
    _add_foxglove(run, " (the run then keeps to real time, so that it can be watched)")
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


def _add_foxglove(parser: argparse.ArgumentParser, more: str = "") -> None:
    """--foxglove [PORT]: publish the session live to Foxglove."""
    parser.add_argument(
        "--foxglove",
        nargs="?",
        type=int,
        const=8765,
        default=None,
        metavar="PORT",
        help="also publish the session live over the Foxglove WebSocket protocol on loopback "
        "(default port 8765; open ws://127.0.0.1:PORT in Foxglove)" + more,
    )


Progress = Callable[[int, int], None]
Result = dict[str, Any]
Table = Callable[[Result], str]


@dataclass(frozen=True)
class _Lazy:
    """`module.name`, imported at its first call (the experiments' imports are heavy:
    `telehaptics serve` and `--help` must not pay for them)."""

    module: str
    name: str

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        """Calls the function."""
        return getattr(importlib.import_module(self.module), self.name)(*args, **kwargs)


@contextlib.contextmanager
def _progress(desc: str, unit: str) -> Iterator[Progress]:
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


# -- experiments: each module owns its runner and its table; these map the options onto them ----


def _run_impact(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment impact`."""
    from teleop.experiments.impact import SPEEDS_M_S, run_impact

    speeds = tuple(args.speeds) if args.speeds else SPEEDS_M_S
    return run_impact(args.robot, speeds, out, progress)


def _run_spectrum(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment spectrum` (003 Fig 8)."""
    from teleop.experiments.spectrum import run_spectrum

    return run_spectrum(args.robot, out, progress)


def _run_seed001(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment seed001-inclined` and `seed001-curved` (the surface is the name's tail)."""
    from teleop.experiments.seed001 import Seed001Case, run_seed001

    case = Seed001Case(args.name.split("-", 1)[1], args.length, robot=args.robot)
    return run_seed001(case, out, progress)


def _run_single_point(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment seed000-single-point`."""
    from teleop.experiments.seed000 import run_single_point

    return run_single_point(args.robot, hold_s=args.hold, out_dir=out, progress=progress)


def _run_continuous(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment seed000-continuous`."""
    from teleop.experiments.seed000 import run_continuous

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    return run_continuous(
        args.robot,
        runs=args.runs,
        out_dir=out,
        progress=progress,
        backend=args.backend,
        workers=args.workers,
        address=args.address,
    )


def _run_palpation(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment seed000-palpation` (no progress: one continuous run)."""
    from teleop.experiments.seed000 import PALPATION_RAMP_S, run_palpation

    ramp_s = PALPATION_RAMP_S if args.ramp_s is None else args.ramp_s
    return run_palpation(args.robot, out_dir=out, ramp_s=ramp_s)


def _seed002_spec(args: argparse.Namespace, **kw: Any) -> Any:
    """The seed002 dataset's `DatasetSpec` from the options, checked before anything runs."""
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
        duration_s=args.duration,
        seed=args.seed,
        friction_spread=args.friction_spread,
        stiffness_spread=args.stiffness_spread,
        waviness_m=args.waviness_um / 1e6,
        **kw,
    )
    spec.runs()  # checks names and numbers before anything runs or is written
    return spec


def _run_seed002(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment seed002` (paper 002's Panda only)."""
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


def _run_zwidth(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment zwidth` (the 1-DoF master device; --robot does not apply)."""
    from teleop.experiments.zwidth import run_zwidth

    workers = 2 if args.workers is None else args.workers
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    return run_zwidth(
        out, args.quick, args.backend, workers, args.address, progress, pipeline=args.pipeline
    )


def _run_delay(args: argparse.Namespace, out: Path, progress: Progress) -> Result:
    """`experiment delay` (the 1-DoF teleoperator over a network; --robot does not apply)."""
    from teleop.experiments.delay import run_delay

    workers = 2 if args.workers is None else args.workers
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    return run_delay(out, args.quick, args.backend, workers, args.address, progress)


@dataclass(frozen=True)
class _Experiment:
    """One `telehaptics experiment NAME`.

    Attributes:
        unit: the progress bar's unit.
        run: (options, output folder, progress hook) -> the result (the --json object).
        table: the result -> the table printed without --json (the experiment module's own).
    """

    unit: str
    run: Callable[[argparse.Namespace, Path, Progress], Result]
    table: Table


_SEED000 = "teleop.experiments.seed000"
_SEED001_TABLE = _Lazy("teleop.experiments.seed001", "format_table")
# The experiments, in the order the help lists them: the one list that names them.
_EXPERIMENTS: Mapping[str, _Experiment] = MappingProxyType(
    {
        "impact": _Experiment(
            "case", _run_impact, _Lazy("teleop.experiments.impact", "format_table")
        ),
        "spectrum": _Experiment(
            "condition", _run_spectrum, _Lazy("teleop.experiments.spectrum", "format_table")
        ),
        "seed001-inclined": _Experiment("tick", _run_seed001, _SEED001_TABLE),
        "seed001-curved": _Experiment("tick", _run_seed001, _SEED001_TABLE),
        "seed000-single-point": _Experiment(
            "material", _run_single_point, _Lazy(_SEED000, "format_single_point_table")
        ),
        "seed000-continuous": _Experiment(
            "run", _run_continuous, _Lazy(_SEED000, "format_continuous_table")
        ),
        "seed000-palpation": _Experiment(
            "phase", _run_palpation, _Lazy(_SEED000, "format_palpation_table")
        ),
        "seed002": _Experiment(
            "step", _run_seed002, _Lazy("teleop.experiments.seed002", "format_table")
        ),
        "zwidth": _Experiment(
            "point", _run_zwidth, _Lazy("teleop.experiments.zwidth", "format_table")
        ),
        "delay": _Experiment("case", _run_delay, _Lazy("teleop.experiments.delay", "format_table")),
    }
)
EXPERIMENTS: tuple[str, ...] = tuple(_EXPERIMENTS)


def _experiment(args: argparse.Namespace) -> tuple[Result, Table]:
    """`telehaptics experiment NAME`: runs it into OUT/NAME."""
    experiment = _EXPERIMENTS.get(args.name)
    if experiment is None:
        raise ValueError(f"unknown experiment {args.name!r}; available: {', '.join(EXPERIMENTS)}")
    robot_spec(args.robot)
    with _progress(f"experiment {args.name}", experiment.unit) as progress:
        result = experiment.run(args, Path(args.out) / args.name, progress)
    return result, experiment.table


# -- datasets ----------------------------------------------------------------------------------


def _dataset_seed002(args: argparse.Namespace) -> Result:
    """`dataset seed002`: generates and writes it, with a progress bar per run."""
    from teleop.experiments.seed002_dataset import dataset_summary, write_dataset

    spec = _seed002_spec(args, repeats=args.repeats)
    runs = spec.runs()
    out = Path(args.out)
    with _progress(f"dataset {args.name}", "run") as progress:
        meta = write_dataset(
            out,
            spec,
            lambda i: progress(i + 1, len(runs)),
            args.workers,
            args.backend,
            args.address,
        )
    return dataset_summary(args.name, out, meta)


# The datasets: name -> (options -> the result, the result -> its table).
_DATASETS: Mapping[str, tuple[Callable[[argparse.Namespace], Result], Table]] = MappingProxyType(
    {
        "seed002": (
            _dataset_seed002,
            _Lazy("teleop.experiments.seed002_dataset", "format_dataset_table"),
        ),
    }
)
DATASETS: tuple[str, ...] = tuple(_DATASETS)


def _dataset(args: argparse.Namespace) -> tuple[Result, Table]:
    """`telehaptics dataset NAME --out DIR`."""
    if args.name not in _DATASETS:
        raise ValueError(f"unknown dataset {args.name!r}; available: {', '.join(DATASETS)}")
    run, table = _DATASETS[args.name]
    return run(args), table


def _add_visuals(parser: argparse.ArgumentParser, where: str = "") -> None:
    """The page's visual mode (`WebConfig.visuals`)."""
    parser.add_argument(
        "--visuals",
        choices=("auto", "light", "full"),
        default="auto",
        help="the robot on the page" + where + ": light (collision meshes, no shadows: for a "
        "machine without a GPU), full (the visual meshes and shadows), auto (default: light "
        "when the browser reports a software WebGL renderer such as SwiftShader)",
    )


def _add_set(parser: argparse.ArgumentParser, what: str) -> None:
    """`--set KEY=VALUE`, repeatable: any setting, as a settings file takes it."""
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"a setting for {what}: a dotted key and a TOML value, as in a settings file "
        "(e.g. --set teleop.runtime.spin_s=0); repeatable",
    )


# -- the other headless commands ---------------------------------------------------------------


def _bench(args: argparse.Namespace) -> tuple[Result, Table]:
    """`telehaptics bench` and its --ui, --scan and --filters variants."""
    robot_spec(args.robot)  # fail fast with the list of robots
    if (args.ui or args.scan or args.filters) and args.rate != 1000:
        raise ValueError(
            "bench: --rate applies to the loop bench only (not --ui, --scan, --filters)"
        )
    if (args.scan or args.filters) and args.session != "default":
        raise ValueError("bench: --session applies to the loop bench and --ui only")
    if (args.scan or args.filters) and args.set:
        raise ValueError("bench: --set applies to the loop bench and --ui only")
    from teleop.config import Config
    from teleop.config_io import apply_overrides, parse_settings

    settings = parse_settings(args.set, "bench --set")
    base = apply_overrides(Config(), settings, "bench --set")  # a bad key fails before any run
    if args.foxglove and not args.ui:
        raise ValueError("bench: --foxglove applies to --ui only")
    if args.ui:
        from web.bench_ui import run_ui_bench, ui_table

        result = run_ui_bench(
            args.robot,
            args.seconds,
            fifo=True,
            session=args.session,
            visuals=args.visuals,
            stream_delay=args.stream_delay,
            foxglove=args.foxglove,
            settings=settings,
        )
        result["set"] = settings
        return result, ui_table
    if args.scan:
        from teleop.bench.scan import run_scan_bench, scan_table

        with _progress("scan bench", "part") as progress:
            result = run_scan_bench(args.robot, args.repeats, args.steps * 2, progress)
        return result, scan_table
    if args.filters:
        from teleop.bench.filters import filter_table, run_filter_bench

        return run_filter_bench(args.robot), filter_table
    from teleop.bench.loop import bench_table, run_bench

    with _progress(f"paced {args.rate:g} Hz", "tick") as progress:
        result = run_bench(
            args.robot,
            args.steps,
            args.seconds,
            args.fifo,
            progress,
            config=base,
            session=args.session,
            rate_hz=args.rate,
        )
    result["set"] = settings
    return result, bench_table


def _soak(args: argparse.Namespace) -> tuple[Result, Table]:
    """`telehaptics soak`."""
    from web.soak import run_soak, soak_table

    robot_spec(args.robot)
    return run_soak(args.minutes, args.robot, scan_worker=args.scan_worker), soak_table


def _run(args: argparse.Namespace) -> tuple[Result, Table]:
    """`telehaptics run SCRIPT`."""
    from teleop.record.scripted import load_script, run_script, run_table

    script = load_script(args.script)
    if args.surface_model:
        script = replace(script, config=_with_recognition(script.config, args.surface_model))
    record = Path(args.record) if args.record else None
    if args.foxglove is None:
        return run_script(script, record), run_table
    from web.foxglove_live import ScriptLive

    live = ScriptLive(args.foxglove, script.config)
    print(f"telehaptics run: Foxglove on ws://127.0.0.1:{live.port}", file=sys.stderr)
    try:
        return run_script(script, record, sinks=(live,), realtime=True), run_table
    finally:
        live.close()


def _replay(args: argparse.Namespace) -> tuple[Result, Table]:
    """`telehaptics replay FILE`."""
    from teleop.record.scripted import replay_file, replay_table

    if not args.tolerance >= 0:
        raise ValueError(f"replay: --tolerance must be >= 0, got {args.tolerance}")
    return replay_file(args.file, args.tolerance), replay_table


# The headless commands: name -> (options -> (result, its table)).
_COMMANDS: Mapping[str, Callable[[argparse.Namespace], tuple[Result, Table]]] = MappingProxyType(
    {
        "bench": _bench,
        "experiment": _experiment,
        "dataset": _dataset,
        "soak": _soak,
        "run": _run,
        "replay": _replay,
    }
)
# Commands whose result says whether it passed: exit status 1 when it did not.
_CHECKS = ("replay", "soak")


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
    web = WebConfig(args.host, args.port, visuals=args.visuals)
    config = Config(robot=RobotConfig(name=args.robot), web=web)
    script = None
    if args.script:
        from teleop.record.scripted import load_script

        script = load_script(args.script)
        config = replace(script.config, web=web)
    if args.device_master:
        config = replace(config, teleop=replace(config.teleop, master=MasterConfig(kind="device")))
    if args.surface_model:
        config = _with_recognition(config, args.surface_model)
    from teleop.config_io import apply_overrides, parse_settings

    config = apply_overrides(config, parse_settings(args.set, "serve --set"), "serve --set")
    from web.app import TeleopApp

    app = TeleopApp(config, foxglove_port=args.foxglove)
    if app.foxglove is not None:
        print(f"telehaptics serve: Foxglove on ws://127.0.0.1:{app.foxglove.port}", flush=True)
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
        result, table = _COMMANDS[args.command](args)
        print(json.dumps(result) if args.json else table(result), file=out)
        if args.command in _CHECKS and not result["ok"]:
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
