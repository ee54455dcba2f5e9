"""`Session.step`: determinism, the press and slide physics, and bad master input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scene.config import RobotConfig
from scene.materials import get_material
from scene.robots import RobotModel
from teleop.config import Config
from teleop.master.sources import press_slide_path
from teleop.runtime import run_deterministic
from teleop.session import Session, StepSnapshot

K_TRANSLATION_N_PER_M = 3500.0  # seed 002: K_C = diag(3500, 3500, 3500, 100, 100, 100)


def _config(robot: RobotModel) -> Config:
    return Config(robot=RobotConfig(name=robot.name))


def _run(
    robot: RobotModel, steps: int, config: Config | None = None, source=None
) -> list[StepSnapshot]:
    snaps: list[StepSnapshot] = []
    with Session(config or _config(robot), source=source, robot=robot) as session:
        run_deterministic(session, steps, on_step=snaps.append)
    return snaps


@pytest.mark.slow
def test_two_runs_of_the_same_script_are_identical_bit_for_bit(robot: RobotModel) -> None:
    """2,000 steps (approach and first contact): joint trajectories and forces are equal."""
    a, b = _run(robot, 2000), _run(robot, 2000)
    q_a, q_b = np.array([s.q_rad for s in a]), np.array([s.q_rad for s in b])
    f_a = np.array([s.contact.force_world_n for s in a])
    f_b = np.array([s.contact.force_world_n for s in b])
    assert np.array_equal(q_a, q_b)
    assert np.array_equal(f_a, f_b)
    assert np.array_equal(np.array([s.tau_nm for s in a]), np.array([s.tau_nm for s in b]))
    assert f_a[:, 2].max() > 1.0, "the script must reach the block within 2,000 steps"


def test_pressing_5_mm_into_the_block_gives_the_impedance_force(robot: RobotModel) -> None:
    """Seed 002: target 0.005 m inside the surface, K = 3500 N/m -> F_n = 17.5 N at rest.

    pybullet's rigid contact holds the sphere at the surface, so the spring is stretched by the
    full press depth. The rotational spring and the contact's slight give take a few per cent.
    """
    script = Config().teleop.script
    press_end = round((script.approach_s + script.press_s) / 1e-3)
    snaps = _run(robot, press_end)
    settled = snaps[-100:]
    expected = K_TRANSLATION_N_PER_M * script.press_depth_m
    forces = np.array([s.contact.normal_force_n for s in settled])
    assert np.all(np.abs(forces - expected) < 0.05 * expected), forces[[0, -1]]
    for s in settled:
        assert s.contact.body == "block"
        np.testing.assert_allclose(s.contact.normal_world, [0, 0, 1], atol=1e-6)


def test_friction_opposes_sliding_and_stays_inside_the_coulomb_cone(robot: RobotModel) -> None:
    """While the tool slides: F_t . v_t < 0 and |F_t| <= mu F_n, with |F_t| ~ mu F_n."""
    config = _config(robot)
    wood = get_material(config.scene.block_material, config.scene.material_set)
    mu = wood.friction_coefficient * config.scene.tool_friction  # Bullet multiplies them
    script = config.teleop.script
    start = round((script.approach_s + script.press_s) / 1e-3)
    end = start + round(2 * script.slide_s / 1e-3)
    sliding = [
        s
        for s in _run(robot, end)[start:]
        if s.contact.in_contact and np.linalg.norm(s.tool_velocity_world_m_s[:2]) > 0.02
    ]
    assert len(sliding) > 500
    for s in sliding:
        ft, v = s.contact.friction_force_world_n, s.tool_velocity_world_m_s
        assert ft @ v < 0.0
        assert np.linalg.norm(ft) <= mu * s.contact.normal_force_n * (1 + 1e-6)
    ratio = np.median(
        [
            np.linalg.norm(s.contact.friction_force_world_n) / s.contact.normal_force_n
            for s in sliding
        ]
    )
    assert ratio == pytest.approx(mu, rel=0.05)


def test_feedback_is_the_rendered_force_clamped_to_the_device(panda: RobotModel) -> None:
    """Pressing (17.5 N): the dynamics-based force (003 eq 6) matches pybullet's, the feedback
    points along it and is clamped to the device's 12 N."""
    pressing = _run(panda, 1500)[-1]
    rendered = pressing.render
    assert rendered.model == "rigid"  # wood renders as rigid by default
    assert rendered.normal_force_n == pytest.approx(pressing.contact.normal_force_n, rel=0.03)
    assert pressing.feedback_clamped
    assert np.linalg.norm(pressing.feedback_force_n) == pytest.approx(12.0)
    direction = rendered.contact_force_n / np.linalg.norm(rendered.contact_force_n)
    np.testing.assert_allclose(pressing.feedback_force_n / 12.0, direction, atol=1e-3)


class _FaultySource:
    """The standard script, except that some ticks deliver a bad target."""

    def __init__(self, config: Config, bad: dict[int, object]) -> None:
        self.path = press_slide_path(config.teleop.script, config.scene.clearance_m)
        self.bad = bad
        self.calls = 0

    def target_m(self, t_s: float) -> object:
        i, self.calls = self.calls, self.calls + 1
        return self.bad.get(i, self.path.target_m(t_s))


def test_nan_and_infinite_targets_are_rejected_counted_and_held(panda: RobotModel) -> None:
    config = _config(panda)
    bad = {300 + k: [np.nan, 0.0, 0.0] for k in range(50)}
    bad[400] = [0.0, np.inf, 0.0]
    bad[401] = [0.0, 0.0, -np.inf]
    bad[402] = [1.0, 2.0]
    snaps = _run(panda, 600, config, source=_FaultySource(config, bad))
    assert snaps[-1].rejected_targets == 53
    held = snaps[299].master_target_m
    for s in snaps[300:350]:
        np.testing.assert_array_equal(s.master_target_m, held)
    assert all(np.isfinite(s.tau_nm).all() and np.isfinite(s.q_rad).all() for s in snaps)
    assert snaps[-1].step == 599  # the loop kept running


def test_step_refuses_a_dt_other_than_the_physics_step(panda: RobotModel) -> None:
    with (
        Session(_config(panda), robot=panda) as session,
        pytest.raises(ValueError, match=r"dt_s=0\.002.*fixed at 0\.001"),
    ):
        session.step(0.002)


def test_snapshots_are_immutable(panda: RobotModel) -> None:
    snap = _run(panda, 3)[-1]
    with pytest.raises(ValueError, match="read-only"):
        snap.q_rad[0] = 1.0
    with pytest.raises(AttributeError):
        snap.step = 7  # type: ignore[misc]


def test_stage_costs_are_recorded_for_every_stage(panda: RobotModel) -> None:
    with Session(replace(_config(panda)), robot=panda) as session:
        stats = run_deterministic(session, 20)
    assert stats.stage_ns.shape == (20, 8)
    assert (stats.stage_ns[:, 4] > 0).all()  # physics always costs something


def test_a_bad_section_is_refused_before_the_world_is_built(panda: RobotModel) -> None:
    from teleop.config import FilterConfig, TeleopConfig

    bad = replace(_config(panda), teleop=TeleopConfig(filter=FilterConfig(window=0)))
    with pytest.raises(ValueError, match="window must be >= 1"):
        Session(bad, robot=panda)
