"""The impact experiment, small: one speed, the switches that the claims need."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from haptics.config import HapticsConfig
from scene.config import RobotConfig
from scene.robots import RobotModel
from teleop.config import Config
from teleop.experiments.impact import run_case

BASE = Config(robot=RobotConfig("panda"), haptics=HapticsConfig())


@pytest.mark.slow
def test_variable_stiffness_lowers_the_onset_peak_at_0_1_m_s(panda: RobotModel) -> None:
    off, _ = run_case(BASE, 0.1, ramp=False, lowpass=False, passivity=False, robot=panda)
    on, _ = run_case(BASE, 0.1, ramp=True, lowpass=False, passivity=False, robot=panda)
    assert on["peak_feedback_n"] < off["peak_feedback_n"]
    # Without S(t) the impulse (003 eq 8-11) saturates the device; with it the peak is the
    # holding force.
    assert off["peak_feedback_n"] == pytest.approx(12.0)
    assert on["peak_feedback_n"] == pytest.approx(on["holding_feedback_n"], rel=0.02)
    assert off["peak_normal_force_n"] > 100.0  # the impulse itself, before shaping


def test_passivity_controller_keeps_the_injected_energy_non_positive(panda: RobotModel) -> None:
    """Tolerance 1e-9 J: the controller zeroes the balance whenever the hand moves."""
    without, _ = run_case(BASE, 0.1, ramp=True, lowpass=True, passivity=False, robot=panda)
    with_pc, _ = run_case(BASE, 0.1, ramp=True, lowpass=True, passivity=True, robot=panda)
    assert without["energy_injected_j"] > 1e-3  # S(t) and the filter's lag generate energy
    assert with_pc["energy_injected_j"] <= 1e-9


@pytest.mark.slow
def test_experiment_command_writes_table_and_plot(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("telehaptics")
    proc = subprocess.run(
        [str(exe), "experiment", "impact", "--speeds", "0.2", "--out", str(tmp_path), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert len(result["cases"]) == 8
    keys = {
        "speed_m_s",
        "ramp",
        "lowpass",
        "passivity",
        "peak_feedback_n",
        "settle_s",
        "energy_injected_j",
        "penetration_mm",
    }
    for case in result["cases"]:
        assert keys <= set(case)
        assert all(isinstance(case[k], bool) for k in ("ramp", "lowpass", "passivity"))
    png = Path(result["files"]["png"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(Path(result["files"]["json"]).read_text())["cases"] == result["cases"]


def test_unknown_experiment_is_named() -> None:
    exe = Path(sys.executable).with_name("telehaptics")
    proc = subprocess.run(
        [str(exe), "experiment", "nope", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 2 and "'nope'" in json.loads(proc.stdout)["error"]
