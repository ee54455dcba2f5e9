"""Master motion filters, each a pure step function over a state dataclass."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SlidingAverageState:
    """The last `window` samples, a ring buffer (rows beyond `count` are unused)."""

    samples: np.ndarray  # (window, 3)
    next_index: int = 0
    count: int = 0


def sliding_average_init(window: int) -> SlidingAverageState:
    """An empty filter over `window` >= 1 samples (window 1 passes its input through)."""
    if window < 1:
        raise ValueError(f"sliding average: window must be >= 1, got {window}")
    return SlidingAverageState(samples=np.zeros((window, 3)))


def sliding_average_step(
    state: SlidingAverageState, x_m: np.ndarray
) -> tuple[SlidingAverageState, np.ndarray]:
    """Adds `x_m` (3,) and returns (new state, mean of the last min(count, window) samples).

    A constant input comes out unchanged; the delay on a ramp is (window - 1) / 2 samples.
    """
    window = state.samples.shape[0]
    samples = state.samples.copy()
    samples[state.next_index] = x_m
    count = min(state.count + 1, window)
    new_state = SlidingAverageState(samples, (state.next_index + 1) % window, count)
    # np.add.reduce skips np.mean's Python-level wrapper (~8 us of a 1 ms budget).
    total = np.add.reduce(samples if count == window else samples[:count], axis=0)
    return new_state, total / count
