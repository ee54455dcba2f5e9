"""The headless haptic-loop benchmark: free-running steps beside a plain reference loop, then a
paced run (1 kHz unless `rate_hz` says otherwise)."""

from __future__ import annotations

import gc
import math
import os
import platform
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from scene.config import RobotConfig
from scene.robots import RobotModel, load_robot
from teleop.bench.floor import floor_json, run_timed
from teleop.bench.reference import REFERENCE_STAGES, ReferenceLoop
from teleop.config import Config
from teleop.config_io import apply_overrides
from teleop.master.sources import WaypointPath, press_slide_path
from teleop.runtime import (
    FreeRunStats,
    MonotonicClock,
    PacedStats,
    Percentiles,
    request_realtime_priority,
    run_deterministic,
    run_paced,
    stage_stats,
)
from teleop.session import STAGE_NAMES, Session, StepSnapshot

# `--session`: name -> the config overrides it applies (dotted keys, as `apply_overrides` reads).
# "full" switches on every paper's controller: 001's sensorless drives and hybrid force controller
# on their estimate, and 000's MPC force law, which needs (and so switches on) the stiffness EKF.
# Headless runs solve the MPC synchronously at the hybrid controller's period (every 4 ms), so its
# solves sit in the control stage of one tick in four; the result reports them on their own
# (`session.controllers.mpc`), and the tick cost without them, for when they run off the tick.
SESSION_PRESETS: Mapping[str, Mapping[str, Any]] = MappingProxyType(
    {
        "default": MappingProxyType({}),
        "full": MappingProxyType(
            {
                "haptics.sensorless.enabled": True,
                "teleop.controller.mode": "hybrid_force",
                "teleop.controller.hybrid.force_source": "estimated",
                "teleop.controller.hybrid.force_law": "mpc",
            }
        ),
    }
)
DEFAULT_RATE_HZ = 1000.0
MAX_RATE_HZ = 10_000.0  # above this a step no longer fits its period on any host we know
# The free run alternates the reference and the project in rounds of this many steps (ABBA
# order), so both see the same host load; a round is long enough that switching costs nothing.
ROUND_STEPS = 500
# The Python yardstick's timings per round (each a fixed workload of YARDSTICK_STEPS steps).
YARDSTICK_REPEATS = 5
YARDSTICK_STEPS = 200
# Ticks of each loop run again with pybullet's and pinocchio's calls timed (`teleop.bench.floor`).
FLOOR_STEPS = 1000


def _stages_json(stage_ns: npt.NDArray[np.int64]) -> dict[str, dict[str, float]]:
    stats = stage_stats(STAGE_NAMES, stage_ns)
    out = {name: {"p50": round(s.p50, 2), "p99": round(s.p99, 2)} for name, s in stats.items()}
    out["total"] = _total_json(stage_ns)
    return out


def _total_json(stage_ns: npt.NDArray[np.int64]) -> dict[str, float]:
    """p50 / p99 of the whole step (sum of the stages), in microseconds."""
    if stage_ns.size == 0:
        return {"p50": 0.0, "p99": 0.0}
    p50, p99 = np.percentile(stage_ns.sum(axis=1), (50.0, 99.0)) / 1e3
    return {"p50": round(float(p50), 2), "p99": round(float(p99), 2)}


def bench_config(
    base: Config, session: str = "default", rate_hz: float = DEFAULT_RATE_HZ
) -> tuple[Config, dict[str, Any]]:
    """The bench's configuration: `base` with a `SESSION_PRESETS` entry and a loop rate applied.

    Args:
        base: the configuration to start from.
        session: a key of `SESSION_PRESETS`.
        rate_hz: the loop rate: the physics step and the paced period are 1 / rate_hz; above
            1 kHz the late threshold is half the period (a tick is never a period late).

    Returns:
        The configuration and the overrides applied (dotted keys; empty for the default).

    Raises:
        ValueError: an unknown preset or a rate outside (0, MAX_RATE_HZ], naming the flag.
    """
    if session not in SESSION_PRESETS:
        raise ValueError(f"bench: --session {session!r}; use one of {', '.join(SESSION_PRESETS)}")
    if not (math.isfinite(rate_hz) and 0 < rate_hz <= MAX_RATE_HZ):
        raise ValueError(f"bench: --rate must be > 0 and <= {MAX_RATE_HZ:g} Hz, got {rate_hz:g}")
    overrides: dict[str, Any] = dict(SESSION_PRESETS[session])
    if rate_hz != DEFAULT_RATE_HZ:
        period_s = 1.0 / rate_hz
        overrides["scene.dt_s"] = period_s
        overrides["teleop.runtime.period_s"] = period_s
        late_s = base.teleop.runtime.late_threshold_s
        overrides["teleop.runtime.late_threshold_s"] = min(late_s, 0.5 * period_s)
    if not overrides:
        return base, overrides
    return apply_overrides(base, overrides, "bench"), overrides


def run_bench(
    robot: str,
    free_steps: int = 2000,
    paced_seconds: float = 5.0,
    fifo: bool = False,
    progress: Callable[[int, int], None] | None = None,
    config: Config | None = None,
    session: str = "default",
    rate_hz: float = DEFAULT_RATE_HZ,
) -> dict[str, Any]:
    """Benchmarks `Session.step` for one robot pressing and sliding on the block.

    The session first runs the script's approach untimed, so every timed step is in the press
    and slide phases (the script loops, so the paced run keeps pressing and sliding). The free
    run alternates with the plain reference loop (`teleop.bench.reference`) on the same task,
    in rounds of `ROUND_STEPS`, and reports the ratio of the two loops' speeds.

    Args:
        robot: robot name.
        free_steps: deterministic steps to time (2,000 = 2 s of press and slide at 1 kHz).
        paced_seconds: length of the paced run (0 skips it).
        fifo: ask for SCHED_FIFO during the paced run (falls back with a warning).
        progress: called with (done, total) paced slots, every 250 slots.
        config: the base configuration (its robot section is replaced by `robot`).
        session: a key of `SESSION_PRESETS` ("full": every paper's controller on).
        rate_hz: the loop rate (physics step and paced period 1 / rate_hz).

    Returns:
        The result as plain JSON-ready data (see the README's bench section for the keys).
    """
    if free_steps < 1:
        raise ValueError(f"bench: --steps must be >= 1, got {free_steps}")
    if paced_seconds < 0:
        raise ValueError(f"bench: --seconds must be >= 0, got {paced_seconds}")
    config, overrides = bench_config(
        replace(config or Config(), robot=RobotConfig(name=robot)), session, rate_hz
    )
    model = load_robot(config.robot)
    path = press_slide_path(config.teleop.script, config.scene.clearance_m, loop=True)
    try:
        project = Session(config, source=path, robot=model)
    except ValueError as err:
        if rate_hz == DEFAULT_RATE_HZ:
            raise
        raise ValueError(f"bench: --rate {rate_hz:g}: {err}") from err
    with project, ReferenceLoop(config, model, path) as reference:
        approach_steps = round(config.teleop.script.approach_s / project.dt_s)
        run_deterministic(project, approach_steps)
        run_deterministic(reference, approach_steps)
        seen = _Outputs(project)
        reference_forces: list[float] = []
        yardstick_us: list[float] = []
        free, plain = _interleaved(
            project, reference, free_steps, seen.add, reference_forces.append, yardstick_us
        )
        free_json = _free_json(free, np.asarray(seen.normal_force_n))
        reference_json = _reference_json(plain, np.asarray(reference_forces))
        result: dict[str, Any] = {
            "robot": robot,
            "session": {
                "name": session,
                "overrides": overrides,
                "rate_hz": rate_hz,
                "controllers": seen.controllers_json(free.stage_ns),
            },
            "free_run": free_json,
            "reference": reference_json,
            "ratio_vs_reference": round(
                free_json["steps_per_s_p50"] / max(reference_json["steps_per_s_p50"], 1e-9), 3
            ),
        }
        # After the free run (the timers' wrappers cost ~0.1 us a call, kept out of its figures).
        floor_steps = min(FLOOR_STEPS, free_steps)
        result["floor"] = floor_json(
            run_timed(project, floor_steps), run_timed(reference, floor_steps)
        )
        if paced_seconds > 0:
            result["paced"] = _paced(project, config, paced_seconds, fifo, progress)
    result["renderer_us"] = _renderer_costs(config, model, path, approach_steps)
    result["host"] = {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "machine": platform.machine(),
        # How fast this host runs Python-heavy code, in the free run's rounds: the reference
        # loop's time is mostly inside pybullet, so a host (or an hour) that is slow at Python
        # moves the project's stages and the ratio without moving the reference as much.
        "python_yardstick_us": _pct_json(np.asarray(yardstick_us)),
    }
    return result


@dataclass(frozen=True)
class _ProbeState:
    """The yardstick's state: what a tick's small frozen states look like."""

    position_m: npt.NDArray[np.float64]
    velocity_m_s: npt.NDArray[np.float64]
    t_s: float


def _yardstick_work(steps: int = YARDSTICK_STEPS) -> float:
    """A fixed Python-heavy workload (frozen states, attribute reads, 3-vector numpy, floats),
    the kind of code the project's stages are made of; returns a number so nothing is skipped."""
    state = _ProbeState(np.zeros(3), np.array([0.01, -0.02, 0.03]), 0.0)
    total = 0.0
    for i in range(steps):
        x = state.position_m + 1e-3 * state.velocity_m_s
        total += math.sqrt(float(x @ x)) + i * 1e-9
        state = _ProbeState(x, state.velocity_m_s, state.t_s + 1e-3)
    return total


def _yardstick_us(out: list[float]) -> None:
    """Times the workload `YARDSTICK_REPEATS` times into `out` (us per call)."""
    for _ in range(YARDSTICK_REPEATS):
        start = time.perf_counter_ns()
        _yardstick_work()
        out.append((time.perf_counter_ns() - start) / 1e3)


def _interleaved(
    project: Session,
    reference: ReferenceLoop,
    steps: int,
    on_project: Callable[[StepSnapshot], None],
    on_reference: Callable[[float], None],
    yardstick_us: list[float] | None = None,
) -> tuple[FreeRunStats, FreeRunStats]:
    """`steps` timed steps of each loop, alternating in rounds (reference first, then the
    project first, and so on), so a change in host load falls on both; the Python yardstick
    is timed into `yardstick_us` before each round."""
    project_runs: list[FreeRunStats] = []
    reference_runs: list[FreeRunStats] = []
    done = 0
    while done < steps:
        n = min(ROUND_STEPS, steps - done)
        if yardstick_us is not None:
            _yardstick_us(yardstick_us)
        if len(project_runs) % 2 == 0:
            reference_runs.append(run_deterministic(reference, n, on_step=on_reference))
            project_runs.append(run_deterministic(project, n, on_step=on_project))
        else:
            project_runs.append(run_deterministic(project, n, on_step=on_project))
            reference_runs.append(run_deterministic(reference, n, on_step=on_reference))
        done += n
    return _merged(project_runs), _merged(reference_runs)


def _merged(runs: list[FreeRunStats]) -> FreeRunStats:
    """One run's statistics from its rounds (wall time: the sum of the rounds')."""
    return FreeRunStats(
        steps=sum(r.steps for r in runs),
        wall_s=sum(r.wall_s for r in runs),
        stage_ns=np.concatenate([r.stage_ns for r in runs]),
    )


class _Outputs:
    """What the free run's snapshots show: the contact, and the optional controllers' outputs
    (evidence that a preset switched them on), and which ticks solved the MPC. Each tick only
    keeps references (the snapshot's arrays are frozen); the statistics are made at the end."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.normal_force_n: list[float] = []
        self.estimated_force_world_n: list[npt.NDArray[np.float64]] = []
        self.predicted_normal: list[npt.NDArray[np.float64]] = []
        self.amendment_m: list[float] = []
        self.stiffness_n_per_m: list[float] = []
        self.solved: list[bool] = []
        estimator = session.contact_estimator
        self._solve_us: list[float] | None = (
            getattr(estimator.mpc, "solve_us", None) if estimator is not None else None
        )
        self._solves = self._count()

    def _count(self) -> int:
        return 0 if self._solve_us is None else len(self._solve_us)

    def add(self, snap: StepSnapshot) -> None:
        """Records one tick's snapshot."""
        self.normal_force_n.append(snap.contact.normal_force_n)
        self.estimated_force_world_n.append(snap.estimated_force_world_n)
        self.predicted_normal.append(snap.predicted_normal)
        self.amendment_m.append(snap.amendment_m)
        self.stiffness_n_per_m.append(snap.stiffness_n_per_m)
        solves = self._count()
        self.solved.append(solves > self._solves)
        self._solves = solves

    def controllers_json(self, stage_ns: npt.NDArray[np.int64]) -> dict[str, Any]:
        """Which optional controllers ran, and what they output over the free run."""
        s = self.session
        stiffness = np.asarray(self.stiffness_n_per_m)
        finite = stiffness[np.isfinite(stiffness)]
        estimated = np.linalg.norm(np.asarray(self.estimated_force_world_n), axis=1)
        normal_set = np.any(np.asarray(self.predicted_normal) != 0.0, axis=1)
        out: dict[str, Any] = {
            "sensorless": s.drive is not None,
            "hybrid_force": s.config.teleop.controller.mode == "hybrid_force",
            "force_law": s.config.teleop.controller.hybrid.force_law,
            "ekf": s.contact_estimator is not None,
            "estimated_force_n_median": round(float(np.median(estimated)), 3),
            "predicted_normal_share": round(float(np.mean(normal_set)), 4),
            "amendment_m_median": round(float(np.median(self.amendment_m)), 6),
            # null while the EKF has not started (no contact yet) or is off
            "stiffness_n_per_m_median": round(float(np.median(finite)), 1) if finite.size else None,
        }
        if self._solve_us is not None:
            solved = np.asarray(self.solved)
            n = int(solved.sum())
            solve_us = np.asarray(self._solve_us[-n:] if n else [], dtype=float)
            out["mpc"] = {
                "solves": n,
                "solve_us": _pct_json(solve_us),
                # the tick as it costs once the MPC solves off the tick
                "tick_us_without_solve": _total_json(stage_ns[~solved]),
            }
        return out


def _pct_json(values_us: npt.NDArray[np.float64]) -> dict[str, float]:
    """p50 / p99 of microsecond samples."""
    if values_us.size == 0:
        return {"p50": 0.0, "p99": 0.0}
    p50, p99 = np.percentile(values_us, (50.0, 99.0))
    return {"p50": round(float(p50), 2), "p99": round(float(p99), 2)}


# Each contact model is timed on the material it renders by default.
_MODEL_MATERIALS = {
    "rigid": "wood",
    "hertz": "silica_gel",
    "kelvin_voigt": "sponge",
    "pybullet": "wood",
}


def _renderer_costs(
    config: Config, model: RobotModel, path: WaypointPath, approach_steps: int, steps: int = 1000
) -> dict[str, dict[str, float | str]]:
    """The render stage's p50 / p99 (us) for each contact model, pressing and sliding."""
    render = STAGE_NAMES.index("render")
    out: dict[str, dict[str, float | str]] = {}
    for name, material in _MODEL_MATERIALS.items():
        cfg = replace(
            config,
            scene=replace(config.scene, block_material=material),
            haptics=replace(config.haptics, contact_model=name),
        )
        with Session(cfg, source=path, robot=model) as session:
            run_deterministic(session, approach_steps)
            stats = run_deterministic(session, steps)
        pct = Percentiles.of_ns(stats.stage_ns[:, render])
        out[name] = {"p50": round(pct.p50, 2), "p99": round(pct.p99, 2), "material": material}
    return out


def _free_json(free: FreeRunStats, normal_force_n: npt.NDArray[np.float64]) -> dict[str, Any]:
    in_contact = normal_force_n > 0.0
    return {
        "steps": free.steps,
        "wall_s": round(free.wall_s, 4),
        "steps_per_s": round(free.steps_per_s, 1),
        # From the median step: the rate the loop sustains between host stalls.
        "steps_per_s_p50": round(1e6 / max(_total_json(free.stage_ns)["p50"], 1e-9), 1),
        "contact_share": round(float(in_contact.mean()), 4),
        "normal_force_n_median": round(float(np.median(normal_force_n)), 3),
        "stages_us": _stages_json(free.stage_ns),
    }


def _reference_json(plain: FreeRunStats, normal_force_n: npt.NDArray[np.float64]) -> dict[str, Any]:
    step = _total_json(plain.stage_ns)
    stats = stage_stats(REFERENCE_STAGES, plain.stage_ns)
    return {
        "steps": plain.steps,
        "steps_per_s": round(plain.steps_per_s, 1),
        "steps_per_s_p50": round(1e6 / max(step["p50"], 1e-9), 1),
        "step_us": step,
        "stages_us": {
            n: {"p50": round(v.p50, 2), "p99": round(v.p99, 2)} for n, v in stats.items()
        },
        "contact_share": round(float((normal_force_n > 0.0).mean()), 4),
        "normal_force_n_median": round(float(np.median(normal_force_n)), 3),
    }


def _paced(
    session: Session,
    config: Config,
    seconds: float,
    fifo: bool,
    progress: Callable[[int, int], None] | None,
) -> dict[str, Any]:
    runtime = config.teleop.runtime
    period_ns = round(runtime.period_s * 1e9)
    slots = max(1, round(seconds / runtime.period_s))
    scheduler = request_realtime_priority() if fifo else "other"
    if scheduler.startswith("other ("):
        warnings.warn(f"{scheduler}; running at normal priority", stacklevel=2)
    on_tick = None
    if progress is not None:

        def on_tick(slot: int) -> None:
            if slot % 250 == 0:
                progress(slot, slots)

    # Objects made during set-up never need collecting again; freezing them keeps the
    # collector's rare full passes short while the loop runs.
    gc.collect()
    gc.freeze()
    try:
        stats = run_paced(
            session,
            slots,
            MonotonicClock(spin_ns=round(runtime.spin_s * 1e9)),
            period_ns=period_ns,
            late_threshold_ns=round(runtime.late_threshold_s * 1e9),
            on_tick=on_tick,
        )
    finally:
        gc.unfreeze()
        if scheduler == "fifo":
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return _paced_json(stats, seconds, scheduler)


def _paced_json(stats: PacedStats, seconds: float, scheduler: str) -> dict[str, Any]:
    err = stats.period_error_us
    return {
        "seconds": seconds,
        "slots": stats.slots,
        "executed": stats.executed,
        "rate_hz": round(stats.rate_hz, 2),
        "period_error_us": {
            "p50": round(err.p50, 2),
            "p99": round(err.p99, 2),
            "max": round(err.max, 2),
        },
        "late_share": round(stats.late_share, 5),
        "late_threshold_us": stats.late_threshold_ns / 1e3,
        "dropped_ticks": stats.dropped_ticks,
        "max_gap_us": round(stats.max_gap_us, 1),
        "scheduler": scheduler,
        "stages_us": _stages_json(stats.stage_ns),
    }


def bench_table(result: dict[str, Any]) -> str:
    """Formats a bench result as a human-readable table."""
    session = result["session"]
    overrides = ", ".join(f"{k} = {v!r}" for k, v in session["overrides"].items()) or "none"
    lines = [
        f"telehaptics bench: {result['robot']}, session {session['name']} at "
        f"{session['rate_hz']:g} Hz (overrides: {overrides})",
        "",
    ]
    free = result["free_run"]
    lines.append(
        f"free run   {free['steps']} steps in {free['wall_s']:.3f} s = "
        f"{free['steps_per_s']:,.0f} steps/s ({free['steps_per_s_p50']:,.0f} from the median step; "
        f"in contact {100 * free['contact_share']:.0f} %, "
        f"median normal force {free['normal_force_n_median']:.2f} N)"
    )
    lines += _stage_rows(free["stages_us"])
    ref = result["reference"]
    step = ref["step_us"]
    lines += [
        "",
        f"reference  the plain pybullet + numpy loop, interleaved: {ref['steps_per_s']:,.0f} "
        f"steps/s ({ref['steps_per_s_p50']:,.0f} from the median step; "
        f"in contact {100 * ref['contact_share']:.0f} %, "
        f"median normal force {ref['normal_force_n_median']:.2f} N)",
        f"  step           p50 {step['p50']:8.1f} us   p99 {step['p99']:8.1f} us",
        f"  ratio vs reference (median steps)  {result['ratio_vs_reference']:.2f}x",
    ]
    floor = result.get("floor")
    if floor:
        proj, plain = floor["project"], floor["reference"]
        lines += [
            "",
            "floor      per tick inside pybullet + pinocchio (p50; the rest: the loop's own code)",
            f"  project    {proj['external_us_p50']:7.1f} us of {proj['tick_us_p50']:7.1f} us"
            f" ({proj['calls_per_tick']:.1f} calls), own {proj['own_us_p50']:.1f} us",
            f"  reference  {plain['external_us_p50']:7.1f} us of {plain['tick_us_p50']:7.1f} us"
            f" ({plain['calls_per_tick']:.1f} calls), own {plain['own_us_p50']:.1f} us",
            f"  ratio ceiling (the project's own code free)  {floor['ratio_ceiling']:.2f}x",
        ]
    controllers = session["controllers"]
    mpc = controllers.get("mpc")
    if controllers["hybrid_force"] or controllers["sensorless"] or controllers["ekf"]:
        lines += [
            "",
            f"controllers  sensorless {controllers['sensorless']}, hybrid force "
            f"{controllers['hybrid_force']} (law {controllers['force_law']}), EKF "
            f"{controllers['ekf']}: estimated |F| median "
            f"{controllers['estimated_force_n_median']:.2f} N, "
            f"stiffness median {controllers['stiffness_n_per_m_median']} N/m",
        ]
    if mpc:
        without = mpc["tick_us_without_solve"]
        lines.append(
            f"  MPC  {mpc['solves']} solves, p50 {mpc['solve_us']['p50']:.1f} us, "
            f"p99 {mpc['solve_us']['p99']:.1f} us; the ticks without a solve: "
            f"p50 {without['p50']:.1f} us, p99 {without['p99']:.1f} us"
        )
    paced = result.get("paced")
    if paced:
        err = paced["period_error_us"]
        lines += [
            "",
            f"paced {session['rate_hz']:g} Hz for {paced['seconds']} s "
            f"({paced['scheduler']} scheduler): "
            f"{paced['rate_hz']:.1f} Hz, {paced['executed']} of {paced['slots']} ticks",
            f"  period error   p50 {err['p50']:8.1f} us   p99 {err['p99']:8.1f} us   "
            f"max {err['max']:8.1f} us",
            f"  late (> {paced['late_threshold_us']:.0f} us)  {100 * paced['late_share']:.2f} %"
            f"   dropped ticks {paced['dropped_ticks']}"
            f"   longest gap {paced['max_gap_us'] / 1e3:.1f} ms",
        ]
        lines += _stage_rows(paced["stages_us"])
    yardstick = result.get("host", {}).get("python_yardstick_us")
    if yardstick:
        lines += [
            "",
            f"host  Python yardstick ({YARDSTICK_STEPS} small-state steps)  p50 "
            f"{yardstick['p50']:.1f} us   p99 {yardstick['p99']:.1f} us",
        ]
    renderer = result.get("renderer_us")
    if renderer:
        lines += ["", "renderer per contact model (render stage, us)"]
        lines += [
            f"  {name:<13} p50 {v['p50']:7.1f}   p99 {v['p99']:7.1f}   ({v['material']})"
            for name, v in renderer.items()
        ]
    return "\n".join(lines)


def _stage_rows(stages: dict[str, dict[str, float]]) -> list[str]:
    rows = [f"  {'stage':<12} {'p50 us':>9} {'p99 us':>9}"]
    rows += [f"  {name:<12} {s['p50']:9.1f} {s['p99']:9.1f}" for name, s in stages.items()]
    return rows
