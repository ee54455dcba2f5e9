"""`seed000-single-point` and `seed000-palpation`: paper 000's stiffness-estimation cases.

Single point: contact-stiffness estimation on the four materials of 000's Table 2.

For each material a block of it under the tool (the predefined contact point is the block's
centre): the slave descends until contact under 001's force controller (F/T-sensor feedback,
F_d = 10 N) and holds 10 N for `hold_s` (000: 20 s) while the EKF of 000 eq 1-8
(`haptics.stiffness_ekf`) estimates the contact stiffness from the joint positions and the
external joint torque (a joint-torque sensor with 0.05 N m noise). The EKF is not handed the
simulator's contact point or normal: the contact position is estimated from the robot's own
sensing (`haptics.estimation.contact_position`: the surface where the F/T sensor's force set
in, under the tool's centre by 000 eq 10 on the measured joints; the normal the force's
direction). 000 Fig 5: the estimate converges and orders the materials. The simulation's
contact law is known (issue 17's: Hertz on silica gel and foam, Kelvin-Voigt on sponge, rigid
on wood), so the estimate is also checked against the law's secant stiffness at the held force.

Palpation (000 Fig 7): a forearm-like block under a constant 5 N press, its muscle changing
between relaxed (20 kPa) and contracted (120 kPa) every 6 s, each change over 0.2 s; the
estimate follows each change and returns on relaxation. The filter's random walk is wider here
(1 % a tick) so it can follow. The press is held by 000 method (ii)'s force control, its gain
scheduled by the EKF's stiffness (`PALPATION_HYBRID`).
"""

from __future__ import annotations

import functools
import itertools
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from haptics.estimation.contact_position import (
    OnsetTracker,
    contact_position_m,
    tool_centre_m,
    track_onset,
)
from haptics.estimation.stiffness_ekf import (
    ContactGeometry,
    EkfConfig,
    EkfState,
    ekf_init,
    ekf_step,
)
from scene.config import SEED000_MATERIALS, RobotConfig
from scene.contact_laws import law_for
from scene.materials import Material, get_material
from scene.robots import RobotModel, load_robot
from teleop.config import FORCE_LAWS, Config
from teleop.events import SetMaterial
from teleop.master.sources import WaypointPath
from teleop.session import Session
from teleop.sweep.grid import Point
from teleop.sweep.runner import Progress, SweepStats, run_sweep

MATERIALS: tuple[str, ...] = SEED000_MATERIALS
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
    config: Config, material: str, tool_radius_m: float, force_n: float | None = None
) -> float | None:
    """The simulation's contact stiffness as the EKF's linear spring F = k d sees it (None for a
    rigid material): Kelvin-Voigt's k, or for a Hertz material (F = K d^1.5, the slave's truth
    since issue 17) its secant F / d = K^(2/3) F^(1/3) at the depth where it holds `force_n`
    (default: the controller's F_d). Not the EKF's own form: a nonlinear law read at the
    operating point."""
    return _material_stiffness_n_per_m(
        config, get_material(material, config.scene.material_set), tool_radius_m, force_n
    )


def _material_stiffness_n_per_m(
    config: Config, m: Material, tool_radius_m: float, force_n: float | None = None
) -> float | None:
    """`simulated_stiffness_n_per_m` of a material itself (e.g. one part way through a ramp)."""
    if not m.soft:
        return None
    law = law_for(m, tool_radius_m, config.scene.soft_contact_depth_m)
    if law.model != "hertz":
        return law.kv_stiffness_n_per_m
    f = config.teleop.controller.hybrid.desired_force_n if force_n is None else force_n
    depth_m = (f / law.hertz_gain) ** (2.0 / 3.0)
    return f / depth_m


def blend_materials(a: Material, b: Material, s: float) -> Material:
    """The material a fraction `s` in [0, 1] of the way from `a` to `b`: each mechanical
    property interpolated linearly (a muscle part way through contracting), `b`'s name."""
    if not 0.0 <= s <= 1.0:
        raise ValueError(f"blend_materials: s must be in [0, 1], got {s}")

    def mix(x: float, y: float) -> float:
        return x + s * (y - x)

    return replace(
        b,
        youngs_modulus_pa=mix(a.youngs_modulus_pa, b.youngs_modulus_pa),
        poisson_ratio=mix(a.poisson_ratio, b.poisson_ratio),
        friction_coefficient=mix(a.friction_coefficient, b.friction_coefficient),
        restitution=mix(a.restitution, b.restitution),
        damping_ratio=mix(a.damping_ratio, b.damping_ratio),
        effective_mass_kg=mix(a.effective_mass_kg, b.effective_mass_kg),
    )


def _ramp_fraction(elapsed_s: float, ramp_s: float) -> float:
    """How far a ramp of `ramp_s` is after `elapsed_s`: a smoothstep (no jump in the rate)."""
    if ramp_s <= 0.0:
        return 1.0
    x = min(1.0, max(0.0, elapsed_s / ramp_s))
    return x * x * (3.0 - 2.0 * x)


def _press_and_estimate(
    robot: RobotModel,
    config: Config,
    duration: float,
    ekf_config: EkfConfig,
    seed: int,
    schedule: Sequence[tuple[float, str]] = (),
    ramp_s: float = 0.0,
) -> dict[str, npt.NDArray[np.float64]]:
    """Descend onto the block, hold F_d, run the EKF from contact on; at the scheduled times the
    block's material changes to the next one over `ramp_s` (0: at once). Returns the time
    series (t, k, k_std, force, true k)."""
    z = -config.scene.clearance_m  # the reference at the block's surface
    path = WaypointPath(np.array([0.0, duration]), np.array([[0.0, 0.0, z], [0.0, 0.0, z]]))
    rng = np.random.default_rng(seed)
    pending = sorted(schedule)
    material = config.scene.block_material
    current = get_material(material, config.scene.material_set)
    ramp: tuple[float, Material, Material] | None = None  # (start, from, to)
    data = robot.model.createData()
    steps = round(duration / config.scene.dt_s)
    t_est, k_est, k_std, forces, k_true = [], [], [], [], []
    state: EkfState | None = None
    geometry: ContactGeometry | None = None
    onset = OnsetTracker()
    contact_m: list[npt.NDArray[np.float64]] = []
    with Session(config, source=path, robot=robot) as session:
        h = session.dt_s
        # The truth, for the record only: the block's top under the tool's centre (flat, +z).
        surface_truth_m = session.world.layout.block_top_z_m + robot.tool_radius_m
        for _ in range(steps):
            while pending and pending[0][0] <= session.t_s:
                start, material = pending.pop(0)
                ramp = (start, current, get_material(material, config.scene.material_set))
            if ramp is not None:
                s = _ramp_fraction(session.t_s - ramp[0], ramp_s)
                if s >= 1.0:  # the ramp's end: the named material, through the session
                    current, ramp = ramp[2], None
                    session.command(SetMaterial("block", material))
                else:  # part way: the simulated block's law (the truth) only
                    current = blend_materials(ramp[1], ramp[2], s)
                    session.world.set_material("block", current)
            snap = session.step(h)
            contact = snap.contact
            # The robot's own sensing at the tick's end: the encoders and the F/T sensor.
            q_next, _ = session.world.joint_state()
            q_meas = q_next + ekf_config.obs_q_std_rad * rng.standard_normal(robot.nq)
            sensed_n = np.asarray(contact.force_world_n, dtype=float)
            if geometry is None:
                # 000 estimates the contact position (not pybullet's point or normal): the
                # surface where the sensed force set in, under the tool's centre by eq 10.
                onset, geometry = track_onset(onset, tool_centre_m(robot, data, q_meas), sensed_n)
                if geometry is None:
                    continue
                state = ekf_init(snap.q_rad, snap.qd_rad_s, ekf_config)
            pin.computeJointJacobians(robot.model, data, q_next)
            pin.updateFramePlacements(robot.model, data)
            J = pin.getFrameJacobian(
                robot.model, data, robot.tool_frame_id, pin.LOCAL_WORLD_ALIGNED
            )[:3]
            tau_ext = J.T @ sensed_n + ekf_config.obs_tau_std_nm * rng.standard_normal(robot.nq)
            assert state is not None  # made with the geometry
            state = ekf_step(
                state, robot, data, snap.tau_nm, q_meas, tau_ext, geometry, ekf_config, h
            )
            t_est.append(snap.t_s + h)
            k_est.append(state.stiffness_n_per_m)
            k_std.append(state.stiffness_std_n_per_m)
            forces.append(contact.normal_force_n)
            contact_m.append(contact_position_m(robot, data, state, geometry))
            sim = _material_stiffness_n_per_m(config, current, robot.tool_radius_m)
            k_true.append(np.nan if sim is None else sim)
    if state is None or geometry is None:
        raise RuntimeError(f"seed000 {material}: the tool never touched the block")
    return {
        "t_s": np.array(t_est),
        "k": np.array(k_est),
        "k_std": np.array(k_std),
        "force_n": np.array(forces),
        "k_true": np.array(k_true),
        # The estimated geometry (the tool's centre at the onset, the first force's direction),
        # the EKF's contact position each tick (eq 10 at mu_q: the sphere's point on the pressed
        # surface, (N, 3)), and the truth's surface height for the tool's centre (the block's
        # top + the radius; its normal is +z).
        "surface_point_m": geometry.point_m,
        "normal": geometry.normal,
        "contact_point_m": np.array(contact_m),
        "surface_truth_z_m": np.array([surface_truth_m]),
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
        "limit_cycle": force_oscillation(f[hold], config.scene.dt_s),
        "contact_position": _contact_position_row(series, robot.tool_radius_m, hold),
    }
    return {"row": row, "t_s": t, "k": k, "k_std": k_std}


def _contact_position_row(
    series: dict[str, npt.NDArray[np.float64]], tool_radius_m: float, hold: npt.NDArray[np.bool_]
) -> dict[str, float]:
    """The contact position 000 estimates, against the truth's block: the estimated surface's
    height error (the tool's centre at the onset, less the block's top + radius), the estimated
    normal's tilt from the block's +z, and the EKF's contact position (eq 10 at mu_q) as a depth
    under the block's top over the hold (median)."""
    top_m = float(series["surface_truth_z_m"][0])
    n_z = min(1.0, max(-1.0, float(series["normal"][2])))
    return {
        "surface_error_m": float(series["surface_point_m"][2]) - top_m,
        "normal_tilt_deg": float(np.degrees(np.arccos(n_z))),
        "contact_depth_m": top_m
        - tool_radius_m
        - float(np.median(series["contact_point_m"][hold, 2])),
    }


def force_oscillation(force_n: npt.NDArray[np.float64], dt_s: float) -> dict[str, float]:
    """The hold's dominant oscillation: its frequency (the largest peak of the detrended force's
    spectrum), amplitude (half the 1st-99th percentile range) and the force's min and max."""
    x = np.asarray(force_n, dtype=float)
    if x.size < 16:
        return {"frequency_hz": float("nan"), "amplitude_n": 0.0, "min_n": 0.0, "max_n": 0.0}
    spectrum = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(x.size)))
    freqs = np.fft.rfftfreq(x.size, dt_s)
    peak = int(np.argmax(spectrum[1:])) + 1
    lo, hi = np.percentile(x, (1.0, 99.0))
    return {
        "frequency_hz": float(freqs[peak]),
        "amplitude_n": float(0.5 * (hi - lo)),
        "min_n": float(x.min()),
        "max_n": float(x.max()),
    }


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


def format_single_point_table(r: dict[str, Any]) -> str:
    """The table `telehaptics experiment seed000-single-point` prints.

    Args:
        r: what `run_single_point` returned (or its JSON read back).

    Returns:
        The table, one line per material, then the plots written.
    """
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
        cycle = row.get("limit_cycle")
        if cycle and cycle["amplitude_n"] > 0.5:
            lines.append(
                f"    force oscillates: {cycle['frequency_hz']:.1f} Hz, amplitude "
                f"{cycle['amplitude_n']:.2f} N ({cycle['min_n']:.1f}-{cycle['max_n']:.1f} N)"
            )
    lines.append(f"  ordered by stiffness as by modulus: {r['ordered']}")
    lines += [f"  wrote {path}" for path in r.get("plots", [])]
    return "\n".join(lines)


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
# A muscle contracts or relaxes over 0.1-0.3 s (issue 18): each change ramps the block's material
# over this time, under the force controller's constant press (an instant switch at constant
# depth spiked the force to 30 N, six times the press).
PALPATION_RAMP_S = 0.2
# The press's force loop: 000 method (ii)'s force control on the measured force with its gain
# scheduled by the EKF's stiffness (eq 9 at rest, F_p = K_+ x~ with eq 8's K_+, inverted: the
# demand moves e += (T / tau) (F_d - F) / k_eff, `force_laws.gape_step`, k_eff = K_+ in series
# with the joint loop's stiffness), the F/T sensor's force and the EKF's K_+ from the joints and
# the torques. Holding 5 N while the muscle stiffens 6x over 0.2 s takes the depth back ~6 mm at
# up to ~47 mm/s, so the demand's speed limit is 0.1 m/s (the default 0.02 m/s held the
# contraction's peak at 18.4 N). On the test schedule (3 s relaxed, 2 s contracted, 2 s
# relaxed) tau = 8 / 5 / 4 ms peaked at 6.50 / 6.25 / 6.14 N (20 / 10 ms, with 001's normal
# prediction still on: 9.2 / 6.7 N); 5 ms kept (T / tau = 0.8, off the 4 ms period's dead-beat).
# What is left is the joint loop's lag (15 Hz), which this law does not model (a 25 Hz joint
# loop, not kept: 5.78 N). The schedule itself matters less than the loop's speed: the gain
# frozen at the contracted muscle's 3000 N/m peaks at 7.36 N, frozen at the relaxed 561 N/m at
# 6.20 N (scheduled: 6.25 N; the 6x gain on the contracted muscle stayed stable here). The normal
# stays -z (000 presses along z; 001's normal prediction read the slip after an instant switch
# as a tilt and held 6 N).
PALPATION_HYBRID: dict[str, Any] = {
    "force_law": "gape",
    "gape_time_constant_s": 0.005,
    "max_amendment_speed_m_s": 0.1,
    "normal_smoothing": 0.0,
}
# The band the press is to hold: a phase's time over 1.1 x the press is reported with its peak.
PALPATION_BAND = 1.1


def _palpation_config(robot: str, material: str) -> Config:
    """The palpation's press: `_config` at 5 N with `PALPATION_HYBRID`'s force loop."""
    base = _config(robot, material, PALPATION_FORCE_N)
    hybrid = replace(base.teleop.controller.hybrid, **PALPATION_HYBRID)
    controller = replace(base.teleop.controller, hybrid=hybrid)
    return replace(base, teleop=replace(base.teleop, controller=controller))


def run_palpation(
    robot: str = "panda",
    phases: Sequence[tuple[float, str]] = PALPATION_PHASES,
    end_s: float = PALPATION_END_S,
    out_dir: Path | None = None,
    ramp_s: float = PALPATION_RAMP_S,
) -> dict[str, Any]:
    """000 Fig 7: the stiffness estimate under a constant press while the muscle changes, each
    change ramped over `ramp_s` (0: an instant switch).

    Returns:
        {"phases": [{"start_s", "end_s", "material", "simulated_stiffness_n_per_m",
        "estimate_n_per_m" (median of the phase's last 2 s), "relative_error",
        "settle_s" (from the change's start to within 20 % of the phase's stiffness),
        "peak_force_n" (the phase's largest contact force), "time_over_band_s" (its time over
        `PALPATION_BAND` x the press)}], "follows": bool, "ramp_s", "band_n",
        "plots": [PATHS], ...}.
    """
    if not phases or phases[0][0] != 0.0 or end_s <= phases[-1][0]:
        raise ValueError("seed000-palpation: phases must start at 0 s and end before end_s")
    shortest_s = min(
        (later[0] - earlier[0] for earlier, later in itertools.pairwise(phases)), default=end_s
    )
    if not 0.0 <= ramp_s < shortest_s:
        raise ValueError(
            f"seed000-palpation: ramp_s={ramp_s} must be >= 0 and shorter than every phase"
        )
    model = load_robot(RobotConfig(name=robot))
    config = _palpation_config(robot, phases[0][1])
    series = _press_and_estimate(
        model,
        config,
        end_s,
        EkfConfig(k_walk=0.01),
        seed=7,
        schedule=list(phases[1:]),
        ramp_s=ramp_s,
    )
    t, k = series["t_s"], series["k"]
    rows: list[dict[str, Any]] = []
    bounds = [*(p[0] for p in phases), end_s]
    band_n = PALPATION_BAND * PALPATION_FORCE_N
    for (start, material), end in zip(phases, bounds[1:], strict=True):
        sim = simulated_stiffness_n_per_m(config, material, model.tool_radius_m)
        assert sim is not None, f"seed000-palpation: {material} is not a soft material"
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
                "peak_force_n": float(series["force_n"][in_phase].max(initial=0.0)),
                "time_over_band_s": float(np.count_nonzero(series["force_n"][in_phase] > band_n))
                * config.scene.dt_s,
            }
        )
    result: dict[str, Any] = {
        "experiment": "seed000-palpation",
        "robot": robot,
        "press_force_n": PALPATION_FORCE_N,
        "ramp_s": ramp_s,
        "band_n": band_n,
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


def format_palpation_table(result: dict[str, Any]) -> str:
    """The table `telehaptics experiment seed000-palpation` prints.

    Args:
        result: what `run_palpation` returned (or its JSON read back).

    Returns:
        The table, one line per phase, then the plots written.
    """
    rows = [f"experiment seed000-palpation: {result['robot']}, {result['press_force_n']:g} N"]
    for ph in result["phases"]:
        rows.append(
            f"  {ph['start_s']:5.1f}-{ph['end_s']:5.1f} s {ph['material']:<20} k sim "
            f"{ph['simulated_stiffness_n_per_m']:7.0f}  est {ph['estimate_n_per_m']:7.0f} N/m"
            f"  ({100 * ph['relative_error']:.1f} %, within 20 % after {ph['settle_s']:.3f} s)"
            f"  peak {ph['peak_force_n']:.2f} N, {ph['time_over_band_s']:.3f} s over "
            f"{result['band_n']:g} N"
        )
    rows.append(f"  the estimate follows every change: {result['follows']}")
    rows += [f"  wrote {path}" for path in result["plots"]]
    return "\n".join(rows)


# -- seed000-continuous ------------------------------------------------------------------------

# 000 Table 3 as printed: subject -> method -> (F_des 5 N: wood, silica gel, foam, sponge; then
# F_des 15 N: the same), "median +- SD". "Ours" is 000's MPC.
_TABLE3_TEXT = """
S1 GaPE 4.87±0.29 4.88±0.29 4.91±0.24 4.87±0.38 14.67±0.94 14.69±0.83 14.75±0.42 14.68±0.80
S1 CFE 4.87±0.34 4.85±0.22 4.92±0.20 4.97±0.31 14.69±0.99 14.65±0.34 14.76±0.34 14.67±0.70
S1 Ours 4.96±0.32 4.96±0.29 4.99±0.27 4.96±0.34 14.96±1.02 14.95±0.53 15.03±0.46 14.91±0.78
S2 GaPE 4.87±0.31 4.88±0.25 4.91±0.21 4.86±0.33 14.68±0.92 14.68±0.59 14.74±0.48 14.69±0.80
S2 CFE 4.87±0.30 4.87±0.24 4.91±0.21 4.87±0.33 14.69±0.92 14.66±0.31 14.76±0.30 14.67±0.62
S2 Ours 4.97±0.33 4.97±0.30 5.00±0.22 4.97±0.34 14.97±0.97 14.96±0.45 15.01±0.44 14.95±0.82
S3 GaPE 4.88±0.38 4.88±0.28 4.93±0.23 4.86±0.35 14.70±0.93 14.70±0.44 14.75±0.37 14.66±0.80
S3 CFE 4.88±0.35 4.87±0.22 4.93±0.19 4.85±0.33 14.68±0.89 14.66±0.33 14.76±0.38 14.68±0.69
S3 Ours 4.97±0.35 4.96±0.31 5.01±0.29 4.93±0.37 14.96±1.08 14.96±0.46 15.02±0.42 14.95±0.73
S4 GaPE 4.88±0.38 4.88±0.31 4.93±0.24 4.85±0.36 14.70±0.94 14.68±0.63 14.76±0.43 14.66±0.80
S4 CFE 4.89±0.40 4.87±0.26 4.92±0.19 4.86±0.32 14.70±0.94 14.66±0.34 14.74±0.36 14.66±0.64
S4 Ours 4.97±0.33 4.98±0.29 5.00±0.22 4.96±0.33 14.97±0.93 14.97±0.54 15.02±0.40 14.95±0.87
"""
_METHOD_OF_PAPER = {"GaPE": "gape", "CFE": "cfe", "Ours": "mpc"}


def paper_table3() -> list[dict[str, Any]]:
    """000 Table 3 averaged over its four subjects: method, material, F_des, median, SD."""
    cells: dict[tuple[str, str, float], list[tuple[float, float]]] = {}
    for line in _TABLE3_TEXT.strip().splitlines():
        _, method, *values = line.split()
        for i, value in enumerate(values):
            median, sd = (float(v) for v in value.split("±"))
            key = (_METHOD_OF_PAPER[method], MATERIALS[i % 4], 5.0 if i < 4 else 15.0)
            cells.setdefault(key, []).append((median, sd))
    return [
        {
            "method": m,
            "material": mat,
            "f_des_n": f,
            "median_n": float(np.mean([c[0] for c in v])),
            "sd_n": float(np.mean([c[1] for c in v])),
        }
        for (m, mat, f), v in cells.items()
    ]


METHODS = tuple(law for law in FORCE_LAWS if law != "impedance")  # 000's MPC, its baselines
CONTINUOUS_FORCES_N = (5.0, 10.0, 15.0)
CROSS_SPEED_M_S = 0.02
CROSS_SCALE = 2.5
_EDGE_Y_M = 0.12  # the traverse runs from -12 to +12 cm across the slabs (they span +-15 cm)


# Each law's own gain, tuned alike: one crossing at 10 N per value, the lowest mean force error
# (lost contact counted) kept. GaPE's and CFE's time constant over 6, 12, 25, 50 ms (mean error
# GaPE 0.42 / 0.37 / 0.41 / 0.42 N, CFE 0.35 / 0.38 / 0.51 / 0.62 N); the MPC's inner-loop
# model: the first-order lag at 4, 8, 15 Hz (0.68 / 0.60 / 0.58 N, max fluctuation 8.6 / 7.9 /
# 8.5 N, wood SD 1.15 N) or the second-order joint loop (0.60 N, 5.8 N, wood SD 0.13 N): kept on
# the fluctuation and SD (000's own metrics), 0.02 N of mean error behind the 15 Hz lag.
TUNED_HYBRID: dict[str, dict[str, Any]] = {
    "gape": {"gape_time_constant_s": 0.012},
    "cfe": {"cfe_time_constant_s": 0.006},
    "mpc": {},
}
# Then (after the normal prediction was switched off, fd169cd) the MPC's offset-free model:
# disturbance gain 0 / 0.15 / 0.3 at 5 and 15 N, one crossing each: mean error 0.87 / 0.37 /
# 0.36 N and 2.13 / 0.74 / 0.72 N, max fluctuation 4.17 / 2.03 / 2.39 N and 8.66 / 3.35 / 3.19
# N (kept: 0.3). Without it the EKF's estimate, left at its cap after the wood, had the model
# call the sponge rigid and nothing integrated the miss (sponge 3.2 N at 5 N, 8.7 N at 15 N).
# Its cost: wood's SD at 5 N 0.31 -> 1.16 N. The speed weight x10 / x100 moved <= 0.1 N.
# Then (issue 18, the EKF reading each slab, 2f9a38f) the model's stiffness at the edges, partial
# crossings to y = -5 cm (wood|gel), 5 N, runs 0-7, max |F - F_des| there: the EKF's k 4.41 /
# 5.87 / 5.95 / 4.61 (runs 0-3); the stiffer of it and the named material's tangent 1.67 / 4.22
# / 1.81 / 5.28 / 4.70 / 2.14 / 8.44 / 1.44; with the force's rate as the depth rate 1.19 / 1.54
# / 1.58 / 4.02 / 3.78 / 1.67 / 4.56 / 1.64; with the stiffest material of the last 25 periods
# 1.11 / 0.79 / 0.86 / 2.96 / 2.28 / 0.44 / 0.46 / 0.90 (runs 3, 4, the step up onto the gel:
# F_z is held at 5.0-5.75 N, the rest is the gel's side pushing against the traverse).
# Then (issue 18, with the soft speed bound) the surface's rate in the model, partial crossings
# foam|sponge at 15 N (seeds 0 / 1, y 5-11.5 cm: F_z SD past 8.75 cm) and wood|gel at 5 N (runs
# 0-3, y -10 to -5 cm: max |F_z - F_des| within 1 cm of the edge): none 1.28 / 1.27 N and 1.11 /
# 0.79 / 0.86 / 0.75 N. Without the loop's lead of 2 zeta v / w: both sides, gain 0.2, 0.86 /
# 0.82 and 1.99 / 1.52 / 1.66 / 2.44; receding only, gain 0.1, 0.87 / 0.83 and 1.33 / 1.08 /
# 1.18 / 1.81; 0.05, 0.88 / 0.88 and 1.09 / 1.00 / 1.10 / 0.74. With the lead, gain 0.05 / 0.1:
# 0.59 / 0.45 and 0.47 / 0.45 N, but wood|gel 2.25-4.39 / 2.55-6.82 N; the rigid model left
# still (kept, gain 0.1): wood|gel as without the rate, foam|sponge 0.47 / 0.45 N.
TUNED_MPC: dict[str, Any] = {
    "inner_loop_model": "second_order",
    "disturbance_gain": 0.3,
    "model_stiffness": "stiffer",
    "depth_rate_source": "force",
    "material_memory_periods": 25,
    "surface_rate_gain": 0.1,
}


# The laws' speed bound on the demand rises on soft materials (every law alike): to the speed at
# which the named material's Hertz tangent at F_d gives this force rate, the rate the 0.02 m/s
# bound gives on the softest Hertz slab (silica gel at 5 N: 0.02 x 17.2 kN/m), up to 0.1 m/s.
# So only the sponge's rises (its tangent is 0.95-1.37 kN/m). At 0.02 m/s the tool rolling off
# the foam's corner into the sponge could not sink as fast as the corner fell away: sponge F_z SD
# at 15 N, runs 0-3, GaPE 2.11 -> 0.54, CFE 2.18 -> 0.77, the MPC 2.29 -> 1.18 N; it costs CFE
# at 5 N (0.18 -> 0.63 N). Kept for every law alike, not chosen per law and force.
SOFT_FORCE_RATE_N_S = 344.0

# Each run's slabs differ from the nominal ones by more than sensor noise (issue 18): every slab's
# Young's modulus is its material's times a log-uniform factor in [1/1.25, 1.25] (a batch-to-batch
# spread of soft materials and of wood across the grain), and its top face is raised or lowered
# by up to 2 mm (uniform; cut and placed by hand). Run r draws from seed (SLAB_DRAW_SEED, r).
SLAB_MODULUS_SPREAD = 1.25
SLAB_HEIGHT_SPREAD_M = 0.002
SLAB_DRAW_SEED = 18


def slab_draw(run: int, n_slabs: int = len(SEED000_MATERIALS)) -> dict[str, tuple[float, ...]]:
    """Run `run`'s slab variation: {"slab_modulus_factors", "slab_top_offsets_m"} (one each)."""
    rng = np.random.default_rng((SLAB_DRAW_SEED, run))
    spread = np.log(SLAB_MODULUS_SPREAD)
    factors = np.exp(rng.uniform(-spread, spread, n_slabs))
    offsets = rng.uniform(-SLAB_HEIGHT_SPREAD_M, SLAB_HEIGHT_SPREAD_M, n_slabs)
    return {
        "slab_modulus_factors": tuple(float(f) for f in factors),
        "slab_top_offsets_m": tuple(float(o) for o in offsets),
    }


def _continuous_config(
    robot: str,
    method: str,
    force_n: float,
    max_force_n: float,
    slabs: dict[str, tuple[float, ...]] | None = None,
    soft_force_rate_n_s: float = SOFT_FORCE_RATE_N_S,
) -> Config:
    base = Config(robot=RobotConfig(name=robot))
    hybrid = replace(
        base.teleop.controller.hybrid,
        desired_force_n=force_n,
        force_source="sensor",
        adjust_orientation=False,
        predict_profile=False,
        force_law=method,
        integral_gain=3.0,
        # 000 presses along z on flat slabs (force control along z, impedance along y): 001's
        # normal prediction (eq 34-37) is off, as its profile and orientation are. Left on, it
        # read the tool sinking into the sponge past the foam's edge as a normal tilted 50 deg
        # toward the foam (eq 35 strips the force's part along the motion, and the motion was
        # half into the surface), and x_d = x_r + e s_n held the tool back on the foam's edge
        # by e sin(50 deg): the crossing stuck at the junction (force 21 N > F_max).
        normal_smoothing=0.0,
        soft_force_rate_n_s=soft_force_rate_n_s,
        **TUNED_HYBRID.get(method, {}),
    )
    controller = replace(base.teleop.controller, mode="hybrid_force", hybrid=hybrid)
    # The Omega.3's +-55 mm in y cannot span the +-12 cm traverse: the mapping scales it.
    mapping = replace(base.teleop.mapping, scale=CROSS_SCALE)
    return replace(
        base,
        scene=replace(
            base.scene,
            preset="slabs",
            slab_modulus_factors=slabs["slab_modulus_factors"] if slabs else (),
            slab_top_offsets_m=slabs["slab_top_offsets_m"] if slabs else (),
        ),
        teleop=replace(base.teleop, controller=controller, mapping=mapping),
    )


def run_crossing(
    robot: RobotModel,
    robot_name: str,
    method: str,
    force_n: float,
    seed: int = 0,
    start_y_m: float = -_EDGE_Y_M,
    end_y_m: float = _EDGE_Y_M,
    max_force_n: float = 25.0,
    vary_slabs: bool = True,
    soft_force_rate_n_s: float = SOFT_FORCE_RATE_N_S,
) -> dict[str, Any]:
    """One traverse across the slabs at F_des with one method; the time series and the slabs
    (with `vary_slabs`, run `seed`'s drawn moduli and heights: `slab_draw`; with
    `soft_force_rate_n_s` 0, the speed bound of every material is the approach's)."""
    draw = slab_draw(seed) if vary_slabs else None
    config = _continuous_config(robot_name, method, force_n, max_force_n, draw, soft_force_rate_n_s)
    z = -config.scene.clearance_m
    settle = 4.0
    travel = abs(end_y_m - start_y_m) / CROSS_SPEED_M_S
    times = np.array([0.0, 2.0, settle, settle + travel])
    points = np.array([[0, 0, z], [0, start_y_m, z], [0, start_y_m, z], [0, end_y_m, z]])
    path = WaypointPath(times, points / CROSS_SCALE, blend="linear")  # in the master frame
    steps = round(times[-1] / config.scene.dt_s)
    t, y, f, body = np.zeros(steps), np.zeros(steps), np.zeros(steps), []
    # 000 reports the force "along the z-axis" from the robot's F/T sensor (sec 4.2.2, eq 17):
    # the contact force's world z, kept beside |F_n|, which also counts a slab side's push.
    f_z = np.zeros(steps)
    stiffness = np.full(steps, np.nan)
    with Session(config, source=path, robot=robot) as session:
        estimator = session.contact_estimator
        if estimator is not None:
            estimator.rng = np.random.default_rng(seed)
            estimator.mpc.config = replace(
                estimator.mpc.config, max_force_n=max_force_n, **TUNED_MPC
            )
        for i in range(steps):
            snap = session.step(session.dt_s)
            t[i], y[i] = snap.t_s, snap.tool_world_m[1]
            f[i] = snap.contact.normal_force_n
            f_z[i] = snap.contact.force_world_n[2]
            body.append(snap.contact.body)
            if estimator is not None and estimator.state is not None:
                stiffness[i] = estimator.state.stiffness_n_per_m
        solve_us = list(estimator.mpc.solve_us) if estimator is not None else []
        slabs = [
            (o.name, o.center_m[1], o.half_extents_m[1], o.material.name)
            for o in session.world.objects.values()
            if o.name.startswith("slab_")
        ]
    return {
        "t_s": t,
        "y_m": y,
        "force_n": f,
        "force_z_n": f_z,
        "body": body,
        "stiffness": stiffness,
        "settle_s": settle,
        "slabs": slabs,
        "slab_draw": draw,
        "solve_us": solve_us,
    }


def _segments(
    run: dict[str, Any], margin_m: float = 0.0125, key: str = "force_n"
) -> dict[str, npt.NDArray[np.float64]]:
    """Per material, the forces (`key`: "force_n" |F_n| or "force_z_n" F_z) while the tool is
    over the slab's middle (away from edges)."""
    out = {}
    moving = run["t_s"] >= run["settle_s"]
    for _, cy, hy, material in run["slabs"]:
        inside = moving & (np.abs(run["y_m"] - cy) <= hy - margin_m)
        out[material] = run[key][inside]
    return out


def _crossing_fluctuation(
    run: dict[str, Any], force_n: float, window_m: float = 0.01, key: str = "force_n"
) -> float:
    """The largest |F - F_des| (`key` as `_segments`) within +-1 cm of the boundaries."""
    moving = run["t_s"] >= run["settle_s"]
    edges = sorted({cy + hy for _, cy, hy, _ in run["slabs"]})[:-1]
    worst = 0.0
    for edge in edges:
        near = moving & (np.abs(run["y_m"] - edge) <= window_m)
        if near.any():
            worst = max(worst, float(np.abs(run[key][near] - force_n).max()))
    return worst


CROSSING_TASK = "teleop.experiments.seed000:crossing_point"
CONTINUOUS_BACKENDS: tuple[str, ...] = ("ray", "serial")


@functools.lru_cache(maxsize=4)
def _robot_model(name: str) -> RobotModel:
    """The robot, loaded once per process: the serial loop shares one model across its crossings
    as the loop before the sweep runner did, and each Ray worker keeps one for its tasks."""
    return load_robot(RobotConfig(name=name))


def crossing_point(point: Point) -> dict[str, Any]:
    """One (method, force, run) crossing as a sweep task: {"run": `run_crossing`'s dict}.

    Args:
        point: {"robot", "method", "f_des_n", "seed" (the run's index), "start_y_m", "end_y_m",
            "vary_slabs" (draw the run's slabs; absent: True)}.

    Returns:
        The crossing's time series and slabs (arrays, not JSON: nothing is cached).
    """
    robot = str(point["robot"])
    run = run_crossing(
        _robot_model(robot),
        robot,
        str(point["method"]),
        float(point["f_des_n"]),
        seed=int(point["seed"]),
        start_y_m=float(point["start_y_m"]),
        end_y_m=float(point["end_y_m"]),
        vary_slabs=bool(point.get("vary_slabs", True)),
    )
    return {"run": run}


def crossing_points(
    robot: str,
    methods: Sequence[str],
    forces_n: Sequence[float],
    runs: int,
    span_m: float,
    vary_slabs: bool = True,
) -> list[Point]:
    """The crossings in `run_continuous`'s order (method, force, run); run r uses seed r (its
    EKF noise and, with `vary_slabs`, its slabs: every method meets the same slabs in run r)."""
    return [
        {
            "robot": robot,
            "method": method,
            "f_des_n": float(f_des),
            "seed": r,
            "start_y_m": -span_m,
            "end_y_m": span_m,
            "vary_slabs": vary_slabs,
        }
        for method in methods
        for f_des in forces_n
        for r in range(runs)
    ]


def sweep_crossings(
    points: Sequence[Point],
    backend: str = "serial",
    workers: int | None = None,
    address: str | None = None,
    progress: Progress | None = None,
) -> tuple[list[dict[str, Any]], SweepStats]:
    """Runs the crossings through the sweep runner, one point (a Ray task) per crossing.

    Args:
        points: `crossing_points`' crossings.
        backend: "ray" or "serial" (the runner's backends).
        workers: the local Ray cluster's CPUs (default: the machine's cores).
        address: a running Ray cluster to join instead.
        progress: called with (crossings done, crossings in all) as results arrive.

    Returns:
        (each crossing's `run_crossing` dict in point order, what the sweep did). Nothing is
        cached: a crossing is arrays of 10^4 ticks, and a rerun gives the same ones.
    """
    if backend not in CONTINUOUS_BACKENDS:
        raise ValueError(
            f"seed000-continuous: backend {backend!r}; use one of {', '.join(CONTINUOUS_BACKENDS)}"
        )
    rows, stats = run_sweep(
        CROSSING_TASK, points, None, backend, workers or os.cpu_count() or 1, address, progress
    )
    return [r["run"] for r in rows], stats


def run_continuous(
    robot: str = "panda",
    methods: Sequence[str] = METHODS,
    forces_n: Sequence[float] = CONTINUOUS_FORCES_N,
    runs: int = 4,
    out_dir: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    span_m: float = _EDGE_Y_M,
    backend: str = "serial",
    workers: int | None = None,
    address: str | None = None,
    vary_slabs: bool = True,
) -> dict[str, Any]:
    """000 sec 4.2.2: the four slabs crossed at each F_des by each method, `runs` times.

    With `vary_slabs` (the default) run r's slabs carry `slab_draw(r)`'s moduli and heights,
    the same for every method; without, every run crosses the nominal slabs.

    Each (method, force, run) crossing is one point of the sweep runner (`sweep_crossings`):
    with backend "ray" one Ray task (a local cluster of `workers` CPUs, or `address`), with
    "serial" the runner's loop in this process; the result is the same for either (the
    crossings' seeds are their run indices), but for "sweep", what the runner did.

    Returns:
        {"table3": [{"method", "material", "f_des_n", "median_n", "sd_n", "mean_error_n",
        "lost_contact_share", "median_z_n", "sd_z_n"}], "paper_table3",
        "max_fluctuation_n": {METHOD: N},
        "max_impact_n": {METHOD: N} (the run's peak force, the approach's impact included),
        "approach_peak_n": {METHOD: N}, "traverse_peak_n": {METHOD: N} (the peak while crossing,
        000's cross-material impacts), "avg_force_error_n": {METHOD: N} (lost contact counted
        as |F_des|), "per_force": {F_DES: {METHOD: {"mean_error_n", "max_fluctuation_n", "sd_n"
        (the worst material's), "lost_contact_share", "mean_error_z_n", "max_fluctuation_z_n",
        "sd_z_n" (the same on the contact force's z, the force 000 records), "traverse_peak_n"}}},
        "max_impact_reduction", "avg_force_error_reduction" (against the better baseline at each
        force, averaged), "force_error_reduction_per_force",
        "traverse_impact_reduction_per_force", "mpc_solve_us": {"p50", "p99"}, "sweep": {"backend",
        "workers", "crossings", "startup_s", "compute_s", "runs_per_s"}, "plots": [PATHS]};
        reductions are fractions of the better baseline's.
    """
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"seed000-continuous: method {m!r}; use one of {', '.join(METHODS)}")
    if runs < 1:
        raise ValueError(f"seed000-continuous: runs must be >= 1, got {runs}")
    if backend not in CONTINUOUS_BACKENDS:
        raise ValueError(
            f"seed000-continuous: backend {backend!r}; use one of {', '.join(CONTINUOUS_BACKENDS)}"
        )
    crossings, stats = sweep_crossings(
        crossing_points(robot, methods, forces_n, runs, span_m, vary_slabs),
        backend,
        workers,
        address,
        progress,
    )
    next_crossing = iter(crossings)
    table: list[dict[str, Any]] = []  # Table 3's rows
    fluct: dict[str, float] = {}
    impact: dict[str, float] = {}
    approach: dict[str, float] = {}
    traverse: dict[str, float] = {}
    error: dict[str, list[float]] = {}
    per_force: dict[str, dict[str, dict[str, float]]] = {}
    solve: list[float] = []
    traces: dict[tuple[str, float], dict[str, Any]] = {}
    for method in methods:
        for f_des in forces_n:
            per_material: dict[str, list[npt.NDArray[np.float64]]] = {}
            per_material_z: dict[str, list[npt.NDArray[np.float64]]] = {}
            cell_fluct, cell_fluct_z, cell_peak = 0.0, 0.0, 0.0
            cell_err: list[float] = []
            cell_err_z: list[float] = []
            cell_lost: list[float] = []
            for r in range(runs):
                run = next(next_crossing)  # crossing_points' order: this method, force and run
                for material, forces in _segments(run).items():
                    per_material.setdefault(material, []).append(forces)
                for material, forces in _segments(run, key="force_z_n").items():
                    per_material_z.setdefault(material, []).append(forces)
                run_fluct = _crossing_fluctuation(run, f_des)
                cell_fluct = max(cell_fluct, run_fluct)
                cell_fluct_z = max(cell_fluct_z, _crossing_fluctuation(run, f_des, key="force_z_n"))
                fluct[method] = max(fluct.get(method, 0.0), run_fluct)
                moving = run["t_s"] >= run["settle_s"]
                # The peak over the whole run, the approach's impact included (every law acts
                # from the first sensed contact); the approach's own peak is also reported.
                impact[method] = max(impact.get(method, 0.0), float(run["force_n"].max()))
                approach[method] = max(
                    approach.get(method, 0.0), float(run["force_n"][~moving].max())
                )
                # 000's impacts are the crossing's ("large impact forces ... during
                # cross-material operations"): the traverse's peak, where the laws differ.
                run_peak = float(run["force_n"][moving].max())
                cell_peak = max(cell_peak, run_peak)
                traverse[method] = max(traverse.get(method, 0.0), run_peak)
                # Lost contact counts: a sample at F = 0 is |F_des| off.
                err = np.abs(run["force_n"][moving] - f_des)
                error.setdefault(method, []).append(float(err.mean()))
                cell_err.append(float(err.mean()))
                cell_err_z.append(float(np.abs(run["force_z_n"][moving] - f_des).mean()))
                cell_lost.append(float(np.mean(run["force_n"][moving] <= 0.0)))
                solve += run["solve_us"]
                if r == 0:
                    traces[(method, f_des)] = run
            sds, sds_z = [], []
            for material, chunks in per_material.items():
                forces = np.concatenate(chunks)
                if not forces.size:  # a short traverse that never reached this slab's middle
                    continue
                forces_z = np.concatenate(per_material_z[material])
                sds.append(float(np.std(forces)))
                sds_z.append(float(np.std(forces_z)))
                table.append(
                    {
                        "method": method,
                        "material": material,
                        "f_des_n": f_des,
                        "median_n": float(np.median(forces)),
                        "sd_n": sds[-1],
                        "mean_error_n": float(np.mean(np.abs(forces - f_des))),
                        "lost_contact_share": float(np.mean(forces <= 0.0)),
                        "median_z_n": float(np.median(forces_z)),
                        "sd_z_n": sds_z[-1],
                    }
                )
            per_force.setdefault(f"{f_des:g}", {})[method] = {
                "mean_error_n": float(np.mean(cell_err)),
                "max_fluctuation_n": cell_fluct,
                # The worst material's SD (000 Table 3's metric, which the paper keeps within
                # 0.5 N on every material).
                "sd_n": max(sds) if sds else float("nan"),
                "lost_contact_share": float(np.mean(cell_lost)),
                # The same two on F_z, the force 000 records ("along the z-axis").
                "mean_error_z_n": float(np.mean(cell_err_z)),
                "max_fluctuation_z_n": cell_fluct_z,
                "sd_z_n": max(sds_z) if sds_z else float("nan"),
                "traverse_peak_n": cell_peak,
            }
    avg_error = {m: float(np.mean(v)) for m, v in error.items()}
    baselines = [m for m in methods if m != "mpc"]
    result: dict[str, Any] = {
        "experiment": "seed000-continuous",
        "robot": robot,
        "runs": runs,
        "speed_m_s": CROSS_SPEED_M_S,
        # Each run's slabs (None: nominal): the spreads and the draws, so a reader can see how
        # far the runs' truths differ.
        "slab_variation": {
            "modulus_factor_range": [1.0 / SLAB_MODULUS_SPREAD, SLAB_MODULUS_SPREAD],
            "top_offset_range_m": [-SLAB_HEIGHT_SPREAD_M, SLAB_HEIGHT_SPREAD_M],
            "runs": [slab_draw(r) if vary_slabs else None for r in range(runs)],
        },
        "table3": table,
        "paper_table3": paper_table3(),
        "max_fluctuation_n": fluct,
        "max_impact_n": impact,
        "approach_peak_n": approach,
        "traverse_peak_n": traverse,
        "avg_force_error_n": avg_error,
        "per_force": per_force,
        "paper": {
            "max_fluctuation_n": {"mpc": 2.0, "baselines": 4.0},
            "max_impact_reduction": 0.50,
            "avg_force_error_reduction": 0.42,
        },
        "sweep": {
            "backend": stats.backend,
            "workers": stats.workers,
            "crossings": stats.computed,
            "startup_s": round(stats.startup_s, 3),
            "compute_s": round(stats.compute_s, 3),
            "runs_per_s": round(stats.points_per_s, 4),
        },
        "plots": [],
    }
    if "mpc" in methods and baselines:
        # Against the better baseline *at each force* (chosen per force, not after averaging),
        # then averaged over the forces; per force as well.
        best_impact = min(impact[m] for m in baselines)
        result["max_impact_reduction"] = 1.0 - impact["mpc"] / best_impact
        reductions = {
            f: 1.0 - cell["mpc"]["mean_error_n"] / min(cell[m]["mean_error_n"] for m in baselines)
            for f, cell in per_force.items()
        }
        result["avg_force_error_reduction"] = float(np.mean(list(reductions.values())))
        result["force_error_reduction_per_force"] = reductions
        best_peak = {
            f: min(c[m]["traverse_peak_n"] for m in baselines) for f, c in per_force.items()
        }
        result["traverse_impact_reduction_per_force"] = {
            f: 1.0 - cell["mpc"]["traverse_peak_n"] / best_peak[f] for f, cell in per_force.items()
        }
    if solve:
        p50, p99 = np.percentile(solve, (50.0, 99.0))
        result["mpc_solve_us"] = {"p50": float(p50), "p99": float(p99), "solves": len(solve)}
    if out_dir is not None:
        result["plots"] = [_plot_continuous(traces, methods, forces_n, out_dir)]
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "seed000-continuous.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def format_continuous_table(r: dict[str, Any]) -> str:
    """The table `telehaptics experiment seed000-continuous` prints (000's Table 3 beside ours).

    Args:
        r: what `run_continuous` returned (or its JSON read back).

    Returns:
        The table, one line per method, force and material, the summaries, the plots written.
    """
    paper = {(p["method"], p["material"], p["f_des_n"]): p for p in r["paper_table3"]}
    lines = [
        f"experiment seed000-continuous: {r['robot']}, {r['runs']} runs each, crossing at "
        f"{r['speed_m_s'] * 100:g} cm/s; median +- SD (paper's, S1-S4 average)",
    ]
    for row in r["table3"]:
        ref = paper.get((row["method"], row["material"], row["f_des_n"]))
        theirs = "" if ref is None else f"   ({ref['median_n']:.2f} +- {ref['sd_n']:.2f})"
        along_z = f", F_z {row['median_z_n']:.2f} +- {row['sd_z_n']:.2f}" if "sd_z_n" in row else ""
        lines.append(
            f"  {row['method']:<5} {row['f_des_n']:4.0f} N {row['material']:<11}"
            f"{row['median_n']:7.2f} +- {row['sd_n']:5.2f}{along_z}{theirs}"
        )
    keys = ("max_fluctuation_n", "max_impact_n", "approach_peak_n", "traverse_peak_n")
    for key in (*keys, "avg_force_error_n"):
        if key not in r:  # a result written before the key existed
            continue
        lines.append(f"  {key}: " + ", ".join(f"{m} {v:.2f}" for m, v in r[key].items()))
    for f_des, cell in r.get("per_force", {}).items():
        for method, v in cell.items():
            lines.append(
                f"  {f_des:>3} N {method:<5} mean error {v['mean_error_n']:.2f} N, max fluctuation "
                f"{v['max_fluctuation_n']:.2f} N, worst SD {v['sd_n']:.2f} N, lost contact "
                f"{100 * v['lost_contact_share']:.1f} %"
            )
            if "sd_z_n" in v:
                lines.append(
                    f"{'':14}along z: mean error {v.get('mean_error_z_n', float('nan')):.2f} N, "
                    f"max fluctuation {v['max_fluctuation_z_n']:.2f} N, worst SD "
                    f"{v['sd_z_n']:.2f} N; traverse peak {v['traverse_peak_n']:.2f} N"
                )
    if "max_impact_reduction" in r:
        lines.append(
            f"  MPC against the better baseline: peak force {100 * r['max_impact_reduction']:.0f}"
            f" % lower (paper 50 %), mean force error {100 * r['avg_force_error_reduction']:.0f}"
            " % lower (paper 42 %)"
        )
    lines += [f"  wrote {path}" for path in r.get("plots", [])]
    return "\n".join(lines)


def _plot_continuous(
    traces: dict[tuple[str, float], dict[str, Any]],
    methods: Sequence[str],
    forces_n: Sequence[float],
    out_dir: Path,
) -> str:
    """000 Fig 6: the contact force along z across the slabs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(forces_n), 1, figsize=(9, 2.8 * len(forces_n)), squeeze=False)
    for ax, f_des in zip(axes[:, 0], forces_n, strict=True):
        for method in methods:
            run = traces[(method, f_des)]
            moving = run["t_s"] >= run["settle_s"]
            ax.plot(run["y_m"][moving], run["force_z_n"][moving], lw=0.8, label=method)
        for _, cy, hy, material in traces[(methods[0], f_des)]["slabs"]:
            ax.axvline(cy + hy, color="grey", lw=0.5, ls=":")
            ax.text(
                cy,
                0.05,
                material,
                transform=ax.get_xaxis_transform(),
                ha="center",
                fontsize=7,
                color="grey",
            )
        ax.axhline(f_des, color="k", lw=0.6, ls="--")
        ax.set_ylabel("force along z (N)")
        ax.set_ylim(0, 2.2 * f_des)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("tool y (m): wood | silica gel | foam | sponge")
    fig.suptitle("seed000 continuous contact: crossing the four materials")
    fig.tight_layout()
    path = out_dir / "seed000-continuous.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
