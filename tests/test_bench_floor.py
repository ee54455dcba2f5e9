"""The bench's floor: the time a tick spends inside pybullet and pinocchio (teleop.bench.floor).

Asserted on the program's own counters (calls per tick, nesting of the timed intervals), never
on what a call costs on this host.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from scene.config import RobotConfig
from scene.robots import load_robot
from teleop.bench.floor import CallTally, FloorRun, floor_json, run_timed, timed_calls
from teleop.bench.loop import bench_config
from teleop.bench.reference import ReferenceLoop
from teleop.config import Config
from teleop.master.sources import press_slide_path
from teleop.runtime import run_deterministic
from teleop.session import Session


def test_the_timers_count_each_call_and_put_the_functions_back() -> None:
    robot = load_robot(RobotConfig(name="panda"))
    data = robot.model.createData()
    q = np.array(robot.home_q_rad, dtype=float)
    original_crba, original_step = pin.crba, p.stepSimulation
    with timed_calls() as tally:
        assert pin.crba is not original_crba and p.stepSimulation is not original_step
        M = pin.crba(robot.model, data, q)
        pin.crba(robot.model, data, q)
        assert isinstance(pin.SE3.Identity(), pin.SE3)  # classes are left unwrapped
    assert pin.crba is original_crba and p.stepSimulation is original_step
    assert tally.calls == {"pinocchio.crba": 2} and tally.ns["pinocchio.crba"] > 0
    assert M.shape == (robot.nq, robot.nq)  # the wrapped call returns the library's result


def test_a_wrapped_function_that_raises_still_counts_and_restores() -> None:
    with pytest.raises(p.error), timed_calls() as tally:
        p.stepSimulation(physicsClientId=987)  # no such client: pybullet raises
    assert tally.calls == {"pybullet.stepSimulation": 1}
    assert not hasattr(p.stepSimulation, "__wrapped__") and type(p.stepSimulation).__name__ == (
        "builtin_function_or_method"
    )


@pytest.mark.slow
def test_each_tick_steps_pybullet_once_and_its_library_time_is_inside_the_tick() -> None:
    config, _ = bench_config(replace(Config(), robot=RobotConfig(name="panda")), "default", 1000.0)
    robot = load_robot(config.robot)
    path = press_slide_path(config.teleop.script, config.scene.clearance_m, loop=True)
    with (
        Session(config, source=path, robot=robot) as session,
        ReferenceLoop(config, robot, path) as reference,
    ):
        approach = round(config.teleop.script.approach_s / session.dt_s)
        run_deterministic(session, approach)
        run_deterministic(reference, approach)
        project_run, reference_run = run_timed(session, 50), run_timed(reference, 50)
    for run in (project_run, reference_run):
        assert run.tally.calls["pybullet.stepSimulation"] == 50
        assert run.tally.calls["pybullet.getContactPoints"] == 50
        # The library calls happen between the tick's first and last stage clock reads.
        assert (run.external_ns > 0).all() and (run.external_ns <= run.tick_ns).all()
    # The project's dynamics come from pinocchio, the reference's from pybullet alone.
    assert project_run.tally.calls["pinocchio.crba"] == 50
    assert not any(key.startswith("pinocchio.") for key in reference_run.tally.calls)
    assert floor_json(project_run, reference_run)["project"]["calls_per_tick"] > 8


def _run(tick_us: list[float], external_us: list[float], calls: int) -> FloorRun:
    tally = CallTally({"pybullet.stepSimulation": int(sum(external_us) * 1e3)}, {"x.y": calls})
    return FloorRun(
        len(tick_us),
        np.array([round(t * 1e3) for t in tick_us], dtype=np.int64),
        np.array([round(e * 1e3) for e in external_us], dtype=np.int64),
        tally,
    )


def test_the_ratio_ceiling_is_the_reference_tick_over_the_project_library_time() -> None:
    # By hand: the reference's median tick 160 us; the project's median library time 80 us:
    # with its own code free the project would run at most 160 / 80 = 2x the reference.
    project = _run([250.0, 260.0, 300.0], [70.0, 80.0, 95.0], calls=48)
    reference = _run([150.0, 160.0, 170.0], [55.0, 60.0, 65.0], calls=24)
    floor = floor_json(project, reference)
    assert floor["ratio_ceiling"] == 2.0
    assert floor["project"]["own_us_p50"] == 180.0  # median of 180, 180, 205
    assert (
        floor["project"]["calls_per_tick"] == 16.0 and floor["reference"]["calls_per_tick"] == 8.0
    )
    assert floor["project"]["external_us_per_tick_by_library"] == {"pybullet": 81.67}
