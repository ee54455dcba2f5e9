"""Offline analysis of a rendered force: its spectrum (003 Fig 8) and a low-pass filter's delay."""

from __future__ import annotations

from typing import cast

import numpy as np
import numpy.typing as npt
from scipy import signal

from haptics.feedback import LowPass


def force_spectrum(
    force_n: npt.NDArray[np.float64], dt_s: float, max_hz: float = 50.0
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """One-sided amplitude spectrum of a sampled force, up to `max_hz` (003 Fig 8: 0-50 Hz).

    The mean is removed first (it would dominate the 0 Hz bin). Amplitudes are scaled so that a
    sinusoid of amplitude A shows a peak of about A.

    Args:
        force_n: (n,) samples. dt_s: sampling period.
        max_hz: highest frequency returned.

    Returns:
        (frequencies in Hz, amplitudes in N), both (k,).
    """
    x = np.asarray(force_n, dtype=float)
    if x.ndim != 1 or x.size < 4 or not np.isfinite(x).all():
        raise ValueError("force spectrum: need a finite 1-D force record of >= 4 samples")
    if dt_s <= 0:
        raise ValueError(f"force spectrum: dt_s must be > 0, got {dt_s}")
    spectrum = np.abs(np.fft.rfft(x - x.mean())) * 2.0 / x.size
    freqs = cast("npt.NDArray[np.float64]", np.fft.rfftfreq(x.size, dt_s))  # stub: floating
    keep = freqs <= max_hz
    return freqs[keep], spectrum[keep]


def lowpass_delay_s(lp: LowPass, at_hz: float = 1.0) -> float:
    """The group delay the filter adds at `at_hz` (low frequencies: the delay a hand feels)."""
    _, delay_samples = signal.group_delay(signal.sos2tf(lp.sos), w=[at_hz], fs=1.0 / lp.dt_s)
    return float(delay_samples[0]) * lp.dt_s
