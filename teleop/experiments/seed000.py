"""`seed000-single-point` and `seed000-palpation`: paper 000's stiffness-estimation cases.

Single point: contact-stiffness estimation on the four materials of 000's Table 2.

For each material a block of it under the tool (the predefined contact point is the block's
centre): the slave descends until contact under 001's force controller (F/T-sensor feedback,
F_d = 10 N) and holds 10 N for `hold_s` (000: 20 s) while the EKF of 000 eq 1-8
(`haptics.stiffness_ekf`) estimates the contact stiffness from the joint positions and the
external joint torque (a joint-torque sensor with 0.05 N m noise). 000 Fig 5: the estimate
converges and orders the materials. The simulation's own contact stiffness is known for the
soft materials (pybullet's compliant contact, Hertz linearised at 5 mm; see scene/world.py), so
the estimate is also checked against it; wood is pybullet's rigid contact (no set stiffness).

Palpation (000 Fig 7): a forearm-like block under a constant 5 N press, its muscle switching
between relaxed (20 kPa) and contracted (120 kPa) every 6 s; the estimate follows each change and
returns on relaxation. The filter's random walk is wider here (1 % a tick) so it can follow.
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
from teleop.events import SetMaterial
from teleop.master.sources import WaypointPath
from teleop.session import Session

MATERIALS: tuple[str, ...] = ("wood", "silica_gel", "foam", "sponge")
DESIRED_FORCE_N = 10.0
SETTLE_S = 3.0


def _config(robot: str, material: str, force_n: float = DESIRED_FORCE_N) -> Config:
    base = Config(robot=RobotConfig(name=robot))
    hybrid = replace(
        base.teleop.controller.hybrid,
        desired_force_n=force_n,
        # Table I's eta = 0.13 is for metal: against a 561 N/m forearm in series with K = 1000 N/m
        # the force closes on F_d with a 14 s time constant; eta = 3 makes it ~0.6 s.
        integral_gain=3.0,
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


def _press_and_estimate(
    robot: RobotModel,
    config: Config,
    duration: float,
    ekf_config: EkfConfig,
    seed: int,
    schedule: Sequence[tuple[float, str]] = (),
) -> dict[str, np.ndarray]:
    """Descend onto the block, hold F_d, run the EKF from contact on; materials switch at the
    scheduled times. Returns the time series (t, k, k_std, force, true k)."""
    z = -config.scene.clearance_m  # the reference at the block's surface
    path = WaypointPath(np.array([0.0, duration]), np.array([[0.0, 0.0, z], [0.0, 0.0, z]]))
    rng = np.random.default_rng(seed)
    pending = sorted(schedule)
    material = config.scene.block_material
    data = robot.model.createData()
    steps = round(duration / config.scene.dt_s)
    t_est, k_est, k_std, forces, k_true = [], [], [], [], []
    state = None
    geometry = None
    with Session(config, source=path, robot=robot) as session:
        h = session.dt_s
        for _ in range(steps):
            while pending and pending[0][0] <= session.t_s:
                material = pending.pop(0)[1]
                session.command(SetMaterial("block", material))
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
            sim = simulated_stiffness_n_per_m(config, material, robot.tool_radius_m)
            k_true.append(np.nan if sim is None else sim)
    if state is None:
        raise RuntimeError(f"seed000 {material}: the tool never touched the block")
    return {
        "t_s": np.array(t_est),
        "k": np.array(k_est),
        "k_std": np.array(k_std),
        "force_n": np.array(forces),
        "k_true": np.array(k_true),
    }


def run_material(
    robot: RobotModel, robot_name: str, material: str, hold_s: float, seed: int = 0
) -> dict[str, Any]:
    """One material: descend, hold F_d, estimate; returns the row and its time series."""
    config = _config(robot_name, material)
    duration = SETTLE_S + hold_s
    series = _press_and_estimate(robot, config, duration, EkfConfig(), seed)
    t, k, k_std, f = series["t_s"], series["k"], series["k_std"], series["force_n"]
    final = float(np.median(k[t >= duration - 1.0]))
    within = np.abs(k - final) <= 0.1 * final
    # Converged: from the first time after which the estimate stays within 10 % of its final.
    outside = np.nonzero(~within)[0]
    converged_at = (
        float(t[outside[-1] + 1] - t[0]) if outside.size and outside[-1] + 1 < t.size else 0.0
    )
    hold = t >= SETTLE_S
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
    return {"row": row, "t_s": t, "k": k, "k_std": k_std}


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


PALPATION_FORCE_N = 5.0
PALPATION_PHASES: tuple[tuple[float, str], ...] = (
    (0.0, "forearm_relaxed"),
    (8.0, "forearm_contracted"),
    (14.0, "forearm_relaxed"),
    (20.0, "forearm_contracted"),
    (26.0, "forearm_relaxed"),
)
PALPATION_END_S = 32.0


def run_palpation(
    robot: str = "panda",
    phases: Sequence[tuple[float, str]] = PALPATION_PHASES,
    end_s: float = PALPATION_END_S,
    out_dir: Path | None = None,
) -> dict[str, Any]:
    """000 Fig 7: the stiffness estimate under a constant press while the muscle switches.

    Returns:
        {"phases": [{"start_s", "end_s", "material", "simulated_stiffness_n_per_m",
        "estimate_n_per_m" (median of the phase's last 2 s), "relative_error",
        "settle_s" (from the switch to within 20 % of the phase's stiffness)}], "follows": bool,
        "plots": [PATHS], ...}.
    """
    if not phases or phases[0][0] != 0.0 or end_s <= phases[-1][0]:
        raise ValueError("seed000-palpation: phases must start at 0 s and end before end_s")
    model = load_robot(RobotConfig(name=robot))
    config = _config(robot, phases[0][1], PALPATION_FORCE_N)
    series = _press_and_estimate(
        model, config, end_s, EkfConfig(k_walk=0.01), seed=7, schedule=list(phases[1:])
    )
    t, k = series["t_s"], series["k"]
    rows = []
    bounds = [*(p[0] for p in phases), end_s]
    for (start, material), end in zip(phases, bounds[1:], strict=True):
        sim = simulated_stiffness_n_per_m(config, material, model.tool_radius_m)
        in_phase = (t >= start) & (t < end)
        late = in_phase & (t >= end - 2.0)
        estimate = float(np.median(k[late]))
        close = in_phase & (np.abs(k - sim) <= 0.2 * sim)
        first = t[close][0] - start if close.any() else float("nan")
        rows.append(
            {
                "start_s": start,
                "end_s": end,
                "material": material,
                "simulated_stiffness_n_per_m": sim,
                "estimate_n_per_m": estimate,
                "relative_error": abs(estimate - sim) / sim,
                "settle_s": float(first),
            }
        )
    result: dict[str, Any] = {
        "experiment": "seed000-palpation",
        "robot": robot,
        "press_force_n": PALPATION_FORCE_N,
        "phases": rows,
        "follows": all(r["relative_error"] < 0.2 for r in rows[1:]),
        "plots": [],
    }
    if out_dir is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        out_dir.mkdir(parents=True, exist_ok=True)
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        ax.plot(t, k, lw=1.0, color="tab:red", label="EKF estimate")
        ax.fill_between(t, k - series["k_std"], k + series["k_std"], color="tab:red", alpha=0.2)
        ax.plot(t, series["k_true"], lw=1.0, ls="--", color="k", label="the simulation's")
        ax.set_ylabel("contact stiffness (N/m)")
        ax.set_title("seed000 palpation: relaxed / contracted forearm under a 5 N press")
        ax.legend(loc="upper left", fontsize=8)
        bx.plot(t, series["force_n"], lw=0.8, color="tab:blue")
        bx.axhline(PALPATION_FORCE_N, color="k", lw=0.6, ls="--")
        bx.set_ylabel("normal force (N)")
        bx.set_xlabel("time (s)")
        for a in (ax, bx):
            a.grid(alpha=0.3)
        fig.tight_layout()
        png = out_dir / "seed000-palpation.png"
        fig.savefig(png, dpi=110)
        plt.close(fig)
        result["plots"] = [str(png)]
        (out_dir / "seed000-palpation.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
