"""Paper 000's contact position from the robot's own sensing (encoders, F/T sensor)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest

from haptics.estimation.contact_position import (
    OnsetTracker,
    onset_height_m,
    tool_centre_m,
    track_onset,
)
from haptics.estimation.stiffness_ekf import EkfConfig
from scene.contact import ContactRecord
from scene.contact_laws import law_for, law_force_n
from scene.materials import get_material
from scene.robots import RobotModel, tool_pose
from teleop.control.force_laws import ContactEstimator, MpcConfig


def test_000_surface_is_where_the_force_sets_in_by_hand() -> None:
    # The last reading below the onset: the tool's centre at 10.00 mm, 0.02 N; the first above:
    # 9.98 mm, 0.12 N. On their line F = 0 at 10.00 + (9.98 - 10.00) (0 - 0.02) / (0.12 - 0.02)
    # = 10.00 + 0.004 = 10.004 mm: the surface (for the tool's centre) of 000's contact position.
    assert onset_height_m(10.00e-3, 0.02, 9.98e-3, 0.12) == pytest.approx(10.004e-3, abs=1e-12)
    before = np.array([0.4, 0.0, 10.00e-3])
    tracker, none = track_onset(OnsetTracker(), before, np.array([0.0, 0.0, 0.02]))
    assert none is None  # 0.02 N is under the sensor's 0.05 N floor: no contact yet
    _, geometry = track_onset(tracker, np.array([0.4, 0.0, 9.98e-3]), np.array([0.0, 0.0, 0.12]))
    assert geometry is not None
    np.testing.assert_allclose(geometry.normal, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(geometry.point_m, [0.4, 0.0, 10.004e-3], atol=1e-12)


def test_000_eq10_tool_position_is_the_forward_kinematics(panda: RobotModel) -> None:
    """000 eq 10, x = J(q) q: the tool's centre from the joints, as scene.robots' pose has it."""
    q = panda.home_q_rad + 0.1
    x = tool_centre_m(panda, panda.model.createData(), q)
    np.testing.assert_allclose(x, tool_pose(panda, q).translation, atol=1e-12)


def test_onset_finds_a_hertz_surface_where_a_force_threshold_does_not() -> None:
    """The truth's Hertz law (silica gel under the 1 cm tool, with its Hunt-Crossley damping),
    pressed at 20 mm/s and read every 1 ms: the onset lands within one tick's travel (20 um) of
    the surface; the old rule (the tool's centre at the first reading over 0.5 N, as the
    continuous runs' EKF took it before it anchored each surface) lands ~0.1 mm deep, 10 % of
    the 10 N depth."""
    law = law_for(get_material("silica_gel"), 0.01, 0.005)
    assert law.model == "hertz"
    surface_m, speed_m_s, dt_s = 0.5 + 7e-6, 0.02, 1e-3  # the surface between two ticks
    tracker, onset_m, over_half_n_m = OnsetTracker(), float("nan"), float("nan")
    for i in range(200):
        z = 0.501 - speed_m_s * dt_s * i
        force = law_force_n(law, max(0.0, surface_m - z), speed_m_s if z < surface_m else 0.0)
        reading = np.array([0.0, 0.0, force])
        tracker, geometry = track_onset(tracker, np.array([0.0, 0.0, z]), reading)
        if geometry is not None and np.isnan(onset_m):
            onset_m, tracker = float(geometry.point_m[2]), OnsetTracker()
        if force > 0.5:
            over_half_n_m = z
            break
    assert abs(onset_m - surface_m) < speed_m_s * dt_s
    depth_10n_m = (10.0 / law.hertz_gain) ** (2.0 / 3.0)
    assert surface_m - over_half_n_m > 0.09 * depth_10n_m  # what the onset is for


@pytest.mark.slow
def test_000_contact_position_converges_to_the_hertz_truth(panda: RobotModel) -> None:
    """Single point on silica gel (the simulator's Hertz law, not the EKF's linear spring): the
    estimated surface within 30 um of the block's top (1.5 ticks of the ~20 mm/s approach), the
    EKF's contact position (eq 10 at mu_q) within 30 um of where the Hertz law puts the pressed
    surface at the measured force (top - (F / K)^(2/3), ~0.7 mm deep), and its stiffness within
    5 % of the law's secant there."""
    from teleop.experiments.seed000 import (
        _config,
        _press_and_estimate,
        simulated_stiffness_n_per_m,
    )

    config = _config("panda", "silica_gel")
    series = _press_and_estimate(panda, config, 3.3, EkfConfig(), seed=0)
    last = series["t_s"] >= series["t_s"][-1] - 0.5
    top_m = float(series["surface_truth_z_m"][0])
    assert float(series["surface_point_m"][2]) == pytest.approx(top_m, abs=30e-6)
    force_n = float(np.median(series["force_n"][last]))
    law = law_for(get_material("silica_gel"), panda.tool_radius_m, 0.005)
    pressed_m = top_m - panda.tool_radius_m - (force_n / law.hertz_gain) ** (2.0 / 3.0)
    assert force_n > 5.0
    contact_z_m = float(np.median(series["contact_point_m"][last, 2]))
    assert contact_z_m == pytest.approx(pressed_m, abs=30e-6)
    secant = simulated_stiffness_n_per_m(config, "silica_gel", panda.tool_radius_m, force_n)
    assert float(np.median(series["k"][last])) == pytest.approx(secant, rel=0.05)


def _reading(body: str, force_n: float, friction_y_n: float = 0.0) -> ContactRecord:
    """A sensed contact on flat ground (+z out of it), sliding along +y (friction along -y)."""
    return ContactRecord(
        in_contact=force_n > 0.0,
        body=body if force_n > 0.0 else "",
        normal_world=np.array([0.0, 0.0, 1.0]),
        normal_force_n=force_n,
        friction_force_world_n=np.array([0.0, -friction_y_n, 0.0]),
    )


def test_the_continuous_estimator_anchors_each_surface_it_meets(panda: RobotModel) -> None:
    """The continuous runs' contact position, surface by surface (`ContactEstimator`): the
    first touch's surface by the onset (10.006 mm, as by hand above) along the controller's
    normal (a friction of 0.3 F along the path does not tilt it); sliding onto another slab
    without losing contact anchors it where its contact sets in, the tool's centre plus the
    prior's depth F / k0 (9.0 + 5 / 1e4 m = 9.5 mm) with the filter restarted; a touch after a
    loss is the onset again (8.5 mm). The old rule, the tool's centre at the first reading over
    0.5 N kept for the whole crossing, stays at 9.90 mm and tilts the normal 17 deg."""
    estimator = ContactEstimator(panda, MpcConfig(), EkfConfig(), 15.0)
    down = np.array([0.0, 0.0, -1.0])  # the controller's pressing direction, into the surface
    q, zeros = panda.home_q_rad.copy(), np.zeros(panda.nq)

    def read(z_m: float, sensed: ContactRecord) -> None:
        dyn = cast(Any, SimpleNamespace(q=q, qd=zeros, p_world_tool=np.array([0.4, 0.0, z_m])))
        estimator.update(dyn, None, sensed, 1e-3, down)

    read(10.01e-3, _reading("", 0.0))
    read(10.00e-3, _reading("slab_0_wood", 0.02))  # under the sensor's 0.05 N floor
    read(9.98e-3, _reading("slab_0_wood", 0.12, 0.036))
    first = estimator.geometry
    assert first is not None and estimator.state is not None
    np.testing.assert_allclose(first.normal, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(first.point_m, [0.4, 0.0, 10.004e-3], atol=1e-12)
    estimator.state = replace(estimator.state, mu=np.concatenate([q, zeros, [5.0e5]]))
    read(9.90e-3, _reading("slab_0_wood", 5.0, 1.5))  # pressing on: the same surface
    assert estimator.geometry is first and estimator.state.stiffness_n_per_m == 5.0e5
    read(9.00e-3, _reading("slab_1_silica_gel", 5.0, 1.5))  # slid onto the next slab
    second = estimator.geometry
    assert second is not None and second is not first
    np.testing.assert_allclose(second.point_m, [0.4, 0.0, 9.5e-3], atol=1e-12)
    assert estimator.state.stiffness_n_per_m == EkfConfig().k0_n_per_m  # restarted
    read(10.0e-3, _reading("", 0.0))  # lifted off
    read(8.52e-3, _reading("", 0.0))
    read(8.50e-3, _reading("slab_1_silica_gel", 0.5, 0.15))
    third = estimator.geometry
    assert third is not None
    np.testing.assert_allclose(third.point_m, [0.4, 0.0, 8.52e-3], atol=1e-12)
    assert estimator.surfaces == 3


@pytest.mark.slow
def test_the_crossing_ekf_reads_the_slab_under_the_tool(panda: RobotModel) -> None:
    """Run 0's drawn slabs (wood's top 1.6 mm above the silica gel's), GaPE at 5 N from the
    wood onto the gel: over the gel the EKF's stiffness is within 2x of the gel's Hertz secant
    at 5 N (~12 kN/m). With the surface kept where the wood was first touched it sat at its
    1e7 N/m cap there (the depth it read was not the gel's)."""
    from teleop.experiments.seed000 import (
        _continuous_config,
        _material_stiffness_n_per_m,
        run_crossing,
        slab_draw,
    )

    run = run_crossing(panda, "panda", "gape", 5.0, seed=0, start_y_m=-0.10, end_y_m=-0.035)
    gel_y = next(cy for _, cy, _, m in run["slabs"] if m == "silica_gel")
    on_gel = (run["t_s"] >= run["settle_s"]) & (run["y_m"] >= -0.075 + 0.0125)
    assert on_gel.sum() > 500 and gel_y > -0.075
    factor = slab_draw(0)["slab_modulus_factors"][1]
    gel = get_material("silica_gel")
    gel = replace(gel, youngs_modulus_pa=factor * gel.youngs_modulus_pa)
    config = _continuous_config("panda", "gape", 5.0, 25.0, slab_draw(0))
    secant = _material_stiffness_n_per_m(config, gel, panda.tool_radius_m, 5.0)
    assert secant is not None
    k = float(np.median(run["stiffness"][on_gel]))
    assert 0.5 * secant < k < 2.0 * secant, (k, secant)
