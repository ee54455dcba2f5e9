"""The engine process: starts, runs, reports, holds on lost input, stops without leftovers."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from teleop.config import Config
from teleop.engine.loop import LAYOUT, Engine, EngineConfig, EngineError, field, read_snapshot


def _wait(engine: Engine, name: str, predicate, timeout_s: float = 10.0) -> np.ndarray:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        snap = engine.snapshot()
        if predicate(field(snap, name)):
            return snap
        time.sleep(0.01)
    raise AssertionError(f"{name} never satisfied the condition; last {field(snap, name)}")


@pytest.fixture(scope="module")
def engine():
    with Engine(Config(), EngineConfig(realtime_priority=False, scan_worker=False)) as e:
        yield e


def test_engine_runs_and_follows_targets(engine: Engine) -> None:
    start = field(engine.snapshot(), "step")[0]
    for k in range(40):  # 20 Hz for 2 s, 2 cm along +y
        engine.send("target", [0.0, 0.0005 * k, 0.0])
        time.sleep(0.05)
    snap = _wait(engine, "tool_world_m", lambda tool: tool[1] > 0.015)
    assert field(snap, "step")[0] - start > 1000  # about 1 kHz for 2 s
    assert field(snap, "targets_received")[0] >= 40
    assert field(snap, "held")[0] == 0.0


def test_watchdog_holds_the_slave_when_input_stops(engine: Engine) -> None:
    engine.send("target", [0.0, 0.0, 0.0])
    time.sleep(0.1)
    holds = field(engine.snapshot(), "watchdog_holds")[0]
    snap = _wait(engine, "held", lambda h: h[0] == 1.0, timeout_s=2.0)
    target = field(snap, "slave_target_world_m").copy()
    time.sleep(0.3)
    later = engine.snapshot()
    np.testing.assert_array_equal(field(later, "slave_target_world_m"), target)
    assert np.linalg.norm(field(later, "feedback_force_n")) == 0.0  # faded out
    assert field(later, "watchdog_holds")[0] >= holds
    engine.send("target", [0.0, 0.0, 0.0])
    _wait(engine, "held", lambda h: h[0] == 0.0, timeout_s=2.0)


def test_robot_switch_rebuilds_the_session(engine: Engine) -> None:
    engine.switch_robot("tx60l")
    snap = _wait(engine, "nq", lambda n: n[0] == 6)
    assert field(snap, "robot")[0] == 1
    engine.switch_robot("panda")
    _wait(engine, "nq", lambda n: n[0] == 7)


def test_seqlock_reader_refuses_a_torn_write() -> None:
    buf = np.zeros(len(LAYOUT) + 40)
    buf[0] = 3.0  # odd: a write in progress that never ends
    with pytest.raises(EngineError, match="never finished"):
        read_snapshot(buf, retries=5)


def test_bad_commands_are_refused_and_the_engine_keeps_running() -> None:
    e = Engine(Config(), EngineConfig(realtime_priority=False, scan_worker=False))
    pid = e.process.pid
    e.send("event", {"kind": "material", "object": "nowhere", "material": "steel"})
    e.send("set", {"haptics.ramp_t0_s": "fast"})
    e.send("robot", "ur5")
    e.send("record", "/proc/no/such/dir/x.mcap")
    e.send("teleport", None)
    deadline = time.monotonic() + 10
    while len(e.rejected) < 5 and time.monotonic() < deadline:
        assert e.poll_error() is None
        time.sleep(0.05)
    errors = " | ".join(r["error"] for r in e.rejected)
    for needle in ("nowhere", "ramp_t0_s", "ur5", "/proc/no/such", "teleport"):
        assert needle in errors
    step = field(e.snapshot(), "step")[0]
    time.sleep(0.2)
    assert field(e.snapshot(), "step")[0] > step  # still ticking
    assert field(e.snapshot(), "rejected_commands")[0] == 5
    e.stop()
    assert not e.alive()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_killed_engine_is_noticed() -> None:
    e = Engine(Config(), EngineConfig(realtime_priority=False, scan_worker=False))
    os.kill(e.process.pid, signal.SIGKILL)
    e.process.join(5)
    assert "exited" in (e.poll_error() or "")
    e.stop()


def test_a_bad_config_fails_at_start_with_the_engines_error() -> None:
    from dataclasses import replace

    bad = replace(Config(), scene=replace(Config().scene, block_material="unobtainium"))
    with pytest.raises(EngineError, match="unobtainium"):
        Engine(bad, EngineConfig(realtime_priority=False, scan_worker=False))


def test_the_engine_records_a_replayable_session(engine: Engine, tmp_path) -> None:
    from teleop.record.recording import read_recording

    path = tmp_path / "browser.mcap"
    engine.send("record", str(path))
    # Recording starts a fresh session (a rebuild, slower on a loaded host): wait for it.
    _wait(engine, "recording", lambda r: r[0] == 1.0)
    for k in range(20):
        engine.send("target", [0.0, 0.0002 * k, 0.0])
        time.sleep(0.05)
    assert field(engine.snapshot(), "recording")[0] == 1.0
    engine.send("record", None)
    _wait(engine, "recording", lambda r: r[0] == 0.0)
    recording = read_recording(path)
    assert len(recording.ticks) > 500 and not recording.truncated
    assert recording.header["provenance"]["source"] == "browser session"
    # A live session's recording re-runs bit for bit, like a scripted one.
    from teleop.record.scripted import replay

    report = replay(recording, tolerance=0.0)
    assert report["ok"], (report["deviation"], recording.events[:20], recording.config.robot)


def _wait_value(engine: Engine, name: str, predicate, timeout_s: float) -> np.ndarray:
    """Like `_wait`, while sending 20 Hz targets so the watchdog stays quiet."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        engine.send("target", [0.0, 0.0, 0.0])
        snap = engine.snapshot()
        if predicate(field(snap, name)[0]):
            return snap
        time.sleep(0.05)
    raise AssertionError(f"{name} never satisfied the condition; last {field(snap, name)}")


def test_an_obstacle_reaches_the_haptic_surface_without_blocking_the_engine() -> None:
    from dataclasses import replace

    config = replace(Config(), scene=replace(Config().scene, contact_surface="scan"))
    with Engine(config, EngineConfig(realtime_priority=False)) as engine:
        assert engine.scan is not None and engine.scan["haptic"]  # the first scan, at start
        snap = _wait_value(engine, "surface_version", lambda v: v == 1, 5)
        step0, t0 = field(snap, "step")[0], time.monotonic()
        engine.send(
            "event",
            {
                "kind": "obstacle",
                "name": "post",
                "center_m": [0.307, 0.08, 0.51],
                "size_m": [0.04, 0.04, 0.04],
                "material": "steel",
            },
        )
        snap = _wait_value(engine, "surface_version", lambda v: v == 2, 30)
        span_s, ticks = time.monotonic() - t0, field(snap, "step")[0] - step0
        engine.poll_error()
        assert engine.scan["version"] == 2 and "post" in engine.scan["label_names"]
        assert any(obj[0] == "post" for obj in engine.scan["objects"])
        # The scan and the reconstruction (~1 s) ran in the worker: the engine kept ticking
        # (a blocking rebuild would execute no tick for its length), and the most it spent on
        # scans in any one tick (requests, reading the file, building the index) is small.
        assert ticks > 0.6 * 1000 * span_s, (ticks, span_s)
        assert field(snap, "scan_work_max_ms")[0] < 25.0
        assert 0.0 < field(snap, "swap_ms")[0] < 25.0


def test_a_scan_that_sees_nothing_is_reported_and_the_engine_goes_on() -> None:
    with Engine(Config(), EngineConfig(realtime_priority=False)) as engine:
        # Simulation haptics: the worker scans for the page; aim the scanner at the sky.
        engine.send("set", {"scene.scanner.look_at_offset_m": [0.0, 0.0, 5.0]})
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not engine.scan_failures:
            engine.send("target", [0.0, 0.0, 0.0])
            engine.poll_error()
            time.sleep(0.05)
        assert engine.scan_failures, "the failed scan was never reported"
        assert "looking at the table" in engine.scan_failures[-1]["error"]
        assert engine.poll_error() is None and engine.alive()
        # The same setting with scan haptics: the first scan of the rebuilt session fails, the
        # command is refused with the reason, and the old session runs on.
        engine.send("set", {"scene.contact_surface": "scan"})
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not engine.rejected:
            engine.send("target", [0.0, 0.0, 0.0])
            engine.poll_error()
            time.sleep(0.05)
        assert engine.rejected and "looking at the table" in engine.rejected[-1]["error"]
        # The old configuration is rebuilt (a fresh session: step 0) and ticks.
        snap = _wait_value(engine, "step", lambda step: step > 500, 10)
        assert field(snap, "surface_mode")[0] == 0  # still the simulation


def test_the_normal_force_assist_holds_the_force_in_the_engine() -> None:
    """The page's assist switch, as the engine gets it: a "set" that turns on the sensorless
    drives and the hybrid controller; the operator's target only slides along x."""
    from tests._host import ignoring_host_pauses

    # The target steps 5 cm down at once: a VM pause during the descent would hold the slave
    # above the block for good (see tests/_host.py). This test is of the assist.
    config = ignoring_host_pauses(Config())
    with Engine(config, EngineConfig(realtime_priority=False, scan_worker=False)) as engine:
        engine.send(
            "set",
            {
                "teleop.controller.mode": "hybrid_force",
                "haptics.sensorless.enabled": True,
                "teleop.controller.hybrid.desired_force_n": 20.0,
                "teleop.controller.hybrid.force_law": "mpc",  # 000's MPC on the EKF's stiffness
            },
        )
        _wait_value(engine, "controller_mode", lambda v: v == 1.0, 30)
        forces = []
        for k in range(120):  # 6 s at 20 Hz: onto the surface, then 1 cm along +x
            x = 0.0 if k < 60 else 0.01 * (k - 60) / 60
            engine.send("target", [x, 0.0, -0.05])
            time.sleep(0.05)
            snap = engine.snapshot()
            if k >= 80:
                forces.append(np.linalg.norm(field(snap, "contact_force_n")))
        snap = engine.snapshot()
        estimated = np.linalg.norm(field(snap, "estimated_force_n"))
        stiffness = field(snap, "stiffness_n_per_m")[0]
        assert engine.poll_error() is None
    assert 1e4 < stiffness <= 1e7  # the EKF's estimate of the rigid block, in the page's plot
    # A loose bound: in real time on a loaded 2-core host ticks are dropped and the 20 Hz target
    # stream runs against a slower simulated clock (the deterministic tests hold it to 2-15 %).
    assert abs(float(np.median(forces)) - 20.0) < 8.0, np.median(forces)
    assert abs(estimated - 20.0) < 6.0


def test_a_host_stall_is_a_fault_and_the_session_resumes(engine: Engine) -> None:
    """SIGSTOP pauses the engine process as the VM's own pauses do: the next tick sees the gap,
    counts a stall, takes the fault (the slave holds) and reports it; the master never moved,
    so once the feedback has faded the slave follows again."""
    engine.send("target", [0.0, 0.0, 0.0])
    time.sleep(0.2)
    stalls = field(engine.snapshot(), "stalls")[0]
    faults = field(engine.snapshot(), "faults")[0]
    os.kill(engine.process.pid, signal.SIGSTOP)
    time.sleep(0.15)
    os.kill(engine.process.pid, signal.SIGCONT)
    snap = _wait(engine, "faults", lambda f: f[0] > faults, timeout_s=5.0)
    assert field(snap, "last_stall_ms")[0] >= 100.0
    _wait(engine, "stalls", lambda s: s[0] > stalls, timeout_s=5.0)
    for _ in range(20):  # the same target at 20 Hz: the master is where it was
        engine.send("target", [0.0, 0.0, 0.0])
        time.sleep(0.05)
    _wait(engine, "faulted", lambda f: f[0] == 0.0, timeout_s=5.0)
    assert engine.poll_error() is None
    assert any(f["kind"] == "stall" and f["gap_ms"] >= 100.0 for f in engine.faults)
