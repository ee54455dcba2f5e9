"""`telehaptics bench --filters`: each motion filter on the standard tremor signal.

For each filter: how much of the jitter it removes, the delay it adds (best-fit lag against the
clean motion), and the rigid-contact force jitter it leaves while pressing on the block with
tremor (003 Fig 10-12: filtering the master motion cut the force jitter without the delay that
filtering the force adds). A last row filters the force instead (35 Hz low-pass, no motion
filter), for comparison.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import numpy.typing as npt

from haptics.feedback import design_lowpass
from haptics.spectrum import lowpass_delay_s
from scene.config import RobotConfig
from scene.robots import RobotModel, load_robot
from teleop.config import Config
from teleop.master.filters import MOTION_FILTERS, FilterConfig, motion_filter
from teleop.master.sources import JitterConfig, Jittered, WaypointPath
from teleop.runtime import run_deterministic
from teleop.session import Session

DT_S = 1e-3
STANDARD_JITTER = JitterConfig(
    tremor_amplitude_m=0.0005,
    noise_std_m=0.00005,
    outlier_probability=0.002,
    outlier_amplitude_m=0.005,
    seed=11,
)
_SLOW_HZ, _SLOW_AMPLITUDE_M, _SECONDS = 0.5, 0.02, 4.0
_MAX_LAG_S = 0.1


class _Slow:
    """The clean motion: 20 mm at 0.5 Hz along x (a deliberate hand motion)."""

    def target_m(self, t_s: float) -> npt.NDArray[np.float64]:
        return np.array([_SLOW_AMPLITUDE_M * np.sin(2 * np.pi * _SLOW_HZ * t_s), 0.0, 0.0])


def _filter_signal(config: FilterConfig, x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    (_, step), state = motion_filter(config, DT_S)
    out = np.empty_like(x)
    for i, xi in enumerate(x):
        state, out[i] = step(state, xi, config, DT_S)
    return out


def _best_lag(clean: npt.NDArray[np.float64], filtered: npt.NDArray[np.float64]) -> int:
    """The lag (in samples) that best aligns `filtered` with `clean` (least squares)."""
    n = len(clean)
    best, best_err = 0, np.inf
    for lag in range(round(_MAX_LAG_S / DT_S)):
        err = float(np.mean((filtered[lag:] - clean[: n - lag]) ** 2))
        if err < best_err:
            best, best_err = lag, err
    return best


def _force_jitter(
    config: Config, filter_config: FilterConfig, lowpass: bool, robot: RobotModel
) -> float:
    """Std of the feedback force's normal (z) part while holding a press with tremor on.

    The device clamp is lifted (100 N) so that the 17.5 N press is measured, not the clamp.
    """
    script = config.teleop.script
    depth = config.scene.clearance_m + script.press_depth_m
    path = WaypointPath(
        np.array([0.0, 1.0, 3.0]), np.array([[0, 0, 0], [0, 0, -depth], [0, 0, -depth]])
    )
    cfg = replace(
        config,
        teleop=replace(config.teleop, filter=filter_config),
        haptics=replace(config.haptics, lowpass=lowpass, ramp=False, max_feedback_force_n=100.0),
    )
    forces: list[float] = []
    with Session(cfg, source=Jittered(path, STANDARD_JITTER, DT_S), robot=robot) as session:
        run_deterministic(
            session, 3000, on_step=lambda s: forces.append(float(s.feedback_force_n[2]))
        )
    hold = np.array(forces[1500:])  # settled in the press
    return float(hold.std())


def run_filter_bench(robot: str = "panda") -> dict[str, Any]:
    """Measures every motion filter (see the module docstring).

    Returns:
        {"signal": {...}, "filters": [{"name", "jitter_rms_mm", "jitter_reduction",
         "delay_ms", "force_jitter_n"}, ...]}.
    """
    base = Config(robot=RobotConfig(name=robot))
    model = load_robot(base.robot)
    t = np.arange(round(_SECONDS / DT_S)) * DT_S
    clean_source = _Slow()
    jittered = Jittered(clean_source, STANDARD_JITTER, DT_S)
    clean = np.array([clean_source.target_m(ti) for ti in t])
    raw = np.array([jittered.target_m(ti) for ti in t])
    skip = round(0.5 / DT_S)  # let every filter settle first
    raw_jitter = float(np.sqrt(np.mean((raw[skip:] - clean[skip:]) ** 2)))
    rows = []
    for name in MOTION_FILTERS:
        fc = replace(FilterConfig(), kind=name)
        out = _filter_signal(fc, raw)
        lag = _best_lag(clean[skip:, 0], out[skip:, 0])
        aligned = out[skip + lag :] - clean[skip : len(clean) - lag]
        jitter = float(np.sqrt(np.mean(aligned**2)))
        rows.append(
            {
                "name": name,
                "jitter_rms_mm": round(1e3 * jitter, 4),
                "jitter_reduction": round(1.0 - jitter / raw_jitter, 4),
                "delay_ms": round(lag * DT_S * 1e3, 1),
                "force_jitter_n": round(_force_jitter(base, fc, lowpass=False, robot=model), 4),
            }
        )
    force_lp = design_lowpass(base.haptics.lowpass_cutoff_hz, DT_S, base.haptics.lowpass_order)
    rows.append(
        {
            "name": f"force low-pass {base.haptics.lowpass_cutoff_hz:g} Hz (no motion filter)",
            "jitter_rms_mm": round(1e3 * raw_jitter, 4),
            "jitter_reduction": 0.0,
            "delay_ms": round(1e3 * lowpass_delay_s(force_lp), 1),
            "force_jitter_n": round(
                _force_jitter(base, FilterConfig(kind="none"), lowpass=True, robot=model), 4
            ),
        }
    )
    return {
        "robot": robot,
        "signal": {
            "motion": f"{1e3 * _SLOW_AMPLITUDE_M:g} mm at {_SLOW_HZ:g} Hz",
            "tremor_amplitude_mm": 1e3 * STANDARD_JITTER.tremor_amplitude_m,
            "noise_std_mm": 1e3 * STANDARD_JITTER.noise_std_m,
            "outlier_probability": STANDARD_JITTER.outlier_probability,
            "outlier_amplitude_mm": 1e3 * STANDARD_JITTER.outlier_amplitude_m,
            "jitter_rms_mm": round(1e3 * raw_jitter, 4),
        },
        "filters": rows,
    }


def filter_table(result: dict[str, Any]) -> str:
    """The filter bench as a table."""
    sig = result["signal"]
    lines = [
        f"motion filters on {sig['motion']} with tremor {sig['tremor_amplitude_mm']} mm, noise "
        f"{sig['noise_std_mm']} mm, outliers {sig['outlier_amplitude_mm']} mm "
        f"(raw jitter {sig['jitter_rms_mm']:.3f} mm rms)",
        f"  {'filter':<44} {'jitter mm':>10} {'removed':>8} {'delay ms':>9} {'F_fb jitter N':>13}",
    ]
    for r in result["filters"]:
        lines.append(
            f"  {r['name']:<44} {r['jitter_rms_mm']:10.4f} {100 * r['jitter_reduction']:7.1f}% "
            f"{r['delay_ms']:9.1f} {r['force_jitter_n']:13.4f}"
        )
    return "\n".join(lines)
