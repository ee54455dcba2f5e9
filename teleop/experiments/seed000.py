"""`seed000-single-point`: contact-stiffness estimation on the four materials of 000's Table 2.

For each material a block of it under the tool (the predefined contact point is the block's
centre): the slave descends until contact under 001's force controller (F/T-sensor feedback,
F_d = 10 N) and holds 10 N for `hold_s` (000: 20 s) while the EKF of 000 eq 1-8
(`haptics.stiffness_ekf`) estimates the contact stiffness from the joint positions and the
external joint torque (a joint-torque sensor with 0.05 N m noise). 000 Fig 5: the estimate
converges and orders the materials. The simulation's own contact stiffness is known for the
soft materials (pybullet's compliant contact, Hertz linearised at 5 mm; see scene/world.py), so
the estimate is also checked against it; wood is pybullet's rigid contact (no set stiffness).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from haptics.stiffness_ekf import ContactGeometry, EkfConfig, ekf_init, ekf_step
from scene.config import RobotConfig
from scene.materials import get_material, linearised_hertz_stiffness_n_per_m
from scene.robots import RobotModel, load_robot
from teleop.config import Config
from teleop.master.sources import WaypointPath
from teleop.session import Session

MATERIALS: tuple[str, ...] = ("wood", "silica_gel", "foam", "sponge")
DESIRED_FORCE_N = 10.0
SETTLE_S = 3.0


def _config(robot: str, material: str) -> Config:
    base = Config(robot=RobotConfig(name=robot))
    hybrid = replace(
        base.teleop.controller.hybrid,
        desired_force_n=DESIRED_FORCE_N,
        force_source="sensor",
        adjust_orientation=False,
        predict_profile=False,
    )
    controller = replace(base.teleop.controller, mode="hybrid_force", hybrid=hybrid)
    return replace(
        base,
        scene=replace(base.scene, block_material=material),
        teleop=replace(base.teleop, controller=controller),
    )


def simulated_stiffness_n_per_m(
    config: Config, material: str, tool_radius_m: float
) -> float | None:
    """The simulation's contact stiffness for a soft material (None: pybullet's rigid contact)."""
    m = get_material(material, config.scene.material_set)
    if not m.soft:
        return None
    return linearised_hertz_stiffness_n_per_m(
        m.effective_modulus_pa, tool_radius_m, config.scene.soft_contact_depth_m
    )


def run_material(
    robot: RobotModel, robot_name: str, material: str, hold_s: float, seed: int = 0
) -> dict[str, Any]:
    """One material: descend, hold F_d, estimate; returns the row and its time series."""
    config = _config(robot_name, material)
    z = -config.scene.clearance_m  # the reference at the block's surface
    duration = SETTLE_S + hold_s
    path = WaypointPath(np.array([0.0, duration]), np.array([[0.0, 0.0, z], [0.0, 0.0, z]]))
    ekf_config = EkfConfig()
    rng = np.random.default_rng(seed)
    data = robot.model.createData()
    steps = round(duration / config.scene.dt_s)
    t_est, k_est, k_std, forces = [], [], [], []
    state = None
    geometry = None
    with Session(config, source=path, robot=robot) as session:
        h = session.dt_s
        for _ in range(steps):
            snap = session.step(h)
            contact = snap.contact
            if geometry is None:
                if not (contact.in_contact and contact.normal_force_n > 0.5):
                    continue
                # The contact point: where the tool's centre is when the sphere first touches.
                n = np.array(contact.normal_world)
                geometry = ContactGeometry(
                    n, np.array(contact.point_world_m) + robot.tool_radius_m * n
                )
                state = ekf_init(snap.q_rad, snap.qd_rad_s, ekf_config)
            q_next, _ = session.world.joint_state()
            pin.computeJointJacobians(robot.model, data, q_next)
            pin.updateFramePlacements(robot.model, data)
            J = pin.getFrameJacobian(
                robot.model, data, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED
            )[:3]
            tau_ext = J.T @ contact.force_world_n + ekf_config.obs_tau_std_nm * rng.standard_normal(
                robot.nq
            )
            q_meas = q_next + ekf_config.obs_q_std_rad * rng.standard_normal(robot.nq)
            state = ekf_step(
                state, robot, data, snap.tau_nm, q_meas, tau_ext, geometry, ekf_config, h
            )
            t_est.append(snap.t_s + h)
            k_est.append(state.stiffness_n_per_m)
            k_std.append(state.stiffness_std_n_per_m)
            forces.append(contact.normal_force_n)
    if state is None:
        raise RuntimeError(f"seed000 {material}: the tool never touched the block")
    t = np.array(t_est)
    k = np.array(k_est)
    final = float(np.median(k[t >= duration - 1.0]))
    within = np.abs(k - final) <= 0.1 * final
    # Converged: from the first time after which the estimate stays within 10 % of its final.
    outside = np.nonzero(~within)[0]
    converged_at = (
        float(t[outside[-1] + 1] - t[0]) if outside.size and outside[-1] + 1 < t.size else 0.0
    )
    hold = t >= SETTLE_S
    f = np.array(forces)
    sim_k = simulated_stiffness_n_per_m(config, material, robot.tool_radius_m)
    row = {
        "material": material,
        "youngs_modulus_pa": get_material(material, config.scene.material_set).youngs_modulus_pa,
        "stiffness_n_per_m": final,
        "stiffness_std_n_per_m": float(k_std[-1]),
        "simulated_stiffness_n_per_m": sim_k,
        "relative_error": None if sim_k is None else abs(final - sim_k) / sim_k,
        "converged_s": converged_at,
        "force_n": {"median": float(np.median(f[hold])), "sd": float(np.std(f[hold]))},
    }
    return {"row": row, "t_s": t, "k": k, "k_std": np.array(k_std)}


def run_single_point(
    robot: str = "panda",
    materials: Sequence[str] = MATERIALS,
    hold_s: float = 20.0,
    out_dir: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Runs every material; writes seed000-single-point.json and .png to `out_dir`.

    Returns:
        {"materials": [ROW, ...], "ordered": bool, "order_by_estimate", "order_by_modulus",
        "plots": [PATHS], ...}.
    """
    if not hold_s > 0:
        raise ValueError(f"seed000-single-point: hold_s must be > 0, got {hold_s}")
    for name in materials:
        get_material(name)  # a bad name fails before any simulation
    model = load_robot(RobotConfig(name=robot))
    runs = []
    for i, name in enumerate(materials):
        runs.append(run_material(model, robot, name, hold_s, seed=i))
        if progress is not None:
            progress(i + 1, len(materials))
    rows = [r["row"] for r in runs]
    by_estimate = [r["material"] for r in sorted(rows, key=lambda r: -r["stiffness_n_per_m"])]
    by_modulus = [r["material"] for r in sorted(rows, key=lambda r: -r["youngs_modulus_pa"])]
    result: dict[str, Any] = {
        "experiment": "seed000-single-point",
        "robot": robot,
        "desired_force_n": DESIRED_FORCE_N,
        "hold_s": hold_s,
        "materials": rows,
        "order_by_estimate": by_estimate,
        "order_by_modulus": by_modulus,
        "ordered": by_estimate == by_modulus,
        "plots": [],
    }
    if out_dir is not None:
        result["plots"] = [_plot(runs, out_dir)]
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "seed000-single-point.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _plot(runs: list[dict[str, Any]], out_dir: Path) -> str:
    """000 Fig 5: each material's stiffness estimate over time, +- one sigma."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for r in runs:
        t, k, s = r["t_s"], r["k"], r["k_std"]
        line = ax.plot(t, k, lw=1.0, label=r["row"]["material"])[0]
        ax.fill_between(t, np.maximum(k - s, 1.0), k + s, color=line.get_color(), alpha=0.2)
        sim = r["row"]["simulated_stiffness_n_per_m"]
        if sim is not None:
            ax.axhline(sim, color=line.get_color(), lw=0.6, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("estimated contact stiffness (N/m)")
    ax.set_title("seed000 single point: EKF stiffness (dashed: the simulation's own)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = out_dir / "seed000-single-point.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
