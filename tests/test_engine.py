"""The haptic engine: its one snapshot schema, the seqlock, the loop on a manual clock (watchdog,
stalls, commands, the mapping), and the engine process (starts, runs, reports, stops)."""

from __future__ import annotations

import itertools
import math
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import pytest

from teleop.config import Config
from teleop.config_io import apply_overrides
from teleop.control.force_laws import MpcSolver
from teleop.engine import (
    Engine,
    EngineConfig,
    EngineError,
    EngineSnapshot,
    Record,
    Reset,
    SendEvent,
    Set,
    SwitchRobot,
    Target,
)
from teleop.engine.commands import Fault, Ready, Rebuilt, Recorded, Rejected
from teleop.engine.loop import EngineLoop
from teleop.engine.mpc_worker import AsyncMpc, MpcWorker, PipeBackend, ThreadBackend
from teleop.engine.schema import (
    COLUMNS,
    DEFAULT_ROW,
    LAYOUT,
    SEQ_INDEX,
    SNAPSHOT_SIZE,
    pack,
    unpack,
)
from teleop.engine.seqlock import SeqlockReader, SeqlockWriter
from teleop.events import SetMaterial
from teleop.runtime import ManualClock

NO_WORKER = EngineConfig(realtime_priority=False, scan_worker=False)
# A bound on an engine's start (its first session, and with a scan surface its first scan)
# against a hang, never a timing check: on a loaded 2-core host (load 11-14, the suite's two
# workers beside other work) starts took over the product's 60 s default.
START_S = 180.0

# -- the schema ---------------------------------------------------------------------------------


def _distinct(k: int, f) -> object:
    """A value for field `f` unlike its default and unlike every other field's."""
    slot = f.metadata["slot"]
    if slot.kind == "number":
        return 0.5 + k
    if slot.kind == "count":
        return 3 + k
    if slot.kind == "flag":
        return True
    if slot.kind == "choice":
        return slot.choices[-1]
    if slot.kind == "counts":
        return tuple(range(k, k + slot.size))
    return np.arange(slot.size, dtype=float) + 0.25 * k


def test_every_snapshot_field_round_trips_through_the_shared_layout() -> None:
    """The dataclass is the schema: each field has its own place in the layout, and what the
    writer packs the typed reader gives back (a field added to the dataclass is in both)."""
    names = [f.name for f in fields(EngineSnapshot)]
    assert [c.name for c in COLUMNS] == names == list(LAYOUT)
    offsets = sorted(LAYOUT.values())
    assert offsets[0][0] == SEQ_INDEX + 1
    for (o1, s1), (o2, _) in itertools.pairwise(offsets):
        assert o1 + s1 == o2  # packed, no overlap
    assert offsets[-1][0] + offsets[-1][1] == SNAPSHOT_SIZE
    values = {f.name: _distinct(k, f) for k, f in enumerate(fields(EngineSnapshot))}
    buf = np.zeros(SNAPSHOT_SIZE)
    pack(EngineSnapshot(**values), buf)
    back = unpack(buf)
    for name, value in values.items():
        got = getattr(back, name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(got, value, err_msg=name)
        else:
            assert got == value and type(got) is type(value), name
    empty = unpack(np.zeros(SNAPSHOT_SIZE))
    assert not empty.alive and empty.robot == "panda" and empty.model == ""


def test_the_recorded_tick_and_its_json_schema_come_from_one_table(tmp_path: Path) -> None:
    """The recording's tick columns are listed once: the schema written into the file and
    each tick's record carry the same names, in the same order, of the declared JSON types."""
    import json

    from teleop.record.recording import _TICK_SCHEMA, TICK_COLUMNS, tick_record
    from teleop.session import Session

    names = [name for name, _, _ in TICK_COLUMNS]
    assert list(_TICK_SCHEMA["properties"]) == names
    with Session(Config()) as session:
        record = tick_record(session.step(session.dt_s))
    assert list(record) == names
    python_types = {"integer": int, "number": float, "array": list, "boolean": bool, "string": str}
    for name, kind, _ in TICK_COLUMNS:
        assert isinstance(record[name], python_types[kind]), name
    json.dumps(record)  # JSON as it stands


def test_the_seqlock_reader_skips_a_frame_left_mid_write_and_never_raises() -> None:
    """A writer preempted mid-write leaves the sequence odd: the reader waits a bounded time,
    then returns the last good copy (None before any) and counts the skip."""
    buf = np.zeros(SNAPSHOT_SIZE)
    fake_s = [0.0]

    def now_s() -> float:
        """A clock that moves 1 ms each time it is read: the wait is bounded by its own count."""
        fake_s[0] += 1e-3
        return fake_s[0]

    reader = SeqlockReader(buf, wait_s=0.02, now_s=now_s)
    buf[SEQ_INDEX] = 3.0  # odd: a write in progress that never ends
    assert reader.read() is None
    assert fake_s[0] < 0.02 + 0.005  # bounded: it gave up once wait_s had passed on its clock
    assert reader.skipped == 1
    writer = SeqlockWriter(buf)  # a new writer starts from an even number
    writer.write(EngineSnapshot(step=7, alive=True))
    good = reader.read()
    assert good is not None and unpack(good).step == 7
    buf[SEQ_INDEX] += 1.0  # stuck mid-write again
    again = reader.read()
    assert again is not None and unpack(again).step == 7 and reader.skipped == 2


# -- the loop, in this process, on a manual clock -------------------------------------------------


class _Loop:
    """An `EngineLoop` on a `ManualClock` with an in-process pipe: the test is the UI."""

    def __init__(
        self,
        config: Config,
        tmp: Path,
        engine: EngineConfig = NO_WORKER,
        mpc_conn: object = None,
    ) -> None:
        self.ui, engine_end = mp.Pipe()
        self.buf = np.zeros(SNAPSHOT_SIZE)
        self.clock = ManualClock()
        self.loop = EngineLoop(
            engine_end,
            SeqlockWriter(self.buf),
            config,
            engine,
            str(tmp),
            clock=self.clock,
            mpc_conn=mpc_conn,
        )
        self.loop.start()
        self.replies: list[object] = []
        self.take()
        assert isinstance(self.replies[0], Ready)

    def take(self) -> list[object]:
        """The replies the loop sent since the last call."""
        new = []
        while self.ui.poll():
            new.append(self.ui.recv())
        self.replies += new
        return new

    def run(self, ticks: int, command: Callable[[int], object | None] | None = None) -> None:
        """`ticks` steps; `command(k)` (when given and not None) is sent before step k."""
        for k in range(ticks):
            message = None if command is None else command(k)
            if message is not None:
                self.ui.send(message)
            assert self.loop.step()
        self.take()

    def snap(self) -> EngineSnapshot:
        return unpack(self.buf)


@pytest.fixture
def loop(tmp_path: Path) -> Iterator[_Loop]:
    test_loop = _Loop(Config(), tmp_path)
    yield test_loop
    test_loop.loop.close()


def _every(n: int, message: object) -> Callable[[int], object | None]:
    """`message` every `n` ticks (a 20 Hz browser at n = 50)."""
    return lambda k: message if k % n == 0 else None


def test_the_watchdog_holds_the_slave_when_input_stops(loop: _Loop) -> None:
    anchor = loop.loop.anchor_world_m.copy()
    here = Target(tuple(anchor))
    loop.run(400, _every(50, here))
    loop.run(1, lambda k: here)
    assert not loop.snap().held
    loop.run(199)  # silence, just under the 0.2 s watchdog
    assert not loop.snap().held
    loop.run(100)
    snap = loop.snap()
    assert snap.held and loop.loop.counters["watchdog_holds"] == 1
    target = snap.slave_target_world_m
    loop.run(100)
    later = loop.snap()
    np.testing.assert_array_equal(later.slave_target_world_m, target)
    assert np.linalg.norm(later.feedback_force_n) == 0.0  # faded out
    loop.run(100, _every(50, here))
    assert not loop.snap().held  # the next target resumes it


@pytest.mark.parametrize(
    ("gap_ms", "tier"), [(30, "late_tick"), (150, "late_tick"), (500, "hold"), (5000, "hold")]
)
def test_a_host_stall_is_a_fault_of_its_tier_and_the_session_goes_on(
    loop: _Loop, gap_ms: int, tier: str
) -> None:
    """A clock jump past the stall threshold (a host pause) is a fault, reported with its gap: a
    late tick (under the 200 ms watchdog) rides through without a hold, a longer one holds; the
    master never moved, so the slave follows again once the feedback has faded."""
    here = Target(tuple(loop.loop.anchor_world_m))
    loop.run(200, _every(50, here))
    assert not loop.snap().faulted
    loop.clock.advance(gap_ms * 1_000_000)
    loop.ui.send(here)  # the browser's samples queued during the pause: the watchdog is fed
    loop.run(1)
    snap = loop.snap()
    assert snap.faults == 1 and snap.last_stall_ms >= gap_ms and snap.fault_tier == tier
    assert snap.faulted == (tier == "hold")
    assert snap.faults_by_tier == ((1, 0, 0) if tier == "late_tick" else (0, 1, 0))
    faults = [r for r in loop.replies if isinstance(r, Fault)]
    assert len(faults) == 1 and faults[0].kind == "stall" and faults[0].gap_ms >= gap_ms
    loop.run(200, _every(50, here))
    snap = loop.snap()
    assert not snap.faulted and snap.stalls == 1  # counters are published every 50 ticks
    assert loop.loop.grid is not None and loop.loop.grid.dropped >= gap_ms - 1


def test_targets_are_in_the_world_frame_and_the_engine_applies_its_own_scale(
    loop: _Loop,
) -> None:
    """The page sends where the gizmo is; whatever the Scale slider set, the slave target lands
    there and the handle is published where it is in the world."""
    loop.run(1, lambda k: Set({"teleop.mapping.scale": 2.0}))
    assert any(isinstance(r, Rebuilt) for r in loop.replies)
    anchor = loop.loop.anchor_world_m.copy()
    goal = anchor + np.array([0.0, 0.03, -0.01])
    loop.run(1500, _every(50, Target(tuple(goal))))
    snap = loop.snap()
    assert snap.scale == 2.0
    np.testing.assert_allclose(snap.anchor_world_m, anchor)
    np.testing.assert_allclose(snap.slave_target_world_m, goal, atol=1e-4)
    np.testing.assert_allclose(snap.master_target_world_m, goal, atol=1e-9)
    np.testing.assert_allclose(snap.handle_world_m, goal, atol=1e-3)
    np.testing.assert_allclose(snap.tool_world_m, goal, atol=5e-3)


def test_bad_commands_are_refused_and_the_loop_keeps_running(loop: _Loop) -> None:
    bad = [
        SendEvent(SetMaterial("nowhere", "steel")),
        Set({"haptics.ramp_t0_s": "fast"}),
        SwitchRobot("ur5"),
        Record("/proc/no/such/dir/x.mcap"),
        ("teleport", None),  # no command at all
        Target(("a", "b")),  # type: ignore[arg-type]
    ]
    loop.run(len(bad), lambda k: bad[k])
    loop.run(60)
    rejected = [r for r in loop.replies if isinstance(r, Rejected)]
    errors = " | ".join(r.error for r in rejected)
    for needle in ("nowhere", "ramp_t0_s", "ur5", "/proc/no/such", "teleport"):
        assert needle in errors
    assert [r.command for r in rejected] == ["event", "set", "robot", "record", "tuple", "target"]
    snap = loop.snap()
    assert snap.rejected_commands == len(bad) and snap.step >= 60


def test_a_robot_switch_rebuilds_the_session(loop: _Loop) -> None:
    loop.run(1, lambda k: SwitchRobot("tx60l"))
    assert Rebuilt("tx60l") in loop.replies
    loop.run(1)
    snap = loop.snap()
    assert snap.robot == "tx60l" and snap.nq == 6 and snap.joints_rad.size == 6


# -- 000's MPC off the tick; the snapshot written straight into the shared array ----------------

MPC_SETTINGS = {
    "teleop.controller.mode": "hybrid_force",
    "haptics.sensorless.enabled": True,
    "teleop.controller.hybrid.force_law": "mpc",
    # A faster approach to the block: the MPC solves from the first contact, ~300 ticks in.
    "teleop.controller.hybrid.max_amendment_speed_m_s": 0.1,
}
MPC_CONFIG = apply_overrides(Config(), MPC_SETTINGS, "test")
HANG_S = 60.0  # a bound against a hang, never a timing check


def _press(loop: _Loop) -> Target:
    """A target 3 cm below the tool's home: the hybrid controller presses the block."""
    return Target(tuple(loop.loop.anchor_world_m + np.array([0.0, 0.0, -0.03])))


def _mpc_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "telehaptics-mpc"]


@dataclass
class _MpcRun:
    """What a pressing run with the MPC saw, tick by tick."""

    loop: _Loop
    worker: MpcWorker
    compared: int = 0  # ticks whose shared array was checked against the dataclass path
    mismatches: list[tuple[int, list[str]]] = field(default_factory=list)
    covered: set[str] = field(default_factory=set)  # fields off their default in some tick


@pytest.fixture(scope="module")
def mpc_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[_MpcRun]:
    """600 ticks of 000's MPC on the EKF, pressing the block, on a manual clock, with the MPC
    worker process the engine uses; each tick's shared array is held to `pack` of the typed
    snapshot (`EngineLoop._engine_snapshot`)."""
    worker = MpcWorker()
    loop = _Loop(MPC_CONFIG, tmp_path_factory.mktemp("mpc"), mpc_conn=worker.engine_end)
    engine_loop = loop.loop
    write = engine_loop._write_snapshot
    run = _MpcRun(loop, worker)

    def checked(s: object) -> None:
        expected = np.zeros(SNAPSHOT_SIZE)
        pack(engine_loop._engine_snapshot(s), expected)  # type: ignore[arg-type]
        write(s)  # type: ignore[arg-type]
        run.compared += 1
        got = loop.buf
        same = (got == expected) | (np.isnan(got) & np.isnan(expected))
        differ = (got != DEFAULT_ROW) & ~(np.isnan(got) & np.isnan(DEFAULT_ROW))
        for c in COLUMNS:
            where = slice(c.offset, c.offset + c.slot.size)
            if differ[where].any():
                run.covered.add(c.name)
        if not same[1:].all():
            names = [c.name for c in COLUMNS if not same[c.offset : c.offset + c.slot.size].all()]
            run.mismatches.append((int(got[LAYOUT["step"][0]]), names))

    engine_loop._write_snapshot = checked  # type: ignore[method-assign]
    press = _every(50, _press(loop))
    loop.run(600, press)
    mpc = engine_loop.mpc_worker
    assert mpc is not None
    while mpc.solves == 0:  # the process's pace is not the manual clock's: wait for a plan
        assert worker.engine_end.poll(HANG_S), "the MPC process never answered"
        loop.run(4, press)  # a period: the tick takes it
    loop.run(100, press)
    yield run
    loop.loop.close()
    worker.stop()


def test_the_direct_writer_fills_the_shared_array_as_pack_does(mpc_run: _MpcRun) -> None:
    """The tick writes its snapshot straight into the shared array; for every tick of a
    pressing run it is the array `pack` makes of the typed snapshot, bit for bit."""
    assert mpc_run.compared >= 700
    assert not mpc_run.mismatches, mpc_run.mismatches[:5]
    # The run reached what a tick writes: contact, friction, the estimates, the MPC, the stats.
    for name in (
        "step",
        "q_rad",
        "handle_world_m",
        "master_target_world_m",
        "contact_point_world_m",
        "contact_force_world_n",
        "normal_force_n",
        "friction_n",
        "model",
        "in_contact",
        "estimated_force_world_n",
        "predicted_normal",
        "stiffness_n_per_m",
        "mpc_plan_age_ms",
        "mpc_solves",
        "rate_hz",
        "targets_received",
        "controller_mode",
    ):
        assert name in mpc_run.covered, name


def test_the_engine_solves_the_mpc_off_the_tick_and_publishes_the_plans_age(
    mpc_run: _MpcRun,
) -> None:
    loop = mpc_run.loop
    mpc = loop.loop.mpc_worker
    assert isinstance(mpc, AsyncMpc) and isinstance(mpc.backend, PipeBackend) and mpc.alive
    estimator = loop.loop.session.contact_estimator
    assert estimator is not None and estimator.mpc is mpc  # the session's solver, swapped
    assert mpc.posed > 0 and mpc.solves > 0  # the fixture waited for the process's plans
    loop.run(1)
    snap = loop.snap()
    assert snap.mpc_solves == mpc.solves >= 1
    # On the engine's (manual) clock: since the plan's problem was posed, 1 ms a tick.
    assert snap.mpc_plan_age_ms == mpc.plan_age_ms()
    assert mpc.plan is not None and 0.0 < snap.mpc_plan_age_ms <= 1e-6 * loop.clock.now_ns()
    assert snap.stiffness_n_per_m > 0


def test_a_rebuild_stops_the_old_mpc_worker_and_close_leaves_no_thread(tmp_path: Path) -> None:
    others = set(_mpc_threads())  # other loops' workers (the module's fixture)
    loop = _Loop(MPC_CONFIG, tmp_path)
    try:
        first = loop.loop.mpc_worker  # no worker process given: a thread
        assert isinstance(first, AsyncMpc) and isinstance(first.backend, ThreadBackend)
        assert first.alive
        loop.run(1, lambda k: Reset())
        second = loop.loop.mpc_worker
        assert isinstance(second, AsyncMpc) and second is not first
        assert not first.alive and second.alive
    finally:
        loop.loop.close()
    assert loop.loop.mpc_worker is None and not second.alive
    assert set(_mpc_threads()) <= others


def test_a_recording_keeps_the_mpc_in_the_tick_and_replays_bit_for_bit(tmp_path: Path) -> None:
    """A recorded session solves synchronously, as the headless replay does: the replay gives
    the engine's run back exactly. Once recording stops, the MPC goes off the tick."""
    from teleop.record.scripted import replay_file

    loop = _Loop(MPC_CONFIG, tmp_path)
    try:
        path = tmp_path / "mpc.mcap"
        loop.run(1, lambda k: Record(str(path)))
        estimator = loop.loop.session.contact_estimator
        assert estimator is not None and type(estimator.mpc) is MpcSolver
        assert loop.loop.mpc_worker is None
        loop.run(500, _every(50, _press(loop)))
        assert len(estimator.mpc.solve_us) > 20  # the MPC ran, in the tick
        loop.run(1, lambda k: Record(None))
        assert any(isinstance(r, Recorded) for r in loop.replies)
        assert isinstance(loop.loop.mpc_worker, AsyncMpc)
        assert estimator.mpc is loop.loop.mpc_worker
    finally:
        loop.loop.close()
    result = replay_file(path)
    assert result["ok"], result["deviation"]
    assert all(d["max"] == 0.0 for d in result["deviation"].values())


# -- the engine process --------------------------------------------------------------------------


def _wait(
    engine: Engine,
    predicate: Callable[[EngineSnapshot], bool],
    what: str,
    timeout_s: float = 30.0,
    target: Target | None = None,
) -> EngineSnapshot:
    """Polls the snapshot until `predicate` holds (sending `target` at 20 Hz when given, so
    the watchdog stays quiet); the deadline is generous: a loaded host is slow, not wrong."""
    deadline = time.monotonic() + timeout_s
    snap = engine.snapshot()
    while time.monotonic() < deadline:
        if target is not None:
            engine.send(target)
        snap = engine.snapshot()
        if predicate(snap):
            return snap
        assert engine.poll_error() is None, engine.error
        time.sleep(0.05)
    raise AssertionError(
        f"timed out waiting for {what}; last snapshot step {snap.step}, faulted {snap.faulted}, "
        f"held {snap.held}, resume distance {snap.resume_distance_m:.4g} m, handle "
        f"{snap.handle_world_m}, fault pose {snap.fault_pose_world_m}, target "
        f"{snap.master_target_world_m}, stalls {snap.stalls}, faults {snap.faults}"
    )


@pytest.fixture(scope="module")
def engine() -> Iterator[Engine]:
    # Faults past 0.5 s only: on a loaded host (load 9 on 2 cores) the process is descheduled
    # for tens of ms many times a second, and with the 20 ms default it stayed faulted. The
    # stall test's SIGSTOP is 1 s; the threshold's own logic is tested on a manual clock above.
    safety = replace(Config().teleop.safety, stall_threshold_s=0.5)
    config = replace(Config(), teleop=replace(Config().teleop, safety=safety))
    with Engine(config, NO_WORKER, start_timeout_s=START_S) as e:
        yield e


def _here(engine: Engine, offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Target:
    """A target `offset_m` from the mapping's anchor (the tool's home), world frame."""
    return Target(tuple(engine.snapshot().anchor_world_m + np.asarray(offset_m)))


@pytest.mark.slow
def test_engine_runs_and_follows_targets(engine: Engine) -> None:
    _wait(engine, lambda s: s.alive and s.step > 0, "the first ticks")
    start = engine.snapshot()
    for k in range(40):  # 20 Hz for 2 s, 2 cm along +y
        engine.send(_here(engine, (0.0, 0.0005 * k, 0.0)))
        time.sleep(0.05)
    # The counters are published every 50 ticks, and a loaded host can make the test's own
    # 20 Hz sends lapse past the watchdog (a hold the next target releases): wait on all three.
    snap = _wait(
        engine,
        lambda s: (
            s.tool_world_m[1] - start.anchor_world_m[1] > 0.015
            and s.targets_received >= 40
            and not s.held
        ),
        "the tool to follow",
        target=_here(engine, (0.0, 0.02, 0.0)),
    )
    assert snap.step > start.step
    assert engine.skipped_reads >= 0 and engine.scheduler == "other"


@pytest.mark.slow
def test_a_host_stall_in_the_engine_process_is_noticed(engine: Engine) -> None:
    """SIGSTOP pauses the engine process as the VM's own pauses do: the next tick sees the gap,
    counts a stall and reports it; the master never moved, so the slave follows again."""
    here = _here(engine)
    # The fault resumes once the master is back within resume_distance_m (5 mm) of where the
    # stall caught it, and this test then holds the master at `here`: so the stall must catch
    # the master at `here`. The test before leaves it 2 cm away; waiting on "no fault" alone
    # let SIGSTOP land mid-move, and the fault then never cleared (CI, stop 24).
    _wait(
        engine,
        lambda s: (
            not s.faulted
            and not s.held
            and float(np.linalg.norm(s.master_target_world_m - np.asarray(here.world_m))) < 1e-6
            and float(np.linalg.norm(s.handle_world_m - np.asarray(here.world_m))) < 1e-3
        ),
        "the master to settle at home",
        target=here,
    )
    faults = engine.snapshot().faults
    os.kill(engine.process.pid, signal.SIGSTOP)
    time.sleep(1.0)
    os.kill(engine.process.pid, signal.SIGCONT)
    _wait(engine, lambda s: s.faults > faults, "the fault", 60, here)
    # The operator brings the master back to the pose the fault published (as the page shows
    # it): that, not `here`, is what releases it. The settle above is not always enough: the
    # fault's pose was once seen 14 mm from a handle published at home (ci3 of 820c387; cause
    # not found yet), and a test holding the master at `here` then never saw the fault clear.
    back = Target(tuple(engine.snapshot().fault_pose_world_m))
    _wait(engine, lambda s: not s.faulted, "the fault to clear", 60, back)
    # The reply names this gap (a host pause past 0.5 s may have been reported beside it);
    # replies are taken when the client polls.
    _wait(
        engine,
        lambda s: (
            engine.poll_error() is None
            and any(f.kind == "stall" and f.gap_ms >= 990.0 for f in engine.faults)
        ),
        "the stall's reply",
        target=here,
    )


@pytest.mark.slow
def test_the_engine_records_a_replayable_session(engine: Engine, tmp_path: Path) -> None:
    from teleop.record.recording import read_recording
    from teleop.record.scripted import replay

    path = tmp_path / "browser.mcap"
    engine.send(Record(str(path)))
    # Recording starts a fresh session (a rebuild, slower on a loaded host): wait for it.
    _wait(engine, lambda s: s.recording, "recording", target=_here(engine))
    step0 = engine.snapshot().step
    k = 0
    while engine.snapshot().step < step0 + 600:  # moving targets until 600 ticks are recorded
        engine.send(_here(engine, (0.0, 0.0002 * min(k, 20), 0.0)))
        k += 1
        time.sleep(0.05)
    engine.send(Record(None))
    _wait(engine, lambda s: not s.recording, "the recording to stop", target=_here(engine))
    engine.poll_error()
    assert engine.last_recording is not None and engine.last_recording.path == str(path)
    recording = read_recording(path)
    assert len(recording.ticks) > 500 and not recording.truncated
    assert recording.header["provenance"]["source"] == "browser session"
    # A live session's recording re-runs bit for bit, like a scripted one.
    report = replay(recording, tolerance=0.0)
    assert report["ok"], (report["deviation"], recording.events[:20], recording.config.robot)


@pytest.mark.slow
def test_a_killed_engine_is_noticed() -> None:
    e = Engine(Config(), NO_WORKER)
    pid = e.process.pid
    os.kill(pid, signal.SIGKILL)
    e.process.join(5)
    assert "exited" in (e.poll_error() or "")
    e.stop()
    assert not e.alive()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


@pytest.mark.slow
def test_a_bad_config_fails_at_start_with_the_engines_error() -> None:
    bad = replace(Config(), scene=replace(Config().scene, block_material="unobtainium"))
    with pytest.raises(EngineError, match="unobtainium"):
        Engine(bad, NO_WORKER)


@pytest.mark.slow
def test_an_obstacle_reaches_the_haptic_surface_without_blocking_the_engine() -> None:
    """The scan and the reconstruction (~1 s) run in the worker: the engine ticks on while the
    scan is in flight, and the most any tick spent on scan work (requests, reading the file,
    swapping the index in), by the engine thread's own CPU clock, stays small."""
    from teleop.events import AddObstacle

    config = replace(Config(), scene=replace(Config().scene, contact_surface="scan"))
    with Engine(config, EngineConfig(realtime_priority=False), start_timeout_s=START_S) as engine:
        assert engine.scan is not None and engine.scan.haptic  # the first scan, at start
        here = _here(engine)
        snap = _wait(engine, lambda s: s.surface_version == 1, "the first surface", target=here)
        during0 = snap.ticks_during_scan
        post = AddObstacle("post", (0.307, 0.08, 0.51), (0.04, 0.04, 0.04), "steel")
        engine.send(SendEvent(post))
        snap = _wait(engine, lambda s: s.surface_version == 2, "the rescan", 60, target=here)
        engine.poll_error()
        assert engine.scan is not None
        assert engine.scan.version == 2 and "post" in engine.scan.label_names
        assert any(obj[0] == "post" for obj in engine.scan.objects)
        # A scan run inside a tick would leave no tick to run while it is in flight.
        assert snap.ticks_during_scan - during0 > 50, snap.ticks_during_scan
        assert snap.scan_work_max_ms < 25.0
        assert snap.swap_ms > 0.0


@pytest.mark.slow
def test_a_scan_that_sees_nothing_is_reported_and_the_engine_goes_on() -> None:
    with Engine(Config(), EngineConfig(realtime_priority=False)) as engine:
        here = _here(engine)
        # Simulation haptics: the worker scans for the page; aim the scanner at the sky.
        engine.send(Set({"scene.scanner.look_at_offset_m": [0.0, 0.0, 5.0]}))

        def failed() -> bool:
            engine.poll_error()
            return bool(engine.scan_failures)

        _wait(engine, lambda s: failed(), "the failed scan to be reported", 60, target=here)
        assert "looking at the table" in engine.scan_failures[-1].error
        assert engine.poll_error() is None and engine.alive()
        # The same setting with scan haptics: the first scan of the rebuilt session fails, the
        # command is refused with the reason, and the old session runs on.
        engine.send(Set({"scene.contact_surface": "scan"}))
        _wait(engine, lambda s: bool(engine.rejected), "the refusal", 60, target=here)
        assert "looking at the table" in engine.rejected[-1].error
        # The old configuration is rebuilt (a fresh session: step 0) and ticks.
        snap = _wait(engine, lambda s: s.step > 500, "the old session to tick", target=here)
        assert snap.surface_mode == "simulation"


@pytest.mark.slow
def test_the_normal_force_assist_holds_the_force_in_the_engine() -> None:
    """The page's assist switch, as the engine gets it: a `Set` that turns on the sensorless
    drives and the hybrid controller; the operator's target only slides along x."""
    from tests._host import ignoring_host_pauses

    # The target steps 5 cm down at once: a VM pause during the descent would hold the slave
    # above the block for good (see tests/_host.py). This test is of the assist.
    config = ignoring_host_pauses(Config())
    with Engine(config, NO_WORKER, start_timeout_s=START_S) as engine:
        engine.send(
            Set(
                {
                    "teleop.controller.mode": "hybrid_force",
                    "haptics.sensorless.enabled": True,
                    "teleop.controller.hybrid.desired_force_n": 20.0,
                    "teleop.controller.hybrid.force_law": "mpc",  # 000's MPC on the EKF
                }
            )
        )
        _wait(engine, lambda s: s.controller_mode == "hybrid_force", "the assist", 60)
        # Paced by the engine's simulated time, not the wall clock: on a loaded host the engine
        # drops ticks and a fixed 6 s of wall time may not even reach the block.
        press = _here(engine, (0.0, 0.0, -0.05))
        touched = _wait(engine, lambda s: s.in_contact, "contact with the block", 120, press)
        _wait(engine, lambda s: s.t_s >= touched.t_s + 1.0, "1 s of pressing", 120, press)
        forces: list[float] = []
        start_t_s = engine.snapshot().t_s
        deadline = time.monotonic() + 120.0
        while True:  # 1 cm along +x over 3 s of simulated time, at 20 Hz
            snap = engine.snapshot()
            slid_s = snap.t_s - start_t_s
            engine.send(_here(engine, (0.01 * min(1.0, slid_s / 3.0), 0.0, -0.05)))
            if slid_s >= 1.0:
                forces.append(float(np.linalg.norm(snap.contact_force_world_n)))
            if slid_s >= 3.0:
                break
            assert time.monotonic() < deadline, f"the slide took over 120 s (t = {snap.t_s})"
            time.sleep(0.05)
        estimated = np.linalg.norm(snap.estimated_force_world_n)
        assert engine.poll_error() is None
    # The EKF's estimate of the rigid block: stiffer than the soft materials' (sponge 759 N/m,
    # the forearm 561-3365 N/m). Since the EKF estimates the contact point (000: the tool's
    # centre at the first sensed touch, not pybullet's point) the rigid block reads about 1e4
    # N/m in the engine (9.7e3 seen), that point's error dominating the depth; 1e4 < k before.
    assert 4e3 < snap.stiffness_n_per_m <= 1e7, snap.stiffness_n_per_m
    assert not math.isnan(snap.stiffness_std_n_per_m)
    # A loose bound: in real time on a loaded 2-core host ticks are dropped and the 20 Hz target
    # stream runs against a slower simulated clock (the deterministic tests hold it to 2-15 %).
    assert abs(float(np.median(forces)) - 20.0) < 8.0, np.median(forces)
    assert abs(estimated - 20.0) < 6.0
