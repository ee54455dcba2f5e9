"""`impact`: the tool hits the rigid block at set speeds; S(t), low-pass and passivity on and off.

Seed 003's motivation for S(t) (eq 17): at contact onset the change of normal velocity makes a
large force (the impact impulse, eq 8-11) and "the master hand pops up". This experiment drives
the master down at constant speed through the block's surface to the press depth, holds, and
retreats at the same speed, for each speed and each combination of the three switches, and
reports what the operator would feel.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from haptics.config import HapticsConfig
from scene.config import RobotConfig
from scene.robots import RobotModel, load_robot
from teleop.config import Config
from teleop.master.sources import WaypointPath
from teleop.runtime import run_deterministic
from teleop.session import Session, StepSnapshot

SPEEDS_M_S: tuple[float, ...] = (0.05, 0.1, 0.2)
HOLD_S = 0.4
# The experiment feels the force at half scale: the 17.5 N press then renders as 8.75 N, under
# the device's 12 N clamp, so the clamp does not hide what S(t) does to the onset peak.
FORCE_SCALE = 0.5
SETTLE_BAND = 0.05  # within 5 % of the holding force (or 0.1 N, whichever is larger)


@dataclass(frozen=True)
class ImpactTrace:
    """One case's time series (for the plot)."""

    t_s: npt.NDArray[np.float64]
    feedback_n: npt.NDArray[np.float64]  # |f_b|
    normal_n: npt.NDArray[np.float64]  # rendered F_n (slave side, before shaping)


def _path(descent_m: float, speed_m_s: float) -> WaypointPath:
    """Constant-speed approach through the surface, hold, constant-speed retreat."""
    t_down = descent_m / speed_m_s
    z = -descent_m
    return WaypointPath(
        times_s=np.array([0.0, t_down, t_down + HOLD_S, 2 * t_down + HOLD_S]),
        points_m=np.array([[0, 0, 0], [0, 0, z], [0, 0, z], [0, 0, 0.0]]),
        blend="linear",
    )


def run_case(
    base: Config,
    speed_m_s: float,
    ramp: bool,
    lowpass: bool,
    passivity: bool,
    robot: RobotModel | None = None,
) -> tuple[dict[str, Any], ImpactTrace]:
    """Runs one case and measures it.

    Returns:
        (the case's row, its trace).
    """
    haptics = replace(
        base.haptics,
        ramp=ramp,
        lowpass=lowpass,
        passivity=passivity,
        contact_model="rigid",
        force_scale=FORCE_SCALE,
    )
    config = replace(base, haptics=haptics)
    descent = config.scene.clearance_m + config.teleop.script.press_depth_m
    path = _path(descent, speed_m_s)
    snaps: list[StepSnapshot] = []
    with Session(config, source=path, robot=robot) as session:
        run_deterministic(session, round(path.duration_s / session.dt_s) + 1, on_step=snaps.append)
    t = np.array([s.t_s for s in snaps])
    fb = np.array([np.linalg.norm(s.feedback_force_n) for s in snaps])
    fn = np.array([s.render.normal_force_n for s in snaps])
    in_contact = np.array([s.contact.in_contact for s in snaps])
    penetration = max((s.contact.penetration_m for s in snaps), default=0.0)
    onset = int(np.argmax(in_contact)) if in_contact.any() else None
    hold_end = int(np.searchsorted(t, descent / speed_m_s + HOLD_S))
    settle = _settle_time(t, fb, onset, hold_end)
    row = {
        "speed_m_s": speed_m_s,
        "ramp": ramp,
        "lowpass": lowpass,
        "passivity": passivity,
        "peak_feedback_n": round(float(fb.max()), 4),
        "settle_s": None if settle is None else round(settle, 4),
        "energy_injected_j": round(-float(snaps[-1].render.passivity_energy_j), 6),
        "penetration_mm": round(1e3 * penetration, 4),
        "peak_normal_force_n": round(float(fn.max()), 3),
        "holding_feedback_n": round(float(fb[hold_end - 1]), 4),
    }
    return row, ImpactTrace(t, fb, fn)


def _settle_time(
    t: npt.NDArray[np.float64], fb: npt.NDArray[np.float64], onset: int | None, hold_end: int
) -> float | None:
    """Time from contact onset until |f_b| stays within the band of its holding value."""
    if onset is None or hold_end <= onset:
        return None
    final = fb[hold_end - 1]
    band = max(SETTLE_BAND * final, 0.1)
    outside = np.nonzero(np.abs(fb[onset:hold_end] - final) > band)[0]
    last_out = onset + (int(outside[-1]) + 1 if outside.size else 0)
    return float(t[min(last_out, hold_end - 1)] - t[onset])


def run_impact(
    robot: str = "panda",
    speeds_m_s: Sequence[float] = SPEEDS_M_S,
    out_dir: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Runs every case; writes `impact.json` and `impact.png` to `out_dir` when given.

    Args:
        robot: robot name.
        speeds_m_s: approach speeds (each > 0).
        out_dir: where to write the table and plot (created if missing).
        progress: called with (done, total) after each case.

    Returns:
        {"cases": [...], "robot", "force_scale", "files": {...}}.
    """
    for v in speeds_m_s:
        if not v > 0:
            raise ValueError(f"impact: every speed must be > 0 m/s, got {v}")
    base = Config(robot=RobotConfig(name=robot), haptics=HapticsConfig())
    model = load_robot(base.robot)
    switches = list(itertools.product((False, True), repeat=3))
    total = len(speeds_m_s) * len(switches)
    cases: list[dict[str, Any]] = []
    traces: dict[tuple[float, bool, bool, bool], ImpactTrace] = {}
    for speed in speeds_m_s:
        for ramp, lowpass, passivity in switches:
            row, trace = run_case(base, speed, ramp, lowpass, passivity, robot=model)
            cases.append(row)
            traces[(speed, ramp, lowpass, passivity)] = trace
            if progress is not None:
                progress(len(cases), total)
    result: dict[str, Any] = {"robot": robot, "force_scale": FORCE_SCALE, "cases": cases}
    if out_dir is not None:
        result["files"] = _write(result, traces, speeds_m_s, out_dir)
    return result


def format_table(result: dict[str, Any]) -> str:
    """The experiment's table as the `telehaptics experiment impact` command prints it.

    Args:
        result: what `run_impact` returned (or its JSON read back).

    Returns:
        The table, one line per case, then the files written.
    """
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


def _write(
    result: dict[str, Any],
    traces: dict[tuple[float, bool, bool, bool], ImpactTrace],
    speeds: Sequence[float],
    out_dir: Path,
) -> dict[str, str]:
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / "impact.json"
    json_path.write_text(json.dumps(result, indent=2) + "\n")
    fig, axes = plt.subplots(len(speeds), 1, figsize=(9, 3 * len(speeds)), sharex=False)
    axes = np.atleast_1d(axes)
    shown = [(False, False, False), (True, False, False), (False, True, False), (True, True, True)]
    labels = ["all off", "S(t)", "low-pass", "S(t) + low-pass + passivity"]
    for ax, speed in zip(axes, speeds, strict=True):
        for key, label in zip(shown, labels, strict=True):
            tr = traces[(speed, *key)]
            onset = np.argmax(tr.normal_n > 0) if (tr.normal_n > 0).any() else 0
            window = slice(max(0, onset - 50), min(len(tr.t_s), onset + 400))
            ax.plot(1e3 * (tr.t_s[window] - tr.t_s[onset]), tr.feedback_n[window], label=label)
        ax.set_title(f"impact at {speed} m/s (force scale {FORCE_SCALE}, clamp 12 N)")
        ax.set_xlabel("time from contact onset (ms)")
        ax.set_ylabel("|feedback| (N)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    png_path = out_dir / "impact.png"
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return {"json": str(json_path), "png": str(png_path)}
