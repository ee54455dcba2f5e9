"""The headless haptic-loop benchmark: free-running steps, then a paced 1 kHz run."""

from __future__ import annotations

import gc
import os
import platform
import warnings
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from scene.config import RobotConfig
from scene.robots import RobotModel, load_robot
from teleop.config import Config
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
from teleop.session import STAGE_NAMES, Session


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


def run_bench(
    robot: str,
    free_steps: int = 2000,
    paced_seconds: float = 5.0,
    fifo: bool = False,
    progress: Callable[[int, int], None] | None = None,
    config: Config | None = None,
) -> dict[str, Any]:
    """Benchmarks `Session.step` for one robot pressing and sliding on the block.

    The session first runs the script's approach untimed, so every timed step is in the press
    and slide phases (the script loops, so the paced run keeps pressing and sliding).

    Args:
        robot: robot name.
        free_steps: deterministic steps to time (2,000 = 2 s of press and slide).
        paced_seconds: length of the paced 1 kHz run (0 skips it).
        fifo: ask for SCHED_FIFO during the paced run (falls back with a warning).
        progress: called with (done, total) paced slots, every 250 slots.
        config: the base configuration (its robot section is replaced by `robot`).

    Returns:
        The result as plain JSON-ready data (see the README's bench section for the keys).
    """
    if free_steps < 1:
        raise ValueError(f"bench: --steps must be >= 1, got {free_steps}")
    if paced_seconds < 0:
        raise ValueError(f"bench: --seconds must be >= 0, got {paced_seconds}")
    config = replace(config or Config(), robot=RobotConfig(name=robot))
    model = load_robot(config.robot)
    path = press_slide_path(config.teleop.script, config.scene.clearance_m, loop=True)
    with Session(config, source=path, robot=model) as session:
        approach_steps = round(config.teleop.script.approach_s / session.dt_s)
        run_deterministic(session, approach_steps)
        contacts: list[float] = []
        free = run_deterministic(
            session, free_steps, on_step=lambda s: contacts.append(s.contact.normal_force_n)
        )
        result: dict[str, Any] = {
            "robot": robot,
            "free_run": _free_json(free, np.asarray(contacts)),
        }
        if paced_seconds > 0:
            result["paced"] = _paced(session, config, paced_seconds, fifo, progress)
    result["renderer_us"] = _renderer_costs(config, model, path, approach_steps)
    result["host"] = {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "machine": platform.machine(),
    }
    return result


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
    lines = [f"telehaptics bench: {result['robot']}", ""]
    free = result["free_run"]
    lines.append(
        f"free run   {free['steps']} steps in {free['wall_s']:.3f} s = "
        f"{free['steps_per_s']:,.0f} steps/s ({free['steps_per_s_p50']:,.0f} from the median step; "
        f"in contact {100 * free['contact_share']:.0f} %, "
        f"median normal force {free['normal_force_n_median']:.2f} N)"
    )
    lines += _stage_rows(free["stages_us"])
    paced = result.get("paced")
    if paced:
        err = paced["period_error_us"]
        lines += [
            "",
            f"paced 1 kHz for {paced['seconds']} s ({paced['scheduler']} scheduler): "
            f"{paced['rate_hz']:.1f} Hz, {paced['executed']} of {paced['slots']} ticks",
            f"  period error   p50 {err['p50']:8.1f} us   p99 {err['p99']:8.1f} us   "
            f"max {err['max']:8.1f} us",
            f"  late (> {paced['late_threshold_us']:.0f} us)  {100 * paced['late_share']:.2f} %"
            f"   dropped ticks {paced['dropped_ticks']}"
            f"   longest gap {paced['max_gap_us'] / 1e3:.1f} ms",
        ]
        lines += _stage_rows(paced["stages_us"])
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
