"""`seed001-inclined` and `seed001-curved`: paper 001's surface tracking, sensorless.

The Panda starts at its home pose 5 cm above an unknown surface (a plane inclined 10 deg, or a
cylinder of 0.25 m radius lying across the path). The reference is horizontal at the height of
the surface's start (001: "the pre-set reference trajectory is considered to be horizontal"):
it holds for `settle_s`, moves `length_m` along +x at `speed_m_s` (Table I: 5 mm/s) and returns.
The hybrid controller (Table I) holds F_d = 50 N along the predicted normal from the sensorless
estimate, predicting the profile and turning the tool to the normal.

Reported over the tracking (from the end of the settle to the end): the force-estimation RMSE
(estimated against the simulation's true contact force, both along the predicted normal), the
force-control RMSE (estimated against F_d, as 001 reports it; and the true force against F_d),
the normal's error against the true surface normal at the contact, beside 001's figures.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from scene.config import RobotConfig
from scene.robots import load_robot
from teleop.config import Config
from teleop.master.sources import WaypointPath
from teleop.session import Session

PAPER: dict[str, dict[str, float]] = {
    "inclined": {"force_estimation_rmse_n": 4.280, "force_control_rmse_n": 3.533},
    "curved": {"force_estimation_rmse_n": 6.635, "force_control_rmse_n": 5.476},
}
SURFACES = {"inclined": "incline", "curved": "curved"}


@dataclass(frozen=True)
class Seed001Case:
    """One run's settings.

    Args:
        surface: "inclined" or "curved".
        length_m: how far the reference moves along +x before it returns.
        settle_s: the hold at the start (the 2.5 s approach and the force build-up; not scored).
        robot: the slave robot.
    """

    surface: str = "inclined"
    length_m: float = 0.06
    # The demand starts at the tool, 5 cm over the surface, and descends at 2 cm/s.
    settle_s: float = 5.0
    robot: str = "panda"


def case_config(case: Seed001Case) -> Config:
    """The session's configuration: the surface preset, sensorless drives, hybrid control."""
    if case.surface not in SURFACES:
        raise ValueError(f"seed001: surface={case.surface!r}; use one of {', '.join(SURFACES)}")
    if not (case.length_m > 0 and case.settle_s > 0):
        raise ValueError("seed001: length_m and settle_s must be > 0")
    base = Config(robot=RobotConfig(name=case.robot))
    scene = replace(base.scene, preset=SURFACES[case.surface])
    haptics = replace(base.haptics, sensorless=replace(base.haptics.sensorless, enabled=True))
    controller = replace(base.teleop.controller, mode="hybrid_force")
    return replace(
        base,
        scene=scene,
        haptics=haptics,
        teleop=replace(base.teleop, controller=controller),
    )


def reference_path(case: Seed001Case, config: Config) -> WaypointPath:
    """x_r0 in the master frame: hold, out along +x at the Table I speed, back."""
    speed = config.teleop.controller.hybrid.speed_m_s
    z = -config.scene.clearance_m  # the surface's height where the tool starts over it
    travel = case.length_m / speed
    times = np.array([0.0, case.settle_s, case.settle_s + travel, case.settle_s + 2 * travel])
    points = np.array([[0.0, 0.0, z], [0.0, 0.0, z], [case.length_m, 0.0, z], [0.0, 0.0, z]])
    return WaypointPath(times, points, blend="linear")


def true_normal(
    surface: str,
    config: Config,
    layout_center: npt.NDArray[np.float64],
    tool: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """The surface's inward normal (into it) under the tool, from the true geometry."""
    if surface == "inclined":
        a = math.radians(config.scene.incline_deg)
        return np.array([math.sin(a), 0.0, -math.cos(a)])
    # The cylinder's axis runs along y through (cx, ., top - r): the normal points to the axis.
    r = config.scene.curved_radius_m
    axis = np.array([layout_center[0], tool[1], layout_center[2] - r])
    d = axis - tool
    d[1] = 0.0
    return d / np.linalg.norm(d)


def run_seed001(
    case: Seed001Case,
    out_dir: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Runs one surface; writes NAME.json and NAME.png to `out_dir` when given.

    Returns:
        The result with at least {"force_estimation_rmse_n", "force_control_rmse_n", "paper":
        {...}, "plots": [PATHS]}.
    """
    config = case_config(case)
    robot = load_robot(config.robot)
    path = reference_path(case, config)
    steps = round(float(path.times_s[-1]) / config.scene.dt_s)
    fd = config.teleop.controller.hybrid.desired_force_n
    t = np.zeros(steps)
    true_n = np.zeros(steps)
    est_n = np.zeros(steps)
    normal_err = np.zeros(steps)
    tool_tilt = np.zeros(steps)
    tool_x = np.zeros(steps)
    with Session(config, source=path, robot=robot) as session:
        top_center = np.array(session.world.layout.block_center_m)
        top_center[2] += session.world.layout.block_half_extents_m[2]
        for i in range(steps):
            snap = session.step(session.dt_s)
            n = snap.predicted_normal
            t[i] = snap.t_s
            # The force the tool exerts on the surface, along the predicted normal (001 Fig 7-8).
            true_n[i] = float(-snap.contact.force_world_n @ n)
            est_n[i] = float(-snap.estimated_force_world_n @ n)
            truth = true_normal(case.surface, config, top_center, snap.tool_world_m)
            normal_err[i] = math.degrees(math.acos(min(1.0, max(-1.0, float(n @ truth)))))
            z_tool = tool_z(session, snap.q_rad)
            tool_tilt[i] = math.degrees(math.acos(min(1.0, max(-1.0, float(z_tool @ truth)))))
            tool_x[i] = snap.tool_world_m[0]
            if progress is not None and (i % 1000 == 0 or i == steps - 1):
                progress(i + 1, steps)
    scored = t >= case.settle_s
    result: dict[str, Any] = {
        "experiment": f"seed001-{case.surface}",
        "robot": case.robot,
        "surface": case.surface,
        "length_m": case.length_m,
        "duration_s": float(path.times_s[-1]),
        "desired_force_n": fd,
        "force_estimation_rmse_n": _rms(est_n[scored] - true_n[scored]),
        "force_control_rmse_n": _rms(est_n[scored] - fd),
        "force_control_rmse_true_n": _rms(true_n[scored] - fd),
        "true_force_n": {
            "mean": float(true_n[scored].mean()),
            "min": float(true_n[scored].min()),
            "max": float(true_n[scored].max()),
        },
        "normal_error_deg": {
            "median": float(np.median(normal_err[scored])),
            "p95": float(np.percentile(normal_err[scored], 95)),
        },
        "tool_tilt_error_deg": {
            "median": float(np.median(tool_tilt[scored])),
            "final": float(tool_tilt[-1]),
        },
        "contact_lost_share": float(np.mean(true_n[scored] <= 0.0)),
        "paper": PAPER[case.surface],
        "plots": [],
    }
    if out_dir is not None:
        result["plots"], result["files"] = _write(
            result, t, true_n, est_n, normal_err, fd, case, out_dir
        )
    return result


def format_table(r: dict[str, Any]) -> str:
    """The table `telehaptics experiment seed001-inclined` (or `-curved`) prints.

    Args:
        r: what `run_seed001` returned (or its JSON read back).

    Returns:
        Ours beside 001's RMSEs, the true-force and normal errors, the files written.
    """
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


def tool_z(session: Session, q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The tool frame's z axis in the world at q."""
    from scene.robots import tool_pose

    return tool_pose(session.robot, q).rotation[:, 2]


def _rms(x: npt.NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def _write(
    result: dict[str, Any],
    t: npt.NDArray[np.float64],
    true_n: npt.NDArray[np.float64],
    est_n: npt.NDArray[np.float64],
    normal_err: npt.NDArray[np.float64],
    fd: float,
    case: Seed001Case,
    out_dir: Path,
) -> tuple[list[str], dict[str, str]]:
    """The JSON and a Fig 7-8 style plot: forces above, errors below, the normal's error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    name = result["experiment"]
    png = out_dir / f"{name}.png"
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(
        t, true_n, color="tab:blue", lw=0.8, label="true (simulation) along predicted normal"
    )
    axes[0].plot(t, est_n, color="tab:red", lw=0.8, label="estimated (sensorless)")
    axes[0].axhline(fd, color="k", lw=0.6, ls="--", label=f"F_d = {fd:g} N")
    axes[0].set_ylabel("normal force (N)")
    axes[0].set_ylim(bottom=min(0.0, float(np.percentile(true_n, 1))), top=2.0 * fd)
    axes[0].legend(loc="lower right", fontsize=8)
    axes[0].set_title(
        f"{name}: estimation RMSE {result['force_estimation_rmse_n']:.2f} N "
        f"(paper {result['paper']['force_estimation_rmse_n']}), control RMSE "
        f"{result['force_control_rmse_n']:.2f} N (paper {result['paper']['force_control_rmse_n']})"
    )
    axes[1].plot(t, true_n - est_n, color="tab:blue", lw=0.8, label="true - estimated")
    axes[1].plot(t, est_n - fd, color="tab:red", lw=0.8, label="estimated - desired")
    axes[1].axvline(case.settle_s, color="grey", lw=0.6, ls=":")
    axes[1].set_ylabel("error (N)")
    axes[1].set_ylim(-25, 25)
    axes[1].legend(loc="lower right", fontsize=8)
    axes[2].plot(t, normal_err, color="tab:green", lw=0.8)
    axes[2].axvline(case.settle_s, color="grey", lw=0.6, ls=":")
    axes[2].set_ylabel("normal error (deg)")
    axes[2].set_xlabel("time (s); scored from the dotted line")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    js = out_dir / f"{name}.json"
    result = {**result, "plots": [str(png)]}
    js.write_text(json.dumps(result, indent=2) + "\n")
    return [str(png)], {"json": str(js), "png": str(png)}
