"""`telehaptics bench --scan`: scan, reconstruction and index cost, query cost, and accuracy.

Per repeat: a 640 x 480 scan of the standard block scene, its reconstruction and the index
build, timed separately (medians over the repeats are the headline figures). Then, on the last
reconstruction: the per-tick query cost along the scripted press (the tool's own path), the
reconstruction's Chamfer and Hausdorff distance to the true boxes (where the scanner could see
them), and the force error of the same scripted press rendered on the reconstructed surface
against the press on the true one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from scene.config import RobotConfig, ScannerConfig
from scene.robots import RobotModel, load_robot
from scene.scanner import scan_world
from scene.scanning import (
    scan_scene,
    surface_error,
    surface_from_reconstruction,
    surface_from_world,
    workspace_box,
)
from scene.surface import ProxyState, proxy_step
from scene.world import PhysicsWorld
from teleop.config import Config
from teleop.session import Session


def _press(
    config: Config, surface: str, steps: int, robot: RobotModel
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(feedback (steps, 3), tool centres (steps, 3)) of the scripted press on one surface."""
    config = replace(config, scene=replace(config.scene, contact_surface=surface))
    with Session(config, robot=robot) as session:
        feedback, tool = np.zeros((steps, 3)), np.zeros((steps, 3))
        for i in range(steps):
            snap = session.step(session.dt_s)
            feedback[i], tool[i] = snap.feedback_force_n, snap.tool_world_m
    return feedback, tool


def _rms(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> float:
    """RMS of the vector difference."""
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def run_scan_bench(
    robot_name: str = "panda",
    repeats: int = 3,
    press_steps: int = 4000,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Runs the scan benchmark.

    Args:
        robot_name: the slave robot (it occludes the scan as it would a real one).
        repeats: scans to time (each with its own noise).
        press_steps: ticks of the scripted press compared on the two surfaces.
        progress: called with (done, total) after each part.

    Returns:
        The figures as plain data (see the module docstring and BENCHMARKS.md).
    """
    if repeats < 1 or press_steps < 100:
        raise ValueError(
            f"bench --scan: need repeats >= 1 and press steps >= 100, got "
            f"{repeats} and {press_steps}"
        )
    config = Config(robot=RobotConfig(name=robot_name))
    robot = load_robot(config.robot)
    total_parts = repeats + 4
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total_parts)

    runs: list[dict[str, Any]] = []  # one JSON record per repeat
    with PhysicsWorld(robot, config.scene) as world:
        for k in range(repeats):
            t0 = time.perf_counter()
            scan, rec = scan_scene(world, config.scene, k)
            t1 = time.perf_counter()
            index = surface_from_reconstruction(rec)
            t2 = time.perf_counter()
            runs.append(
                {
                    "scan_s": scan.scan_s,
                    "reconstruct_s": rec.timings_s["total"],
                    "index_s": t2 - t1,
                    "total_s": t2 - t0,
                    "points": int(scan.points_world_m.shape[0]),
                    "cloud_points": int(rec.cloud_m.shape[0]),
                    "triangles": int(rec.triangles.shape[0]),
                    "stages_s": rec.timings_s,
                }
            )
            tick()
        truth = surface_from_world(world)
        clean = ScannerConfig(noise_sigma0_m=0.0, noise_k_per_m=0.0)
        seen = scan_world(
            world.client,
            world.body_names,
            world.robot_body,
            clean,
            np.asarray(world.layout.block_center_m),
        ).points_world_m
        lo, hi = workspace_box(world, 0.0)
        seen = seen[np.all((seen >= lo) & (seen <= hi), axis=1)]
        error = surface_error(rec, truth, seen)
    tick()
    true_fb, tool = _press(config, "simulation", press_steps, robot)
    tick()
    prim_fb, _ = _press(config, "primitives", press_steps, robot)
    scan_fb, _ = _press(config, "scan", press_steps, robot)
    tick()
    # The per-tick query along the press's own path: the index alone, and the whole proxy step.
    query_ns, proxy_ns = [], []
    state = ProxyState()
    radius = robot.tool_radius_m
    for goal in tool:
        t0 = time.perf_counter_ns()
        index.closest(goal)
        t1 = time.perf_counter_ns()
        state, _ = proxy_step(index, state, goal, radius, config.scene.proxy_skin_m)
        t2 = time.perf_counter_ns()
        query_ns.append(t1 - t0)
        proxy_ns.append(t2 - t1)
    tick()
    q50, q99 = np.percentile(np.array(query_ns) * 1e-3, (50.0, 99.0))
    p50, p99 = np.percentile(np.array(proxy_ns) * 1e-3, (50.0, 99.0))

    def median(key: str) -> float:
        return float(np.median([r[key] for r in runs]))

    return {
        "robot": robot_name,
        "resolution_px": [config.scene.scanner.width_px, config.scene.scanner.height_px],
        "method": config.scene.reconstruction.method,
        "repeats": repeats,
        "points": int(np.median([r["points"] for r in runs])),
        "scan_s": median("scan_s"),
        "reconstruct_s": median("reconstruct_s"),
        "index_s": median("index_s"),
        "total_s": median("total_s"),
        "total_s_max": float(max(r["total_s"] for r in runs)),
        "query_us": {"p50": float(q50), "p99": float(q99)},
        "proxy_step_us": {
            "p50": float(p50),
            "p99": float(p99),
            "skipped_share": state.skipped / max(1, state.queries + state.skipped),
        },
        "chamfer_mm": 1e3 * error.chamfer_m,
        "hausdorff_mm": 1e3 * error.hausdorff_m,
        "accuracy_mm": {"mean": 1e3 * error.accuracy_mean_m, "max": 1e3 * error.accuracy_max_m},
        "completeness_mm": {
            "mean": 1e3 * error.completeness_mean_m,
            "max": 1e3 * error.completeness_max_m,
        },
        "press_force_rms_n": _rms(scan_fb, true_fb),
        "press_force_rms_vs_primitives_n": _rms(scan_fb, prim_fb),
        "press_force_rms_primitives_vs_simulation_n": _rms(prim_fb, true_fb),
        "press_peak_feedback_n": float(np.linalg.norm(true_fb, axis=1).max()),
        "press_steps": press_steps,
        "runs": runs,
    }


def scan_table(r: dict[str, Any]) -> str:
    """The human-readable form of `run_scan_bench`'s result."""
    q, p = r["query_us"], r["proxy_step_us"]
    return "\n".join(
        [
            f"scan bench: {r['robot']}, {r['resolution_px'][0]} x {r['resolution_px'][1]}, "
            f"{r['method']}, median of {r['repeats']}",
            f"  scan {r['scan_s']:.3f} s, reconstruct {r['reconstruct_s']:.3f} s, index "
            f"{1e3 * r['index_s']:.1f} ms: total {r['total_s']:.3f} s (max {r['total_s_max']:.3f})"
            f" for {r['points']} points",
            f"  query p50 {q['p50']:.1f} us, p99 {q['p99']:.1f} us; proxy step p50 "
            f"{p['p50']:.1f} us, p99 {p['p99']:.1f} us ({100 * p['skipped_share']:.0f} % skipped)",
            f"  Chamfer {r['chamfer_mm']:.3f} mm, Hausdorff {r['hausdorff_mm']:.1f} mm",
            f"  press on the scan vs the true block: feedback RMS {r['press_force_rms_n']:.3f} N "
            f"(vs the proxy on the true boxes {r['press_force_rms_vs_primitives_n']:.3f} N; "
            f"peak {r['press_peak_feedback_n']:.1f} N)",
        ]
    )
