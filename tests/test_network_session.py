"""The network between master and slave in a live session (issue 22): the channel and the
scheme in the loop, the per-port energy ledgers in the snapshot and the recording, replay."""

from __future__ import annotations

import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from teleop.config import Config
from teleop.config_io import apply_overrides
from teleop.record.recording import Recorder, read_recording
from teleop.record.scripted import drive, load_script, replay
from teleop.session import Session, StepSnapshot

# A short press on the wooden block (its top is 50 mm below the tool): contact from ~0.35 s.
_PRESS = """\
format = 1
duration_s = {duration}
[settings]
"robot.name" = "panda"
"scene.preset" = "block"
"scene.block_material" = "wood"
"teleop.master.kind" = "device"
{settings}
[path]
points = [[0.0, 0, 0, 0], [0.4, 0, 0, -55], [0.6, 0, 0, -55]]
"""
_LOSSY = {
    "teleop.network.enabled": "true",
    "teleop.network.delay_ms": "10.0",
    "teleop.network.jitter_ms": "6.0",
    "teleop.network.loss": "0.2",
    "teleop.network.reorder": "true",
    "teleop.network.seed": "7",
    "teleop.bilateral.name": '"tdpn"',
}


def _script(tmp_path: Path, settings: dict[str, str], duration: float = 0.6) -> Path:
    lines = "\n".join(f'"{k}" = {v}' for k, v in settings.items())
    path = tmp_path / "press.toml"
    path.write_text(textwrap.dedent(_PRESS.format(duration=duration, settings=lines)))
    return path


def _run(config: Config, source_path: Path, steps: int) -> list[StepSnapshot]:
    script = load_script(source_path)
    out: list[StepSnapshot] = []
    with Session(config, source=script.source()) as session:
        drive(session, steps, {}, out.append)
    return out


def test_a_lossy_jittered_session_replays_bit_for_bit(tmp_path: Path) -> None:
    """Loss, jitter and reordering are seeded by the recorded config: the re-run is exact, its
    ledgers too; the same file replayed with another seed deviates (the replay does compare)."""
    path = tmp_path / "lossy.mcap"
    script = load_script(_script(tmp_path, _LOSSY))
    with Recorder(path, script.config, {"script": "lossy press"}, graphics_hz=0) as recorder:
        for snapshot in _run(script.config, script.path, 480):
            recorder.write(snapshot)
    recording = read_recording(path)
    last = recording.ticks[-1]
    assert last["packets_lost"] > 100  # ~20 % of 2 x 480 packets
    energy = recording.array("energy_j")
    assert energy[-1, 0] > 0.0 and energy[-1, 3] > 0.0  # both ports saw power in contact
    report = replay(recording, tolerance=0.0)
    assert report["ok"], report["deviation"]
    assert set(report["deviation"]) >= {"energy_j", "felt_force_n", "feedback_force_n"}
    assert all(d["max"] == 0.0 for d in report["deviation"].values())
    network = recording.config.teleop.network
    reseeded = replace(
        recording,
        ticks=recording.ticks[:420],  # past the contact's onset (~340): the feedback differs
        config=replace(
            recording.config,
            teleop=replace(recording.config.teleop, network=replace(network, seed=8)),
        ),
    )
    other = replay(reseeded, tolerance=0.0)
    assert not other["ok"] and other["deviation"]["felt_force_n"]["max"] > 1e-3


def test_a_network_without_delay_is_the_direct_wiring(tmp_path: Path) -> None:
    """Enabled, zero delay, no loss, "pf": the same forces and joints, bit for bit, as the session
    with no network (the link adds no tick and no arithmetic on the signals)."""
    path = _script(tmp_path, {}, duration=0.5)
    config = load_script(path).config
    direct = _run(config, path, 500)
    wired = _run(apply_overrides(config, {"teleop.network.enabled": True}), path, 500)
    assert direct[-1].network is None and wired[-1].network is not None
    assert max(s.render.normal_force_n for s in direct) > 1.0  # it reached the block
    for a, b in zip(direct, wired, strict=True):
        assert np.array_equal(a.feedback_force_n, b.feedback_force_n)
        assert np.array_equal(a.q_rad, b.q_rad)
    # The handle feels, on each tick, the feedback rendered on the tick before.
    felt = np.array([s.network.felt_force_n for s in wired if s.network is not None])
    rendered = np.array([s.feedback_force_n for s in wired])
    assert np.array_equal(felt[1:], rendered[:-1])
    assert np.abs(felt).max() > 1.0


def test_tdpn_keeps_each_direction_passive_where_pf_does_not(tmp_path: Path) -> None:
    """Artigas et al. 2010: out_slave(t) <= in_master(t - T_f), out_master(t) <= in_slave(t - T_b).
    With 25 ms each way the press makes "pf" put out more at the master than the slave put in;
    TDPN never does (and dissipates to hold it)."""
    path = _script(tmp_path, {}, duration=0.6)
    base = apply_overrides(
        load_script(path).config,
        {"teleop.network.enabled": True, "teleop.network.delay_ms": 25.0},
    )

    def excess_j(name: str) -> tuple[float, float, float]:
        config = apply_overrides(base, {"teleop.bilateral.name": name})
        nets = [s.network for s in _run(config, path, 600)]
        assert all(n is not None for n in nets)
        led = np.array([n.ledger_j for n in nets if n is not None])
        master_excess = float(np.max(led[:, 1] - led[:, 3]))  # master out - slave in
        slave_excess = float(np.max(led[:, 4] - led[:, 0]))  # slave out - master in
        return master_excess, slave_excess, float(led[-1, 2] + led[-1, 5])

    pf_master, pf_slave, pf_dissipated = excess_j("pf")
    tdpn_master, tdpn_slave, tdpn_dissipated = excess_j("tdpn")
    assert max(pf_master, pf_slave) > 1e-3 and pf_dissipated == 0.0
    assert tdpn_master <= 1e-12 and tdpn_slave <= 1e-12
    assert tdpn_dissipated > 1e-3


def test_the_1dof_only_scheme_is_refused_by_a_session() -> None:
    """ "direct" (the 1-DoF loop's velocity-forward / PD-force-back reference) is not a session
    scheme: the session's wired coupling is "pf" without the network."""
    config = apply_overrides(Config(), {"teleop.bilateral.name": "direct"})
    with pytest.raises(ValueError, match=r"name='direct' runs only in the 1-DoF loop"):
        Session(config)


def test_the_engine_publishes_the_ledgers_and_the_delays(tmp_path: Path) -> None:
    """The page's view of the link: the shared array holds the ledgers, the felt force, the
    emulated round trip and the measured delay, the direct writer as `pack` of the typed
    snapshot, bit for bit, on every tick."""
    from teleop.engine.commands import Target
    from teleop.engine.schema import SNAPSHOT_SIZE, pack
    from tests.test_engine import _every, _Loop

    config = apply_overrides(
        Config(),
        {
            "teleop.network.enabled": True,
            "teleop.network.delay_ms": 20.0,
            "teleop.network.jitter_ms": 4.0,
            "teleop.network.loss": 0.1,
            "teleop.bilateral.name": "tdpa",
            "scene.preset": "block",
            "teleop.master.kind": "device",
        },
    )
    loop = _Loop(config, tmp_path)
    press = Target(tuple(loop.loop.anchor_world_m + np.array([0.0, 0.0, -0.06])))
    engine_loop = loop.loop
    write = engine_loop._write_snapshot
    mismatches: list[int] = []

    def checked(s: StepSnapshot) -> None:
        expected = np.zeros(SNAPSHOT_SIZE)
        pack(engine_loop._engine_snapshot(s), expected)
        write(s)
        got = loop.buf
        if not ((got == expected) | (np.isnan(got) & np.isnan(expected)))[1:].all():
            mismatches.append(s.step)

    engine_loop._write_snapshot = checked  # type: ignore[method-assign]
    try:
        loop.run(800, _every(50, press))
        snap = loop.snap()
    finally:
        engine_loop.close()
    assert not mismatches, mismatches[:5]
    assert snap.network and snap.network_round_trip_ms == 40.0
    assert 20.0 <= snap.network_delay_ms <= 24.0 and snap.packets_lost > 50
    assert snap.energy_ledger_j[0] > 0.0 and snap.energy_ledger_j[3] > 0.0
    assert np.linalg.norm(snap.felt_force_n) > 0.1


def test_the_links_drift_compensation_spends_only_stored_energy() -> None:
    """One slave tick of the 3-D link, 2 mm of drift, k = 5 /s, 1 ms: in free space (no port
    force) the drift shrinks by k dt = 0.5 %; against a port force with an empty TDPN budget the
    passivity controller takes the compensation back whole; k = 0 leaves the drift alone."""
    from teleop.network.channel import NetworkConfig
    from teleop.network.link import LinkState, SlaveSide, slave_tick
    from teleop.network.schemes import SchemeConfig

    net = NetworkConfig()
    start = LinkState(slave=SlaveSide(drift_m=(0.0, 0.0, 0.002)))
    on, off = SchemeConfig("tdpn", drift_gain_per_s=5.0), SchemeConfig("tdpn")
    free = slave_tick(start, net, on, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.001)
    assert free.slave.drift_m[2] == pytest.approx(0.002 * (1.0 - 0.005), rel=1e-12)
    assert free.slave.set_velocity_m_s[2] == pytest.approx(-0.01)
    pushed = replace(start, slave=replace(start.slave, port_force_n=(0.0, 0.0, 5.0)))
    held = slave_tick(pushed, net, on, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.001)
    assert held.slave.drift_m[2] == pytest.approx(0.002, abs=1e-15)
    assert held.slave.ledger.dissipated_j == pytest.approx(0.05 * 0.001)
    still = slave_tick(start, net, off, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.001)
    assert still.slave.drift_m == (0.0, 0.0, 0.002)
