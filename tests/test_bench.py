"""The loop bench: its plain reference loop, the ratio, `--session` presets and `--rate`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as p
import pytest

from scene.robots import RobotModel
from scene.world import PhysicsWorld
from teleop.bench.loop import SESSION_PRESETS, bench_config, run_bench
from teleop.bench.reference import ReferenceLoop, orientation_error
from teleop.config import Config
from teleop.master.sources import press_slide_path
from teleop.runtime import run_deterministic
from teleop.session import Session

TELEHAPTICS = Path(sys.executable).with_name("telehaptics")


def _pressed(part: dict[str, Any]) -> None:
    """The loop's tool pressed the block during the timed steps."""
    assert part["contact_share"] > 0.0
    assert part["normal_force_n_median"] > 0.0


def test_the_cli_offers_exactly_the_presets() -> None:
    from web import cli

    assert tuple(SESSION_PRESETS) == cli.BENCH_SESSIONS


def test_the_default_bench_config_is_the_base_itself() -> None:
    base = Config()
    config, overrides = bench_config(base)
    assert config is base and overrides == {}


def test_the_full_preset_switches_every_controller_on(panda: RobotModel) -> None:
    config, overrides = bench_config(Config(), "full")
    assert overrides == dict(SESSION_PRESETS["full"])
    hybrid = config.teleop.controller.hybrid
    assert config.haptics.sensorless.enabled and config.teleop.controller.mode == "hybrid_force"
    assert hybrid.force_source == "estimated" and hybrid.force_law == "mpc"
    with Session(config, robot=panda) as session:
        assert session.drive is not None and session.contact_estimator is not None


def test_a_rate_sets_the_physics_step_and_the_paced_period() -> None:
    config, overrides = bench_config(Config(), "default", 4000.0)
    assert config.scene.dt_s == config.teleop.runtime.period_s == 1.0 / 4000.0
    assert config.teleop.runtime.late_threshold_s == 0.5 / 4000.0  # under one period
    assert set(overrides) == {
        "scene.dt_s",
        "teleop.runtime.period_s",
        "teleop.runtime.late_threshold_s",
    }


@pytest.mark.parametrize("rate_hz", [0.0, -5.0, 20_000.0, math.nan, math.inf])
def test_a_rate_the_loop_cannot_take_is_refused_naming_the_flag(rate_hz: float) -> None:
    with pytest.raises(ValueError, match=r"--rate must be > 0 and <= 10000 Hz"):
        bench_config(Config(), "default", rate_hz)


def test_an_unknown_preset_is_refused_naming_the_choices() -> None:
    with pytest.raises(ValueError, match=r"--session 'turbo'; use one of default, full"):
        bench_config(Config(), "turbo")


def test_a_rate_the_hybrid_period_cannot_divide_names_the_flag() -> None:
    """700 Hz: the outer loop's 4 ms is 2.8 ticks."""
    with pytest.raises(ValueError, match=r"--rate 700: hybrid force: period_s=0.004"):
        run_bench("panda", 10, 0.0, session="full", rate_hz=700.0)


def test_a_bad_rate_on_the_command_line_is_a_json_error() -> None:
    proc = subprocess.run(
        [str(TELEHAPTICS), "bench", "--rate", "0", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert "--rate" in json.loads(proc.stdout)["error"]


def test_the_orientation_error_is_the_rotation_vector() -> None:
    axis = np.array((1.0, 2.0, -0.5)) / np.linalg.norm((1.0, 2.0, -0.5))
    for angle in (0.0, 0.3, 3.0):
        quat = np.append(math.sin(0.5 * angle) * axis, math.cos(0.5 * angle))
        np.testing.assert_allclose(orientation_error(quat, np.array((0, 0, 0, 1.0))), angle * axis)
        np.testing.assert_allclose(orientation_error(np.array((0, 0, 0, 1.0)), quat), -angle * axis)


def test_the_reference_builds_the_projects_scene(robot: RobotModel) -> None:
    """The same bodies in the same places (built with plain pybullet calls), the same home."""
    config = Config()
    path = press_slide_path(config.teleop.script, config.scene.clearance_m, loop=True)
    with ReferenceLoop(config, robot, path) as ref, PhysicsWorld(robot, config.scene) as world:
        assert p.getNumBodies(physicsClientId=ref.client) == 4  # ground, table, block, robot
        for name in ("table", "block"):
            body = world.objects[name].body
            np.testing.assert_allclose(
                p.getAABB(body, physicsClientId=ref.client),
                p.getAABB(body, physicsClientId=world.client),
            )
        assert tuple(ref.joints) == world.joint_indices and ref.tool_link == world.tool_link
        home = p.getLinkState(world.robot_body, world.tool_link, physicsClientId=world.client)
        np.testing.assert_allclose(ref._anchor_m, home[4], atol=1e-12)


def test_the_reference_presses_the_block(robot: RobotModel) -> None:
    """After the approach, the plain loop presses 5 mm in: about K 5 mm = 17.5 N."""
    config = Config()
    path = press_slide_path(config.teleop.script, config.scene.clearance_m, loop=True)
    with ReferenceLoop(config, robot, path) as ref:
        run_deterministic(ref, 1000)
        forces: list[float] = []
        stats = run_deterministic(ref, 400, on_step=forces.append)
    assert stats.stage_ns.shape == (400, 5) and (stats.stage_ns > 0).all()
    assert min(forces) > 10.0 and float(np.median(forces)) == pytest.approx(17.5, rel=0.15)


@pytest.mark.slow
def test_the_bench_reports_the_reference_and_the_ratio() -> None:
    result = run_bench("panda", free_steps=300, paced_seconds=0.0)
    assert result["session"] == {
        "name": "default",
        "overrides": {},
        "rate_hz": 1000.0,
        "controllers": result["session"]["controllers"],
    }
    ref = result["reference"]
    assert set(ref) >= {
        "steps",
        "steps_per_s",
        "steps_per_s_p50",
        "step_us",
        "contact_share",
        "normal_force_n_median",
    }
    assert ref["steps"] == result["free_run"]["steps"] == 300
    assert set(ref["step_us"]) == {"p50", "p99"} and ref["steps_per_s_p50"] > 0
    _pressed(ref)
    _pressed(result["free_run"])
    ratio = result["ratio_vs_reference"]
    assert math.isfinite(ratio) and ratio > 0
    expected = result["free_run"]["steps_per_s_p50"] / ref["steps_per_s_p50"]
    assert ratio == pytest.approx(expected, abs=1e-3)
    controllers = result["session"]["controllers"]
    assert not (controllers["sensorless"] or controllers["hybrid_force"] or controllers["ekf"])
    assert "mpc" not in controllers and "paced" not in result
    floor = result["floor"]  # teleop.bench.floor, over the same 300 ticks of each loop
    assert floor["project"]["calls_per_tick"] > floor["reference"]["calls_per_tick"] == 8.0
    assert math.isfinite(floor["ratio_ceiling"]) and floor["ratio_ceiling"] > 0


@pytest.mark.slow
def test_the_full_session_runs_every_controller() -> None:
    result = run_bench("panda", free_steps=300, paced_seconds=0.0, session="full")
    assert result["session"]["overrides"] == dict(SESSION_PRESETS["full"])
    c = result["session"]["controllers"]
    assert c["sensorless"] and c["hybrid_force"] and c["ekf"] and c["force_law"] == "mpc"
    assert c["estimated_force_n_median"] > 0.0  # the sensorless estimate
    assert c["predicted_normal_share"] == 1.0  # the hybrid controller's normal
    assert c["stiffness_n_per_m_median"] is not None and c["stiffness_n_per_m_median"] > 0
    mpc = c["mpc"]
    assert mpc["solves"] == 300 // 4  # one per 4 ms outer period
    assert mpc["solve_us"]["p50"] > 0 and mpc["tick_us_without_solve"]["p50"] > 0
    _pressed(result["free_run"])
    _pressed(result["reference"])
    assert math.isfinite(result["ratio_vs_reference"]) and result["ratio_vs_reference"] > 0


@pytest.mark.slow
def test_a_4_khz_bench_still_presses_the_block() -> None:
    result = run_bench("tx60l", free_steps=400, paced_seconds=0.0, rate_hz=4000.0)
    assert result["session"]["rate_hz"] == 4000.0
    assert result["session"]["overrides"]["scene.dt_s"] == 1.0 / 4000.0
    _pressed(result["free_run"])
    _pressed(result["reference"])


def test_rate_is_refused_outside_the_loop_bench() -> None:
    proc = subprocess.run(
        [str(TELEHAPTICS), "bench", "--filters", "--rate", "4000", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert "--rate applies to the loop bench only" in json.loads(proc.stdout)["error"]


def test_settings_parse_as_toml_values_and_reach_the_config() -> None:
    from teleop.config_io import apply_overrides, parse_settings

    settings = parse_settings(
        ["teleop.runtime.spin_s=0", "haptics.passivity = false", "web.visuals=light"]
    )
    assert settings == {
        "teleop.runtime.spin_s": 0,
        "haptics.passivity": False,
        "web.visuals": "light",  # a bare word is text
    }
    config = apply_overrides(Config(), settings)
    assert config.teleop.runtime.spin_s == 0.0 and config.haptics.passivity is False
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        parse_settings(["teleop.runtime.spin_s"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--set", "teleop.runtime.nope=1"], "unknown setting 'teleop.runtime.nope'"),
        (["--set", "=1"], "expected KEY=VALUE"),
        (["--filters", "--set", "teleop.runtime.spin_s=0"], "--set applies to the loop bench"),
    ],
)
def test_bad_settings_are_refused_before_any_run(argv: list[str], message: str) -> None:
    proc = subprocess.run(
        [str(TELEHAPTICS), "bench", *argv, "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2
    assert message in json.loads(proc.stdout)["error"]
