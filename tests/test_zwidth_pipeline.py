"""zwidth --pipeline: the full loop's poke in a real Session, judged by the dyno's verdict."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from haptics.zwidth import DynoConfig, window_verdict
from teleop.experiments.zwidth_pipeline import (
    ENERGY_FRACTION,
    N_WINDOWS,
    VERSION,
    WINDOW_S,
    _window_figures,
    decay_ratio,
    pipeline_point,
    pipeline_verdict,
    run_pipeline,
)

INJECTED_J = 0.5 * 0.2 * 0.1**2  # the poke's 1/2 m v^2: 0.2 kg at 0.1 m/s


def _ring_windows(growth_per_s: float) -> tuple[list[float], list[float]]:
    """A press's handle ringing at 13 Hz (20 um at the first window) on a creeping rest, the
    force a 2 kN/m spring lagging it by 5 ms (so it pumps energy into the ring, as a sampled,
    delayed wall does), the ring's envelope exp(growth t): the module's window figures of the
    last N_WINDOWS windows."""
    dt = 1e-3
    t = np.arange(0.0, N_WINDOWS * WINDOW_S, dt)
    w = 2 * np.pi * 13.0

    def ring(tt: np.ndarray) -> np.ndarray:
        """The oscillation about the rest."""
        return np.asarray(20e-6 * np.exp(growth_per_s * tt) * np.sin(w * tt))

    z = -2e-3 + 1e-3 * t + ring(t)  # the rest creeps up 1 mm/s (the hand taking the load)
    f = 1.0 + 50.0 * t - 20000.0 * ring(t - 5e-3)
    figures = [_window_figures(t, z, f, k * WINDOW_S, (k + 1) * WINDOW_S) for k in range(N_WINDOWS)]
    return [a for a, _ in figures], [e for _, e in figures]


def test_decay_ratio_is_the_fitted_per_window_ratio() -> None:
    assert decay_ratio([8.0, 4.0, 2.0, 1.0], 1e-9) == pytest.approx(0.5)
    assert decay_ratio([1.0, 1.0], 1e-9) == pytest.approx(1.0)
    # Below the floor (a wall absorbing energy: negative work) counts as the floor.
    assert decay_ratio([-1.0, -2.0], 1e-3) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="needs"):
        decay_ratio([1.0], 1e-9)


def test_a_decaying_contact_is_stable_and_a_growing_or_kept_one_is_not() -> None:
    """A ring decaying by e^-3/s (26 % a 0.1 s window) is stable; the same ring kept (a limit
    cycle) or growing by e^1/s is not. The lagging force gives the hand energy in every case:
    what decides is the trend of the ring and of that energy, each fitted over the windows."""
    decaying = _ring_windows(-3.0)
    kept = _ring_windows(0.0)
    growing = _ring_windows(1.0)
    for amps, works in (decaying, kept, growing):
        assert all(e > ENERGY_FRACTION * INJECTED_J for e in works)  # above the energy floor
        assert amps[-1] > DynoConfig().amplitude_floor_m
    assert decay_ratio(decaying[0], 1e-9) == pytest.approx(np.exp(-0.3), rel=0.05)
    assert not pipeline_verdict(*decaying, INJECTED_J, False, False)
    assert pipeline_verdict(*kept, INJECTED_J, False, False)
    assert pipeline_verdict(*growing, INJECTED_J, False, False)
    # Each criterion alone: the ring kept but its energy below the floor is still unstable;
    # the energy kept while the ring decays is unstable too.
    amps_kept, _ = kept
    amps_dec, works_dec = decaying
    assert pipeline_verdict(amps_kept, [0.0] * N_WINDOWS, INJECTED_J, False, False)
    assert pipeline_verdict(amps_dec, [works_dec[0]] * N_WINDOWS, INJECTED_J, False, False)
    # A bounce dying faster than halving per window (0.45 a window) ends a stable poke; one that
    # is kept does not. (Exactly halving is the threshold itself: its fitted ratio is 0.5 to the
    # last bit, 0.5000000000000006 with an AVX-512 host's BLAS, so it cannot be a test case.)
    dying = [8e-4, 3.6e-4, 1.62e-4, 7.29e-5]
    assert not pipeline_verdict(dying, [0.0] * 4, INJECTED_J, False, True)
    assert pipeline_verdict([8e-4, 6e-4, 5e-4, 4e-4], [0.0] * 4, INJECTED_J, False, True)
    assert pipeline_verdict(amps_dec, works_dec, INJECTED_J, True, False)  # a blow-up


def test_the_energy_floor_scales_with_the_pokes_injected_energy() -> None:
    """An energy of 1e-6 J per window that stays flat: kept (unstable) for a poke that brought
    1e-4 J, gone (stable) for one that brought 1 mJ (the floor is 1e-3 of it: 1 uJ)."""
    amps = [20e-6, 15e-6, 11e-6, 8e-6]  # the ring decaying
    flat = [1.2e-6, 1.1e-6, 1.0e-6, 0.95e-6]
    assert pipeline_verdict(amps, flat, 1e-4, False, False)
    assert not pipeline_verdict(amps, flat, INJECTED_J, False, False)
    with pytest.raises(ValueError, match="injected_j"):
        pipeline_verdict(amps, flat, 0.0, False, False)


def _point(material: str, rate_hz: float, b: float, passivity: bool) -> dict[str, Any]:
    """One pipeline grid point."""
    return {
        "material": material,
        "rate_hz": rate_hz,
        "device_damping": b,
        "passivity": passivity,
        "version": VERSION,
    }


def test_window_verdict_criteria() -> None:
    """The shared verdict: a decaying window is stable; a kept amplitude, a kept energy output
    or a bounce that does not halve is not."""
    c = DynoConfig()
    assert not window_verdict(c, False, False, 1e-3, 0.5e-3, 1e-3, 0.5e-3)
    assert window_verdict(c, False, False, 1e-3, 0.95e-3, 1e-3, 0.5e-3)  # amplitude survives
    assert window_verdict(c, False, False, 1e-3, 0.5e-3, 1e-3, 0.95e-3)  # energy survives
    assert window_verdict(c, False, True, 1e-3, 0.6e-3, 1e-3, 0.5e-3)  # bounce, not halving
    assert not window_verdict(c, False, True, 1e-3, 0.4e-3, 1e-3, 0.5e-3)  # bounce dying out
    assert window_verdict(c, True, False, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.slow
def test_limit_cycle_on_steel_and_the_device_damping_ablation_on_sponge() -> None:
    """At 1 kHz with the passivity controller off: steel at b = 0.5 N s/m keeps bouncing off the
    block, millimetres, the feedback giving the hand energy cycle after cycle (a limit cycle);
    sponge at b = 5 settles, and the same sponge press at b = 0.5 does not (the device's damping
    is what moves the verdict). The verdicts come from the runs, not from the configuration."""
    steel = pipeline_point(_point("steel", 1000.0, 0.5, False))
    sponge = pipeline_point(_point("sponge", 1000.0, 5.0, False))
    sponge_low_b = pipeline_point(_point("sponge", 1000.0, 0.5, False))
    assert steel["contact"] and sponge["contact"] and sponge_low_b["contact"]
    assert steel["stable"] is False
    assert steel["bouncing"]
    assert steel["amplitude_late_um"] > 1000.0
    # The bounce's in-contact half cycles give the hand millijoules (1000x the floor), kept.
    assert max(steel["hand_energy_windows_j"]) > 1e-3
    assert steel["energy_ratio"] > 0.9
    assert sponge["stable"] is True
    assert sponge["amplitude_ratio"] < 0.9  # the ring's fitted decay per window
    assert sponge_low_b["stable"] is False
    assert sponge_low_b["amplitude_late_um"] > sponge["amplitude_late_um"]


@pytest.mark.slow
def test_run_pipeline_quick_grid_cached(tmp_path: Path) -> None:
    """The quick grid through the serial sweep runner: one entry per point with the JSON keys;
    a rerun computes nothing."""
    first = run_pipeline(tmp_path, quick=True, backend="serial")
    assert first["pipeline_sweep"]["computed"] == 4
    keys = {"material", "rate_hz", "device_damping", "passivity", "stable"}
    assert all(keys <= set(e) for e in first["pipeline"])
    assert {e["material"] for e in first["pipeline"]} == {"steel", "sponge"}
    assert {e["stable"] for e in first["pipeline"]} == {False, True}
    assert Path(first["file"]).exists()
    again = run_pipeline(tmp_path, quick=True, backend="serial")
    assert again["pipeline_sweep"]["computed"] == 0
    assert again["pipeline"] == first["pipeline"]
