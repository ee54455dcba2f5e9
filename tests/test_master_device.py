"""The virtual master, its input sources, the motion filters and the mapping."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scene.config import RobotConfig
from teleop.config import Config
from teleop.events import AddObstacle, Clutch, SetMaterial, event_from_dict, event_to_dict
from teleop.master.device import DeviceState, MasterConfig, device_step
from teleop.master.filters import FilterConfig, motion_filter
from teleop.master.mapping import FixedMapping, MappingConfig, map_step, mapping_init
from teleop.master.sources import JitterConfig, Jittered, SampleStream, WaypointPath
from teleop.runtime import run_deterministic
from teleop.session import Session

DEVICE = MasterConfig(kind="device")
ANCHOR = FixedMapping(np.array([0.3, 0.0, 0.5]), np.eye(3))


def test_constant_feedback_displaces_the_handle_by_f_over_k_arm() -> None:
    """At rest: k_arm (x_target - x) + F = 0, so x = x_target + F / k_arm (3 N / 300 N/m = 1 cm)."""
    state, target, force = DeviceState(), np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.0, 3.0])
    for _ in range(5000):
        state = device_step(state, DEVICE, target, np.zeros(3), force, 1e-3)
    np.testing.assert_allclose(state.position_m, target + force / 300.0, atol=1e-9)
    np.testing.assert_allclose(state.velocity_m_s, 0.0, atol=1e-9)


@given(
    st.lists(
        st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-50, 50)),
        min_size=1,
        max_size=200,
    )
)
@settings(max_examples=50, deadline=None)
def test_the_handle_never_leaves_its_workspace(pushes) -> None:
    state = DeviceState()
    half = np.array(DEVICE.workspace_half_m)
    for x, y, z, f in pushes:
        state = device_step(
            state, DEVICE, np.array([x, y, z]), np.zeros(3), np.array([f, -f, f]), 1e-3
        )
        assert np.all(np.abs(state.position_m) <= half + 1e-15)


def test_kinematic_master_is_the_target_clipped_to_the_workspace() -> None:
    state = device_step(
        DeviceState(),
        MasterConfig(),
        np.array([0.5, 0.0, 0.01]),
        np.zeros(3),
        np.array([0.0, 0.0, 5.0]),
        1e-3,
    )
    np.testing.assert_allclose(state.position_m, [0.08, 0.0, 0.01])


def test_master_config_names_a_bad_field() -> None:
    with pytest.raises(ValueError, match="arm_stiffness_n_per_m"):
        MasterConfig(arm_stiffness_n_per_m=0.0)
    with pytest.raises(ValueError, match="kind"):
        MasterConfig(kind="haptic glove")


def test_20_hz_stream_is_upsampled_without_steps_and_with_its_stated_latency() -> None:
    """A 0.1 m/s drag sampled at 20 Hz: the 1 kHz target moves 0.1 mm a tick, never a 5 mm step,
    and lags the true motion by the stream's delay (50 ms)."""
    stream = SampleStream(delay_s=0.05)
    for k in range(40):
        stream.push(0.05 * k, [0.1 * 0.05 * k, 0.0, 0.0])
    t = np.arange(100, 1800) * 1e-3
    x = np.array([stream.target_m(ti)[0] for ti in t])
    assert np.abs(np.diff(x)).max() == pytest.approx(1e-4, rel=1e-6)
    lag = t - x / 0.1
    np.testing.assert_allclose(lag, 0.05, atol=1e-9)


def test_stream_refuses_bad_samples_and_keeps_the_good_ones() -> None:
    stream = SampleStream(delay_s=0.0)
    assert stream.push(0.0, [0.0, 0.0, 0.0])
    assert not stream.push(0.05, [np.nan, 0.0, 0.0])
    assert not stream.push(0.0, [1.0, 0.0, 0.0])  # not newer than the last
    assert not stream.push(0.1, "left")
    assert stream.push(0.1, [0.01, 0.0, 0.0])
    assert stream.rejected == 3
    np.testing.assert_allclose(stream.target_m(0.05), [0.005, 0.0, 0.0])


def test_jitter_is_reproducible_and_has_tremor_in_8_to_12_hz() -> None:
    still = WaypointPath(np.array([0.0, 10.0]), np.zeros((2, 3)))
    cfg = JitterConfig(noise_std_m=0.0, outlier_probability=0.0, seed=3)
    a, b = Jittered(still, cfg), Jittered(still, cfg)
    t = np.arange(4000) * 1e-3
    xa = np.array([a.target_m(ti)[0] for ti in t])
    assert np.array_equal(xa, np.array([b.target_m(ti)[0] for ti in t]))
    spectrum = np.abs(np.fft.rfft(xa))
    freqs = np.fft.rfftfreq(xa.size, 1e-3)
    assert 8.0 <= freqs[np.argmax(spectrum)] <= 12.0


def _filter_run(kind: str, signal: np.ndarray, **kw) -> np.ndarray:
    config = FilterConfig(kind=kind, **kw)
    (_, step), state = motion_filter(config, 1e-3)
    out = []
    for x in signal:
        state, y = step(state, x, config, 1e-3)
        out.append(y)
    return np.array(out)


@pytest.mark.parametrize(
    "kind", ["none", "sliding_average", "outlier_average", "one_euro", "butterworth"]
)
def test_every_filter_at_steady_state_returns_its_input(kind: str) -> None:
    x = np.tile([0.01, -0.02, 0.03], (3000, 1))
    np.testing.assert_allclose(_filter_run(kind, x)[-1], x[-1], atol=1e-9)


def test_003_outlier_rejection_drops_a_spike_that_a_plain_average_lets_through() -> None:
    x = np.zeros((50, 3))
    x[25] = [0.02, 0.0, 0.0]  # a 2 cm one-sample outlier
    plain = _filter_run("sliding_average", x)
    rejected = _filter_run("outlier_average", x)
    assert plain[25, 0] == pytest.approx(0.02 / 5)
    assert np.abs(rejected).max() == 0.0


def test_outlier_filter_follows_a_real_jump_after_one_window() -> None:
    x = np.zeros((40, 3))
    x[20:] = [0.02, 0.0, 0.0]
    y = _filter_run("outlier_average", x)
    assert y[-1, 0] == pytest.approx(0.02)


def test_unknown_filter_is_named() -> None:
    with pytest.raises(ValueError, match="'kalman'"):
        motion_filter(FilterConfig(kind="kalman"), 1e-3)


def test_clutch_holds_the_slave_and_indexes_on_release() -> None:
    """Hold the clutch, move the master 3 cm, release: the slave did not move, and resumes from
    where it stopped."""
    cfg = MappingConfig(max_speed_m_s=0.0)
    state, first = map_step(mapping_init(), ANCHOR, cfg, np.array([0.01, 0, 0]), False, 1e-3)
    held = []
    for k in range(30):
        state, target = map_step(state, ANCHOR, cfg, np.array([0.01 + 1e-3 * k, 0, 0]), True, 1e-3)
        held.append(target)
    np.testing.assert_array_equal(np.array(held), np.tile(first, (30, 1)))
    state, after = map_step(state, ANCHOR, cfg, np.array([0.04, 0, 0]), False, 1e-3)
    np.testing.assert_allclose(after, first, atol=1e-12)
    state, moved = map_step(state, ANCHOR, cfg, np.array([0.05, 0, 0]), False, 1e-3)
    np.testing.assert_allclose(moved - first, [0.01, 0, 0], atol=1e-12)


def test_mapping_scales_offsets_and_limits() -> None:
    cfg = MappingConfig(
        scale=2.0,
        workspace_offset_m=(0.0, 0.0, 0.1),
        slave_box_half_m=(0.05, 0.05, 0.2),
        max_speed_m_s=0.0,
    )
    _, t = map_step(mapping_init(), ANCHOR, cfg, np.array([0.01, -0.1, 0.0]), False, 1e-3)
    np.testing.assert_allclose(t, [0.32, -0.05, 0.6])  # y clipped to the box
    fast = MappingConfig(max_speed_m_s=1.0)
    state, _ = map_step(mapping_init(), ANCHOR, fast, np.zeros(3), False, 1e-3)
    _, t = map_step(state, ANCHOR, fast, np.array([0.1, 0, 0]), False, 1e-3)
    np.testing.assert_allclose(t - ANCHOR.anchor_world_m, [1e-3, 0, 0])  # 1 m/s for 1 ms


def test_each_mapping_gets_its_own_box_when_objects_are_freed_and_ids_reused() -> None:
    """Many short-lived (anchor, config) pairs, each with its own box: a cache keyed by `id()`
    handed a new pair a freed pair's box (CPython reuses the ids at once)."""
    far = np.array([1.0, 1.0, 1.0])  # far outside every box: the target is the box's corner
    for k in range(200):
        half = 0.01 + 1e-3 * k
        anchor = FixedMapping(np.array([0.3, 0.0, 0.5 + 1e-4 * (k % 7)]), np.eye(3))
        cfg = MappingConfig(slave_box_half_m=(half, half, half), max_speed_m_s=0.0)
        state, target = map_step(mapping_init(), anchor, cfg, far, False, 1e-3)
        np.testing.assert_array_equal(target, anchor.anchor_world_m + half)
        assert state.clipped
        state, target = map_step(mapping_init(anchor, cfg), anchor, cfg, far, False, 1e-3)
        np.testing.assert_array_equal(target, anchor.anchor_world_m + half)
        del anchor, cfg, state


def test_a_state_carried_to_another_config_takes_that_configs_box() -> None:
    """The bounds a state carries apply only to the anchor and config they were made from."""
    small = MappingConfig(slave_box_half_m=(0.01, 0.01, 0.01), max_speed_m_s=0.0)
    large = MappingConfig(slave_box_half_m=(0.1, 0.1, 0.1), max_speed_m_s=0.0)
    state, t = map_step(mapping_init(ANCHOR, small), ANCHOR, small, np.ones(3), False, 1e-3)
    np.testing.assert_allclose(t, ANCHOR.anchor_world_m + 0.01)
    _, t = map_step(state, ANCHOR, large, np.ones(3), False, 1e-3)
    np.testing.assert_allclose(t, ANCHOR.anchor_world_m + 0.1)


def test_events_round_trip_and_name_bad_fields() -> None:
    for event in (
        Clutch(True),
        SetMaterial("block", "sponge"),
        AddObstacle("box", (0.3, 0.0, 0.5), (0.05, 0.05, 0.05)),
    ):
        assert event_from_dict(event_to_dict(event)) == event
    with pytest.raises(ValueError, match="unknown kind 'teleport'"):
        event_from_dict({"kind": "teleport"})
    with pytest.raises(ValueError, match="colour"):
        event_from_dict({"kind": "material", "object": "block", "material": "x", "colour": 1})


@pytest.mark.slow
def test_device_master_in_contact_pops_up_and_the_ramp_softens_it(panda) -> None:
    """003: at contact the handle is pushed off the operator's target; S(t) makes that gentler."""

    def peak_popup(ramp: bool) -> float:
        config = Config(robot=RobotConfig("panda"))
        config = replace(
            config,
            teleop=replace(config.teleop, master=DEVICE),
            haptics=replace(config.haptics, ramp=ramp, lowpass=False),
        )
        snaps = []
        with Session(config, robot=panda) as session:
            run_deterministic(session, 1500, on_step=snaps.append)
        return max(s.handle_m[2] - s.master_target_m[2] for s in snaps)

    with_ramp, without = peak_popup(True), peak_popup(False)
    assert without > 0.002  # the handle is pushed up more than 2 mm above the target
    assert with_ramp < without


def test_obstacle_and_material_events_change_what_is_felt(panda) -> None:
    config = Config(robot=RobotConfig("panda"))
    with Session(config, robot=panda) as session:
        run_deterministic(session, 1500)
        assert session.renderer.params.terms_for("block").model == "rigid"
        session.command(SetMaterial("block", "sponge"))
        session.command(AddObstacle("box", (0.5, 0.3, 0.2), (0.05, 0.05, 0.05)))
        snap = session.step(session.dt_s)
        assert [e.kind for e in snap.events] == ["material", "obstacle"]
        assert session.renderer.params.terms_for("block").model == "kelvin_voigt"
        assert "box" in session.world.objects
        stats = run_deterministic(session, 300)
        assert stats.steps == 300
        session.command(SetMaterial("nowhere", "steel"))
        with pytest.raises(ValueError, match="'nowhere'"):
            session.step(session.dt_s)


def test_friction_event_changes_one_objects_coefficient(panda) -> None:
    from teleop.events import SetFriction

    with Session(Config(robot=RobotConfig("panda")), robot=panda) as session:
        session.command(SetFriction("block", 0.9))
        session.step(session.dt_s)
        assert session.world.materials()["block"].friction_coefficient == 0.9
        assert session.renderer.params.terms_for("block").material.friction_coefficient == 0.9
        session.command(SetFriction("block", -1.0))
        with pytest.raises(ValueError, match="mu must be >= 0"):
            session.apply_events()
        session.step(session.dt_s)  # the bad event was dropped; the session goes on


def test_a_long_stream_keeps_only_recent_samples() -> None:
    """20 samples a second for an hour: the stream holds a bounded window, and still
    interpolates the recent segment exactly."""
    from teleop.master.sources import SampleStream

    stream = SampleStream(delay_s=0.05)
    for k in range(72_000):
        assert stream.push(0.05 * k, [0.001 * k, 0.0, 0.0])
    assert len(stream._times) <= 300
    t = 0.05 * 71_990 + 0.025 + 0.05  # halfway between two recent samples, after the delay
    np.testing.assert_allclose(stream.target_m(t), [0.001 * 71_990 + 0.0005, 0.0, 0.0])
