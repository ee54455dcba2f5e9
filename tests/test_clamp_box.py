"""The device's workspace clamp picks the same floats as np.clip (ties, signed zeros, NaN)."""

from __future__ import annotations

import itertools

import numpy as np

from teleop.master.device import _clamp_box


def test_clamp_box_matches_np_clip_bit_for_bit() -> None:
    half = (0.08, 0.055, 0.055)
    lo, hi = tuple(-h for h in half), half
    edges = (-0.0, 0.0, 0.08, -0.08, 0.055, -0.055, 0.1, -0.1, 1e-300, np.nan, np.inf, -np.inf)
    rng = np.random.default_rng(16)
    cases = [np.array(c) for c in itertools.product(edges, repeat=3)]
    cases += [rng.normal(0.0, 0.1, 3) for _ in range(2000)]
    outside = 0
    for x in cases:
        got, want = _clamp_box(x, half), np.clip(x, lo, hi)
        assert got.dtype == want.dtype and got.shape == (3,)
        # the same bits: equal values, equal signs of zero, NaN where np.clip has NaN
        assert np.array_equal(got.view(np.int64), want.view(np.int64)), (x, got, want)
        outside += got is not x
    assert outside > 1000  # the clamp itself ran, not only the inside shortcut
