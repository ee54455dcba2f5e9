"""The installed `telehaptics` command, run as a real process."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

TELEHAPTICS = Path(sys.executable).with_name("telehaptics")


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    assert TELEHAPTICS.exists(), f"console script missing: {TELEHAPTICS} (pip install -e .)"
    return subprocess.run(
        [str(TELEHAPTICS), *args], capture_output=True, text=True, timeout=300, check=False
    )


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["panda", "tx60l"])
def test_bench_json_prints_exactly_one_object_with_the_documented_keys(robot: str) -> None:
    proc = _run("bench", "--robot", robot, "--steps", "300", "--seconds", "0.3", "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)  # raises if stdout holds anything but one JSON document
    assert result["robot"] == robot and result["set"] == {}
    free = result["free_run"]
    assert free["steps"] == 300 and free["steps_per_s"] > 0
    assert free["contact_share"] == 1.0, "the timed steps must press on the block"
    assert set(free["stages_us"]) >= {"read_master", "control", "physics", "contact", "total"}
    assert all(set(v) == {"p50", "p99"} for v in free["stages_us"].values())
    paced = result["paced"]
    assert set(paced["period_error_us"]) == {"p50", "p99", "max"}
    assert paced["executed"] + paced["dropped_ticks"] == paced["slots"] == 300
    assert 0.0 <= paced["late_share"] <= 1.0 and paced["rate_hz"] > 0
    assert paced["max_gap_us"] >= 900.0  # ticks are paced, never back to back


@pytest.mark.slow
def test_bench_scan_json_has_the_documented_keys() -> None:
    proc = _run("bench", "--scan", "--repeats", "1", "--steps", "300", "--json")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)
    assert set(r) >= {
        "points",
        "scan_s",
        "reconstruct_s",
        "index_s",
        "total_s",
        "query_us",
        "chamfer_mm",
        "hausdorff_mm",
        "press_force_rms_n",
    }
    assert set(r["query_us"]) == {"p50", "p99"} and r["press_steps"] == 600
    assert r["points"] > 100_000  # a 640 x 480 scan, less what the scanner cannot measure
    assert r["total_s"] >= r["scan_s"] + r["reconstruct_s"]
    assert 0.0 < r["chamfer_mm"] < 1.0 and r["press_force_rms_n"] >= 0.0


@pytest.mark.slow
def test_bench_table_is_the_default() -> None:
    proc = _run("bench", "--steps", "200", "--seconds", "0")
    assert proc.returncode == 0, proc.stderr
    assert "steps/s" in proc.stdout and "control" in proc.stdout
    assert "paced" not in proc.stdout


def test_unknown_robot_is_a_clear_error_in_both_modes() -> None:
    proc = _run("bench", "--robot", "ur5", "--json")
    assert proc.returncode == 2
    assert "ur5" in json.loads(proc.stdout)["error"]
    proc = _run("bench", "--robot", "ur5")
    assert proc.returncode == 2 and "ur5" in proc.stderr and "panda, tx60l" in proc.stderr


@pytest.mark.slow
def test_bad_numbers_are_refused() -> None:
    proc = _run("bench", "--steps", "0", "--json")
    assert proc.returncode == 2 and "--steps" in json.loads(proc.stdout)["error"]


def test_help_explains_the_commands() -> None:
    proc = _run("bench", "--help")
    assert proc.returncode == 0
    assert "period error" in proc.stdout and "--json" in proc.stdout


def test_each_experiment_and_dataset_has_its_runner_and_its_modules_table() -> None:
    """The registries are the only lists of names; every table resolves in its own module."""
    import importlib

    from web import cli

    assert tuple(cli._EXPERIMENTS) == cli.EXPERIMENTS and tuple(cli._DATASETS) == cli.DATASETS
    tables = [e.table for e in cli._EXPERIMENTS.values()]
    tables += [table for _, table in cli._DATASETS.values()]
    for table in tables:
        assert table.module.startswith("teleop.experiments."), table
        assert callable(getattr(importlib.import_module(table.module), table.name)), table


def test_the_experiment_names_and_seed002_help_follow_the_experiments_own_lists() -> None:
    from haptics.estimation.surface_features import FEATURE_SETS
    from teleop.experiments.seed001 import SURFACES
    from teleop.experiments.seed002_sim import MATERIALS, PATHS
    from web import cli

    assert [n for n in cli.EXPERIMENTS if n.startswith("seed001-")] == [
        f"seed001-{s}" for s in SURFACES
    ]
    sub = next(a for a in cli._parser()._actions if a.dest == "command")
    for command in ("experiment", "dataset"):
        helps = {a.dest: a.help for a in sub.choices[command]._actions}
        assert " ".join(MATERIALS) in helps["materials"]
        assert " ".join(PATHS) in helps["paths"]
    defaults = {a.dest: a.default for a in sub.choices["experiment"]._actions}
    assert defaults["feature_sets"] == list(FEATURE_SETS)


def test_experiment_prints_its_modules_table_or_its_json(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The command prints what the experiment's own `format_table` makes of its result."""
    from teleop.experiments.impact import format_table
    from web import cli

    case = {
        "speed_m_s": 0.1,
        "ramp": True,
        "lowpass": False,
        "passivity": True,
        "peak_feedback_n": 3.25,
        "settle_s": None,
        "energy_injected_j": 1.5e-3,
        "penetration_mm": 0.125,
    }
    result = {"robot": "panda", "force_scale": 0.5, "cases": [case], "files": {"png": "x.png"}}
    seen = []

    def run(args: Any, out: Path, progress: Any) -> dict[str, Any]:
        seen.append(out)
        return result

    fake = replace(cli._EXPERIMENTS["impact"], run=run)
    monkeypatch.setattr(cli, "_EXPERIMENTS", {"impact": fake})
    assert cli.main(["experiment", "impact", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out == format_table(result) + "\n"
    assert "wrote x.png" in format_table(result) and seen == [tmp_path / "impact"]
    assert cli.main(["experiment", "impact", "--out", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == result


def test_palpation_ramp_flag_reaches_run_palpation(monkeypatch: pytest.MonkeyPatch) -> None:
    """`--ramp-s` is the ramp run_palpation gets; left out, PALPATION_RAMP_S (issue 18)."""
    from teleop.experiments import seed000
    from web import cli

    seen: list[float] = []

    def run_palpation(robot: str, out_dir: Path, ramp_s: float) -> dict[str, Any]:
        seen.append(ramp_s)
        return {}

    monkeypatch.setattr(seed000, "run_palpation", run_palpation)
    for argv in (["--ramp-s", "0"], ["--ramp-s", "0.15"], []):
        args = cli._parser().parse_args(["experiment", "seed000-palpation", *argv])
        cli._run_palpation(args, Path("unused"), lambda *a: None)
    assert seen == [0.0, 0.15, seed000.PALPATION_RAMP_S]


def test_serve_refuses_an_unknown_setting_before_starting_anything() -> None:
    proc = _run("serve", "--set", "teleop.runtime.nope=1", "--port", "1")
    assert proc.returncode == 2
    assert "serve --set: unknown setting 'teleop.runtime.nope'" in proc.stderr
