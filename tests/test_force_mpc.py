"""Paper 000's force-position MPC (eq 15-16 as a QP) and its crossing of the four materials."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scene.robots import RobotModel
from teleop.control.force_laws import MpcConfig, MpcSolver, effective_stiffness
from teleop.experiments.seed000 import paper_table3, run_crossing


def test_the_mpc_settles_on_the_desired_force_for_any_stiffness() -> None:
    # A plant that is exactly the MPC's model with no lag (F = k d): from no force the plan
    # reaches F_d, and across a 100x stiffness range the force never passes F_max.
    for k in (500.0, 5e3, 5e4):
        mpc = MpcSolver(MpcConfig(max_force_n=12.0, lag_bandwidth_hz=1e6))
        depth, peak = 0.0, 0.0
        for _ in range(400):
            depth = mpc.solve(depth, k * max(depth, 0.0), k, 10.0, 0.004)
            peak = max(peak, k * max(depth, 0.0))
        assert k * depth == pytest.approx(10.0, rel=0.02), k
        assert peak <= 12.0 + 1e-6 and mpc.failures == 0


def test_the_mpc_bound_holds_when_the_surface_gets_stiffer() -> None:
    # Pressing 10 N on 1000 N/m, the stiffness jumps to 20000 N/m (sponge to wood, backwards):
    # the force is far over F_max at once (the depth was set for the soft one); the MPC backs
    # off at its speed bound every period, and once under F_max it stays under.
    config = MpcConfig(max_force_n=15.0, lag_bandwidth_hz=1e6)
    mpc = MpcSolver(config)
    depth = 0.01
    forces, depths = [], []
    for j in range(300):
        k = 1000.0 if j < 50 else 20000.0
        depth = mpc.solve(depth, k * depth, k, 10.0, 0.004)
        forces.append(k * depth)
        depths.append(depth)
    forces = np.array(forces)
    step = config.max_speed_m_s * 0.004
    over = np.nonzero(forces[50:] > 15.0)[0] + 50
    assert np.allclose(np.diff(np.array(depths)[over]), -step)  # backing off at full speed
    after = forces[over[-1] + 1 :]
    assert after.size and after.max() <= 15.0 + 1e-6 and after[-1] == pytest.approx(10.0, 0.02)


def test_effective_stiffness_is_the_series_of_contact_and_loop() -> None:
    assert effective_stiffness(1000.0, 1000.0) == pytest.approx(500.0)
    assert effective_stiffness(float("nan"), 2e4) == 2e4


@pytest.mark.slow
def test_the_mpc_respects_f_max_crossing_from_wood_to_sponge(panda: RobotModel) -> None:
    # From 1.5 cm inside the wood to 2.5 cm into the sponge (the slabs meet every 7.5 cm from
    # -15 cm): every junction, the foam/sponge one where the tool once stuck included, at 3/4 of
    # the experiment's traverse.
    # The nominal slabs: the junctions where the tool once stuck, at their designed heights.
    bounded = run_crossing(
        panda,
        "panda",
        "mpc",
        12.0,
        start_y_m=-0.09,
        end_y_m=0.10,
        max_force_n=16.0,
        vary_slabs=False,
    )
    moving = bounded["t_s"] >= bounded["settle_s"]
    crossed = {b for b, m in zip(bounded["body"], moving, strict=True) if m and b}
    assert {"slab_0_wood", "slab_3_sponge"} <= crossed
    force = bounded["force_n"][moving]
    assert np.median(force[force > 0]) == pytest.approx(12.0, rel=0.1)
    assert bounded["solve_us"], "the MPC never ran"
    # The bound is on the MPC's prediction: the measured force stays under it but for the edge
    # transients its model misses (99 % of the crossing). The crossing does not show the bound
    # at work: unbounded, its p99 was 16.7 N on the Xeon VM but 15.35-15.98 N on the EPYC one
    # (against 15.40 bounded), so comparing the two only measured the host's rounding. The
    # bound's effect is shown where it binds, by the two solver tests above.
    assert np.percentile(force, 99) <= 16.0


def test_the_paper_table3_is_encoded_as_printed() -> None:
    rows = {(r["method"], r["material"], r["f_des_n"]): r for r in paper_table3()}
    assert len(rows) == 3 * 4 * 2
    # S1-S4 averages of 000 Table 3, e.g. "Ours", wood, 5 N: 4.96, 4.97, 4.97, 4.97.
    assert rows[("mpc", "wood", 5.0)]["median_n"] == pytest.approx(4.9675)
    assert rows[("cfe", "sponge", 15.0)]["sd_n"] == pytest.approx((0.70 + 0.62 + 0.69 + 0.64) / 4)


@pytest.mark.slow
def test_seed000_continuous_small_has_the_documented_keys(tmp_path) -> None:
    from teleop.experiments.seed000 import run_continuous

    result = run_continuous(
        "panda", ("mpc", "gape"), (10.0,), runs=1, out_dir=tmp_path, span_m=0.03
    )
    assert set(result) >= {
        "table3",
        "max_fluctuation_n",
        "max_impact_reduction",
        "avg_force_error_reduction",
        "plots",
        "paper_table3",
        "mpc_solve_us",
        "traverse_peak_n",
        "traverse_impact_reduction_per_force",
    }
    assert all({"median_z_n", "sd_z_n"} <= set(r) for r in result["table3"])
    cell = result["per_force"]["10"]["mpc"]
    assert {"mean_error_z_n", "max_fluctuation_z_n", "sd_z_n", "traverse_peak_n"} <= set(cell)
    # On flat slabs the press is vertical: F_z is |F_n| but for the side of a slab at an edge.
    assert cell["max_fluctuation_z_n"] <= cell["max_fluctuation_n"] + 1e-9
    assert cell["sd_z_n"] == pytest.approx(cell["sd_n"], abs=0.05)
    rows = {(r["method"], r["material"]) for r in result["table3"]}
    assert ("mpc", "silica_gel") in rows and ("gape", "foam") in rows
    mpc_rows = [
        r for r in result["table3"] if r["method"] == "mpc" and r["median_n"] == r["median_n"]
    ]
    assert mpc_rows and all(abs(r["median_n"] - 10.0) < 2.5 for r in mpc_rows), mpc_rows
    assert (tmp_path / "seed000-continuous.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match="method 'pid'"):
        run_continuous("panda", ("pid",))


def test_the_crossing_metrics_read_the_force_they_are_given() -> None:
    # By hand: two slabs, the edge at y = 0; at y = 5 mm the next slab's side pushes the tool
    # sideways, |F_n| = 13 N of which 12 N along z (a 5-12-13 triangle); F_des = 10 N.
    from teleop.experiments.seed000 import _crossing_fluctuation, _segments

    y = np.array([-0.05, -0.03, 0.005, 0.03, 0.05])
    run = {
        "t_s": np.arange(5.0) + 1.0,
        "settle_s": 1.0,
        "y_m": y,
        "force_n": np.array([10.0, 10.0, 13.0, 9.0, 11.0]),
        "force_z_n": np.array([10.0, 10.0, 12.0, 9.0, 11.0]),
        "slabs": [("a", -0.05, 0.05, "wood"), ("b", 0.05, 0.05, "foam")],
    }
    assert _crossing_fluctuation(run, 10.0) == pytest.approx(3.0)
    assert _crossing_fluctuation(run, 10.0, key="force_z_n") == pytest.approx(2.0)
    # The middles (1.25 cm from each edge) leave the edge's sample out: foam is 9 and 11 N.
    segments = _segments(run, key="force_z_n")
    assert segments["foam"].tolist() == [9.0, 11.0] and segments["wood"].tolist() == [10.0] * 2


def test_the_mpc_keeps_the_joint_torques_within_their_limits() -> None:
    # One joint carries 1 N m per newton pressed on top of 2 N m of gravity, limit 10 N m: no
    # plan may press harder than 8 N, so asked for 12 N the MPC settles on 8 N.
    from teleop.control.force_laws import JointLimits

    one = np.ones(1)
    joints = JointLimits(
        q_rad=np.zeros(1),
        q_min_rad=-one,
        q_max_rad=one,
        dq_de=0.5 * one,
        qd_max_rad_s=10 * one,
        tau_gravity_nm=2.0 * one,
        dtau_df=one,
        tau_max_nm=10.0 * one,
    )
    k = 5e3
    mpc = MpcSolver(MpcConfig(lag_bandwidth_hz=1e6))
    depth = 0.0
    for _ in range(300):
        depth = mpc.solve(depth, k * max(depth, 0.0), k, 12.0, 0.004, joints)
    assert k * depth == pytest.approx(8.0, abs=0.05)
    assert mpc.failures == 0
    # And the joint's position limit: 0.5 rad per metre of depth, |q| <= 1e-3 rad caps the
    # depth at 2 mm (10 N at this stiffness), below F_d = 12 N.
    mpc, depth = MpcSolver(MpcConfig(lag_bandwidth_hz=1e6)), 0.0
    for _ in range(300):
        tight = JointLimits(  # the joint is where the depth has put it
            q_rad=0.5 * depth * one,
            q_min_rad=-1e-3 * one,
            q_max_rad=1e-3 * one,
            dq_de=0.5 * one,
            qd_max_rad_s=10 * one,
            tau_gravity_nm=0.0 * one,
            dtau_df=0.0 * one,
            tau_max_nm=100.0 * one,
        )
        depth = mpc.solve(depth, k * max(depth, 0.0), k, 12.0, 0.004, tight)
    assert depth == pytest.approx(0.002, abs=1e-5)


def _press_the_loop_model(model: str, k: float) -> np.ndarray:
    """The MPC pressing a plant that is exactly the second-order inner loop against a spring k
    (stepped at 1 ms inside the 4 ms period): the force after each period."""
    from teleop.control.force_laws import InnerLoopState, inner_loop_matrices

    config = MpcConfig(inner_loop_model=model)
    mpc, k_loop, period = MpcSolver(config), 2.6e4, 0.004
    Ad, Bd = inner_loop_matrices(config, k, k_loop, period / 4)
    x, e, forces = np.zeros(2), 0.0, []
    for _ in range(150):
        plant = InnerLoopState(k, k_loop, e - x[0], x[1])
        e = mpc.solve(
            e, k * max(x[0], 0.0), effective_stiffness(k, k_loop), 10.0, period, None, plant
        )
        for _ in range(4):
            x = Ad @ x + Bd * e
        forces.append(k * max(x[0], 0.0))
    return np.array(forces)


def test_the_mpc_with_the_inner_loops_model_presses_without_overshoot() -> None:
    # 000 eq 14's plant is the arm under the force: modelled as the inner joint loop it commands
    # (second order, 15 Hz, critically damped) against the contact's spring, the MPC reaches
    # F_d without overshoot and settles; the first-order lag it replaced overshoots by 30 % on
    # a stiff contact and still rings 3 N after 0.2 s (the ablation: the model is the benefit).
    for k in (1e4, 1e5):
        ours = _press_the_loop_model("second_order", k)
        assert ours.max() < 10.0 * 1.01 and abs(ours[-1] - 10.0) < 0.01, k
        assert np.abs(ours[50:] - 10.0).max() < 0.01
    lag = _press_the_loop_model("lag", 1e5)
    assert lag.max() > 12.0 and np.abs(lag[50:] - 10.0).max() > 1.0


def test_the_model_follows_a_receding_surface() -> None:
    # The loop plant of the test above on a stiff contact (1e5 N/m, a corner) whose surface
    # falls away at 10 mm/s, as the foam's corner does under a tool rolling off it: the still
    # surface of the model leaves the force short however long it runs (the disturbance state
    # integrates a constant miss, not a ramp's); with the surface's rate it closes.
    import math

    from teleop.control.force_laws import InnerLoopState, inner_loop_matrices

    def chase(rate_gain: float) -> tuple[float, float]:
        config = MpcConfig(
            inner_loop_model="second_order", disturbance_gain=0.3, surface_rate_gain=rate_gain
        )
        mpc, k, k_loop, period = MpcSolver(config), 1e5, 2.6e4, 0.004
        Ad, Bd = inner_loop_matrices(config, k, k_loop, period / 4)
        w = 2.0 * math.pi * config.loop_bandwidth_hz
        # x: the tool's depth past the surface and its rate; the surface recedes at v from
        # period 50 (in the surface's frame the loop sees the demand shifted by s + 2 zeta v/w).
        x, e, s, v, errors = np.zeros(2), 0.0, 0.0, 0.0, []
        for i in range(400):
            f = k * max(x[0], 0.0)
            plant = InnerLoopState(k, k_loop, e - (x[0] + s), x[1])
            e = mpc.solve(e, f, effective_stiffness(k, k_loop), 10.0, period, None, plant)
            if i == 50:
                v = 0.01
                x[1] -= v
            for _ in range(4):
                s += v * period / 4
                x = Ad @ x + Bd * (e - s - 2.0 * config.loop_damping_ratio * v / w)
            if i >= 250:
                errors.append(abs(k * max(x[0], 0.0) - 10.0))
        return float(np.mean(errors)), mpc.surface_rate_m_s

    (still, none), (moving, rate) = chase(0.0), chase(0.05)
    assert none == 0.0 and rate == pytest.approx(0.01, rel=0.2)
    # The rigid model (a k over the cap) keeps its surface still: the force falling 0.2 N a
    # period reads as a receding surface to the compliant model, not to the rigid one.
    for k, moves in ((1e7, False), (1e5, True)):
        mpc = MpcSolver(MpcConfig(inner_loop_model="second_order", surface_rate_gain=0.1))
        for i in range(20):
            f = 10.0 - 0.2 * i
            plant = InnerLoopState(k, 2.6e4, 0.0, 0.0)
            mpc.solve(1e-3, f, effective_stiffness(k, 2.6e4), 10.0, 0.004, None, plant)
        assert (mpc.surface_rate_m_s > 0.0) == moves, k
    # Measured: 1.88 N without, 0.003 N with (the model's lead of 2 zeta v / w included; the
    # drift alone left 1.11 N).
    assert still > 0.3 and moving < 0.05, (still, moving)


def test_the_offset_free_mpc_removes_a_static_error_the_model_lacks() -> None:
    # The plant's loop holds the tool 50 um short of the demand (a static error the model does
    # not have): without the disturbance estimate the force settles off F_d; with it, on F_d.
    from teleop.control.force_laws import InnerLoopState, inner_loop_matrices

    def settle(gain: float) -> float:
        config = MpcConfig(inner_loop_model="second_order", disturbance_gain=gain)
        mpc, k, k_loop, period = MpcSolver(config), 1e5, 2.6e4, 0.004
        Ad, Bd = inner_loop_matrices(config, k, k_loop, period / 4)
        x, e = np.zeros(2), 0.0
        for _ in range(200):
            plant = InnerLoopState(k, k_loop, e - x[0], x[1])
            f = k * max(x[0], 0.0)
            e = mpc.solve(e, f, effective_stiffness(k, k_loop), 10.0, period, None, plant)
            for _ in range(4):
                x = Ad @ x + Bd * (e - 5e-5)
        return k * max(x[0], 0.0)

    without, with_estimate = settle(0.0), settle(0.3)
    assert abs(without - 10.0) > 0.2
    assert abs(with_estimate - 10.0) < 0.2 * abs(without - 10.0)


# -- issue 18 item 3: the second-order model on rigid and Hertz contacts, the disturbance -----

_K_LOOP, _T = 2.6e4, 0.004


def _press_rigid(config: MpcConfig, k_ekf: float, hertz_gain: float) -> np.ndarray:
    """The MPC pressing a rigid surface through the joint loop: the tool is held where it
    touches, so the force is the loop's spring at once, F = k_loop e (the wood in the crossing:
    one demand step of 80 um moved the sensed force by ~3 N within the tick)."""
    from teleop.control.force_laws import InnerLoopState

    mpc, e, forces = MpcSolver(config), 0.0, []
    for _ in range(100):
        plant = InnerLoopState(k_ekf, _K_LOOP, e, 0.0, hertz_gain)
        force = _K_LOOP * max(e, 0.0)
        e = mpc.solve(e, force, effective_stiffness(k_ekf, _K_LOOP), 5.0, _T, None, plant)
        forces.append(_K_LOOP * max(e, 0.0))
    return np.array(forces)


def test_the_loop_model_takes_a_contact_stiffer_than_its_cap_as_rigid() -> None:
    # The EKF at its cap (1e7 N/m) on a rigid plant: the capped spring's model lags the plant's
    # instant response and the plan rang at the speed bound (period 2, ~1 N SD; the crossing's
    # wood SD); taken as rigid, it holds F_d.
    rigid = _press_rigid(MpcConfig(inner_loop_model="second_order"), 1e7, float("nan"))
    assert np.abs(rigid[50:] - 5.0).max() < 0.01
    capped = _press_rigid(
        MpcConfig(inner_loop_model="second_order", rigid_above_cap=False), 1e7, float("nan")
    )
    assert capped[50:].std() > 0.5


def test_the_loop_model_reads_the_hertz_stiffness_of_the_material_under_the_tool() -> None:
    from scene.contact_laws import hertz_gain

    # Still on the wood the EKF read 1.8e5 N/m (under the cap): with its stiffness the model
    # rang as above; eq 11's tangent for wood (E 0.8 GPa) is rigid for the model.
    wood = hertz_gain(0.8e9 / (1 - 0.3**2), 0.025)
    config = MpcConfig(inner_loop_model="second_order", model_stiffness="hertz")
    assert np.abs(_press_rigid(config, 1.8e5, wood)[50:] - 5.0).max() < 0.01
    ekf = replace(config, model_stiffness="ekf")
    assert _press_rigid(ekf, 1.8e5, wood)[50:].std() > 0.5
    # Past the wood onto silica gel the EKF's estimate stays at the wood's cap: with it the
    # model called the gel rigid and overshot; with the gel's Hertz tangent it does not.
    gel = hertz_gain(2e6 / (1 - 0.48**2), 0.025)
    ours = _press_hertz(config, 1e7, gel)
    assert ours.max() < 5.0 * 1.06 and np.abs(ours[20:] - 5.0).max() < 0.02
    stale = _press_hertz(ekf, 1e7, gel)
    assert stale.max() > 5.0 * 1.2


def _press_hertz(config: MpcConfig, k_ekf: float, gain: float) -> np.ndarray:
    """The MPC pressing a Hertz contact (F = K d^1.5) through the second-order joint loop,
    integrated at 0.1 ms: the force after each period."""
    import math

    from teleop.control.force_laws import InnerLoopState

    w = 2.0 * math.pi * config.loop_bandwidth_hz
    mass, sub = _K_LOOP / w**2, 40
    h = _T / sub
    mpc, x, xd, e, forces = MpcSolver(config), 0.0, 0.0, 0.0, []
    for _ in range(60):
        plant = InnerLoopState(k_ekf, _K_LOOP, e - x, xd, gain)
        force = gain * max(x, 0.0) ** 1.5
        e = mpc.solve(e, force, effective_stiffness(k_ekf, _K_LOOP), 5.0, _T, None, plant)
        for _ in range(sub):
            acc = w * w * (e - x) - 2.0 * w * xd - gain * max(x, 0.0) ** 1.5 / mass
            xd += h * acc
            x += h * xd
        forces.append(gain * max(x, 0.0) ** 1.5)
    return np.array(forces)


def test_the_disturbance_is_bounded_and_forgotten_off_the_surface() -> None:
    # The approach's impact on the drawn wood (123 N for a period) put +14 N into the offset-free
    # MPC's disturbance; the tool bounced off, the sensor read 0, the disturbance stayed, and the
    # model saw F_d where there was none: the demand backed off for the whole crossing.
    from teleop.control.force_laws import InnerLoopState

    config = MpcConfig(inner_loop_model="second_order", disturbance_gain=0.3)
    mpc, k = MpcSolver(config), 1e5
    e = 5.0 / effective_stiffness(k, _K_LOOP)
    for _ in range(5):  # pressing 5 N, as the model says
        plant = InnerLoopState(k, _K_LOOP, 5.0 / _K_LOOP, 0.0)
        e = mpc.solve(e, 5.0, effective_stiffness(k, _K_LOOP), 5.0, _T, None, plant)
    plant = InnerLoopState(k, _K_LOOP, 5.0 / _K_LOOP, 0.0)
    e = mpc.solve(e, 120.0, effective_stiffness(k, _K_LOOP), 5.0, _T, None, plant)  # the impact
    assert 0.0 < mpc.disturbance_n <= config.disturbance_limit_share * 5.0 + 1e-12
    off = InnerLoopState(k, _K_LOOP, 0.0, 0.0)  # bounced off: no force, the tool at the demand
    after = mpc.solve(e, 0.0, effective_stiffness(k, _K_LOOP), 5.0, _T, None, off)
    assert mpc.disturbance_n == 0.0 and after > e  # it presses back in


# -- issue 18: the model's stiffness where the EKF reads an edge as softness --------------------

_WOOD_E_STAR, _GEL_E_STAR = 0.8e9 / (1 - 0.3**2), 2e6 / (1 - 0.48**2)


def test_the_stiffer_model_takes_the_named_materials_tangent_over_a_softer_ekf() -> None:
    from scene.contact_laws import hertz_gain

    # Rolling off the wood's corner (run 2, 5 N) the tool sinks ~1 mm at a held force and the
    # EKF, its surface anchored, reads that as a soft spring (1.8e5 down to 5e3 N/m) while the
    # corner is still rigid: with the EKF's k the plan rang at the speed bound (2 <-> 6 N).
    # The stiffer of the EKF's and the named wood's eq 11 tangent is rigid for the model.
    wood = hertz_gain(_WOOD_E_STAR, 0.025)
    stiffer = MpcConfig(inner_loop_model="second_order", model_stiffness="stiffer")
    assert np.abs(_press_rigid(stiffer, 1e4, wood)[50:] - 5.0).max() < 0.01
    ekf = replace(stiffer, model_stiffness="ekf")
    assert _press_rigid(ekf, 1e4, wood)[50:].std() > 0.5
    # Where the EKF reads stiffer than the tangent, its estimate stays (the sponge's 1.0 vs
    # 0.95 kN/m): the model is the stiffer of the two, not the tangent.
    gel = hertz_gain(_GEL_E_STAR, 0.025)
    assert np.abs(_press_rigid(stiffer, 1e7, gel)[50:] - 5.0).max() < 0.01
    assert _press_rigid(replace(stiffer, model_stiffness="hertz"), 1e7, gel)[50:].std() > 0.5


def _press_rigid_handoff(config: MpcConfig, switch: int, periods: int) -> np.ndarray:
    """`_press_rigid` with the named material switching from wood to silica gel at period
    `switch` while the plant stays rigid (the wood's corner still carries, the sensor names the
    gel, which carries more): the force after each period."""
    from scene.contact_laws import hertz_gain
    from teleop.control.force_laws import InnerLoopState

    wood, gel = hertz_gain(_WOOD_E_STAR, 0.025), hertz_gain(_GEL_E_STAR, 0.025)
    mpc, e, forces = MpcSolver(config), 0.0, []
    for j in range(periods):
        plant = InnerLoopState(1e4, _K_LOOP, e, 0.0, wood if j < switch else gel)
        force = _K_LOOP * max(e, 0.0)
        e = mpc.solve(e, force, effective_stiffness(1e4, _K_LOOP), 5.0, _T, None, plant)
        forces.append(_K_LOOP * max(e, 0.0))
    return np.array(forces)


def test_the_model_keeps_the_stiffest_material_named_within_its_memory() -> None:
    # Past an edge the tool presses both slabs for 35-50 ms (run 2's step down, run 3's step up,
    # run 0 at 15 N): the sensor names the gel while the wood still carries, and the gel's
    # tangent rang the plan against the rigid corner. Kept for 25 periods (0.1 s), the stiffest
    # material named holds the model rigid through the handoff; then the gel's law is the model.
    config = MpcConfig(
        inner_loop_model="second_order", model_stiffness="stiffer", material_memory_periods=25
    )
    kept = _press_rigid_handoff(config, 50, 120)
    assert np.abs(kept[50:74] - 5.0).max() < 0.01
    assert kept[80:].std() > 0.5  # the memory expires: on the gel's law a rigid plant rings
    forgotten = _press_rigid_handoff(replace(config, material_memory_periods=0), 50, 120)
    assert np.abs(forgotten[50:74] - 5.0).max() > 1.0


def _press_receding(config: MpcConfig, k: float, surface_m_s: float) -> np.ndarray:
    """The MPC pressing a spring k through the second-order joint loop (integrated at 0.1 ms)
    whose surface recedes at `surface_m_s` from period 50 on (the tool rolling off a corner):
    the plant's force rate over the period is what the estimator hands it. Force per period."""
    import math

    from teleop.control.force_laws import InnerLoopState

    w = 2.0 * math.pi * config.loop_bandwidth_hz
    mass, sub = _K_LOOP / w**2, 40
    h = _T / sub
    mpc, x, xd, s, e, before, forces = MpcSolver(config), 0.0, 0.0, 0.0, 0.0, 0.0, []
    for j in range(150):
        force = k * max(x - s, 0.0)
        rate = (force - before) / _T if before > 0.0 and force > 0.0 else float("nan")
        before = force
        plant = InnerLoopState(k, _K_LOOP, e - x, xd, float("nan"), rate)
        e = mpc.solve(e, force, effective_stiffness(k, _K_LOOP), 5.0, _T, None, plant)
        for _ in range(sub):
            s += surface_m_s * h if j >= 50 else 0.0
            acc = w * w * (e - x) - 2.0 * w * xd - k * max(x - s, 0.0) / mass
            xd += h * acc
            x += h * xd
        forces.append(k * max(x - s, 0.0))
    return np.array(forces)


def test_the_model_reads_the_contacts_rate_from_the_force_where_the_surface_moves() -> None:
    # Rolling off the wood's corner the tool's centre sinks at ~5 mm/s with the force held: its
    # speed is no compression, yet the model took it as one (the first step past the corner
    # predicted 5.1 N and got 2.3 N). From the force's own rate, F'/k, the model sees the
    # surface go: the force under a surface receding at 5 mm/s stays nearer F_d.
    config = MpcConfig(inner_loop_model="second_order", depth_rate_source="force")
    for k in (1e4, 1e5):
        ours = 5.0 - _press_receding(config, k, 0.005)[60:].min()
        tool = 5.0 - _press_receding(replace(config, depth_rate_source="tool"), k, 0.005)[60:].min()
        assert ours < 0.55 * tool, (k, ours, tool)
    # Its cost, stated: over the period the rate lags half a period, and a static press on a
    # plant that is exactly the model keeps a small ring (the tool's speed leaves none).
    static = _press_receding(config, 1e5, 0.0)[50:]
    assert 0.05 < np.abs(static - 5.0).max() < 0.3
