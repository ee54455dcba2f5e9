"""Live surface recognition: the classifier on a sliding window of the session's contact.

Each tick the session hands the recognizer its contact (normal and friction force, the tool's
slip speed); every `1 / rate_hz` of simulated time one sample enters a ring buffer of the model's
window, and every `period_s` the window's features go through the model. The guess names the
material with the highest probability, or none when the window is not in contact. Ticks, not
the wall clock, set the cadence, so a headless session (and its replay) guesses the same way
every time; the latency is the wall time of features plus prediction.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from haptics.estimation.surface_features import CONTACT_SIGNALS, friction_ratio, window_features
from haptics.estimation.surface_model import SurfaceModel, SurfaceModelError


@dataclass(frozen=True)
class SurfaceGuess:
    """The latest prediction.

    Attributes:
        material: the most probable class ("" when the window is not in sliding contact).
        probability: its probability (0 without contact).
        latency_ms: wall time of this prediction (features and model).
        step: the tick it was made at.
        predictions: how many predictions the session has made.
    """

    material: str
    probability: float
    latency_ms: float
    step: int
    predictions: int


NO_GUESS = SurfaceGuess("", 0.0, 0.0, -1, 0)


class SurfaceRecognizer:
    """Owns the model and the sample window of one session.

    Args:
        model: a model trained on the `contact` feature set.
        dt_s: the session's tick.
        period_s: simulated time between predictions.
    """

    def __init__(self, model: SurfaceModel, dt_s: float, period_s: float) -> None:
        spec = model.spec
        if spec.signals != CONTACT_SIGNALS:
            raise SurfaceModelError(
                f"surface model: a session has contact signals only; this model was trained on "
                f"the {spec.feature_set!r} set (train on 'contact': it is what "
                "`telehaptics experiment seed002` writes as surface_model.cbm)"
            )
        ratio = 1.0 / (spec.rate_hz * dt_s)
        self.sample_every = max(1, round(ratio))
        if abs(ratio - self.sample_every) > 1e-6 * ratio:
            raise SurfaceModelError(
                f"surface model: sampled at {spec.rate_hz:g} Hz, which is not a whole number of "
                f"{dt_s * 1e3:g} ms ticks"
            )
        if not period_s > 0:
            raise ValueError(f"teleop.recognition: period_s must be > 0, got {period_s}")
        self.model = model
        self.spec = spec
        self.period_ticks = max(1, round(period_s / dt_s))
        self._buffer = np.zeros((spec.window, 3))  # normal, friction, slip; ring
        self._filled = 0
        self._head = 0
        self.guess = NO_GUESS
        self._latencies_ms: deque[float] = deque(maxlen=10_000)  # bounded: sessions run for hours

    def observe(
        self, step: int, normal_force_n: float, friction_force_n: float, slip_speed_m_s: float
    ) -> SurfaceGuess:
        """Takes one tick's contact; predicts when a period is due.

        Args:
            step: the session's tick index.
            normal_force_n, friction_force_n: the contact's magnitudes.
            slip_speed_m_s: the tool's speed along the surface.

        Returns:
            The latest guess (a new one on a prediction tick).
        """
        if step % self.sample_every == 0:
            self._buffer[self._head] = (normal_force_n, friction_force_n, slip_speed_m_s)
            self._head = (self._head + 1) % self.spec.window
            self._filled = min(self._filled + 1, self.spec.window)
        if step % self.period_ticks == 0 and self._filled == self.spec.window:
            self.guess = self._predict(step)
        return self.guess

    def _predict(self, step: int) -> SurfaceGuess:
        """Features of the window (oldest sample first) and the model's verdict."""
        t0 = time.perf_counter_ns()
        w = np.roll(self._buffer, -self._head, axis=0)
        signals = np.column_stack((w, friction_ratio(w[:, 1], w[:, 0])))
        features, _ = window_features(signals, w[:, 0], w[:, 2], self.spec)
        n = self.guess.predictions + 1
        if features.shape[0] == 0:  # not in sliding contact
            latency = 1e-6 * (time.perf_counter_ns() - t0)
            return SurfaceGuess("", 0.0, latency, step, n)
        # One thread: the haptic loop's core is the one this runs on.
        proba = self.model.predict_proba(features, threads=1)[0]
        k = int(np.argmax(proba))
        latency = 1e-6 * (time.perf_counter_ns() - t0)
        self._latencies_ms.append(latency)
        return SurfaceGuess(self.model.classes[k], float(proba[k]), latency, step, n)

    def latency_ms(self) -> dict[str, float]:
        """p50, p99 and max of the last 10 000 in-contact predictions' latency (empty before the
        first)."""
        if not self._latencies_ms:
            return {}
        a = np.asarray(self._latencies_ms)
        return {
            "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)),
            "max": float(a.max()),
            "count": int(a.size),
        }
