"""Paper 001's experiments, small: the inclined plane through the CLI, the curved surface direct."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from teleop.experiments.seed001 import Seed001Case, run_seed001

TELEHAPTICS = Path(sys.executable).with_name("telehaptics")


def _check(result: dict) -> None:
    assert set(result) >= {
        "force_estimation_rmse_n",
        "force_control_rmse_n",
        "paper",
        "plots",
    }
    assert set(result["paper"]) == {"force_estimation_rmse_n", "force_control_rmse_n"}
    # Stated bounds for the short runs (the full runs: BENCHMARKS.md): the estimate within
    # 3 N RMS of the truth, the force within 5 N RMS of F_d, the normal within 2 deg (median).
    assert result["force_estimation_rmse_n"] < 3.0
    assert result["force_control_rmse_n"] < 5.0
    assert result["normal_error_deg"]["median"] < 2.0
    assert result["contact_lost_share"] == 0.0
    for plot in result["plots"]:
        assert Path(plot).stat().st_size > 10_000


@pytest.mark.slow
def test_seed001_inclined_through_the_cli(tmp_path) -> None:
    proc = subprocess.run(
        [
            str(TELEHAPTICS),
            "experiment",
            "seed001-inclined",
            "--length",
            "0.01",
            "--json",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    _check(result)
    assert result["paper"]["force_estimation_rmse_n"] == 4.280
    assert (tmp_path / "seed001-inclined" / "seed001-inclined.json").exists()


@pytest.mark.slow
def test_seed001_curved_tracks_the_cylinder(tmp_path) -> None:
    result = run_seed001(Seed001Case("curved", length_m=0.02), tmp_path)
    _check(result)
    assert result["tool_tilt_error_deg"]["final"] < 3.0  # the tool turned with the surface


def test_a_bad_surface_is_named() -> None:
    with pytest.raises(ValueError, match="surface='wavy'"):
        run_seed001(Seed001Case("wavy"))
