"""Feedback shaping, from the rendered contact force to the force on the master.

Variable stiffness S(t) (003 eq 17), a per-step Butterworth low-pass, a force-rate limit and the
clamp to the device's maximum force. Each is a pure function over a small state dataclass.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import signal

from haptics._checks import positive
from haptics.jit import Vec3, kernel
from scene.frozen import fast_init


def clamp_force_norm(
    force_n: npt.NDArray[np.float64], max_force_n: float
) -> tuple[npt.NDArray[np.float64], bool]:
    """Scales `force_n` (3,) down to `max_force_n` when its norm exceeds it, keeping direction.

    Returns:
        (the clamped force, whether it was clamped).
    """
    fx, fy, fz = force_n.tolist()
    clamped_n, clamped = clamp_norm3((fx, fy, fz), float(max_force_n))
    if not clamped:
        return force_n, False
    return np.array(clamped_n), True


@kernel
def clamp_norm3(force_n: Vec3, max_force_n: float) -> tuple[Vec3, bool]:
    """`clamp_force_norm` on floats: the one clamp, which the renderer's chain runs too.

    A NaN norm counts as over the limit (`not norm <= max`), so a NaN force clamps to NaN.
    """
    fx, fy, fz = force_n
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm <= max_force_n:
        return force_n, False
    scale = max_force_n / norm
    return (fx * scale, fy * scale, fz * scale), True


def rate_limit(
    previous_n: npt.NDArray[np.float64], force_n: npt.NDArray[np.float64], max_step_n: float
) -> npt.NDArray[np.float64]:
    """Moves from `previous_n` toward `force_n` by at most `max_step_n` (norm) in one tick."""
    step = force_n - previous_n
    norm = math.sqrt(float(step @ step))
    if norm <= max_step_n:
        return force_n
    return previous_n + step * (max_step_n / norm)


# -- variable stiffness, 003 eq 17 --------------------------------------------------------------


def _linear(s: float) -> float:
    return s


def _smoothstep(s: float) -> float:
    return s * s * (3.0 - 2.0 * s)


RAMP_SHAPES: dict[str, Callable[[float], float]] = {"linear": _linear, "smoothstep": _smoothstep}
MAX_RAMP_S = 0.1  # 003: "t0 is generally below 0.1 s"


def ramp_value(t_since_onset_s: float, t0_s: float, shape: str = "linear") -> float:
    """003 eq 17's S(t): 0 at t <= 0, 1 at t >= t0, rising monotonically between.

    Args:
        t_since_onset_s: time since the contact began.
        t0_s: rise time, in (0, 0.1] s.
        shape: "linear" or "smoothstep" (zero slope at both ends).
    """
    if not 0.0 < t0_s <= MAX_RAMP_S:
        raise ValueError(f"variable stiffness (003 eq 17): t0_s must be in (0, 0.1], got {t0_s}")
    try:
        blend = RAMP_SHAPES[shape]
    except KeyError:
        raise ValueError(
            f"variable stiffness: unknown shape {shape!r}; use {', '.join(RAMP_SHAPES)}"
        ) from None
    if not math.isfinite(t_since_onset_s) or t_since_onset_s <= 0.0:
        return 0.0
    if t_since_onset_s >= t0_s:
        return 1.0
    return blend(t_since_onset_s / t0_s)


@fast_init
@dataclass(frozen=True)
class RampState:
    """Contact bookkeeping for S(t).

    Attributes:
        onset_s: when the current contact began (None while separated).
        last_contact_s: the last tick that was in contact.
    """

    onset_s: float | None = None
    last_contact_s: float = -math.inf


def ramp_step(
    state: RampState, in_contact: bool, t_s: float, t0_s: float, release_s: float, shape: str
) -> tuple[RampState, float, bool]:
    """Advances the ramp by one tick: returns (new state, S, whether this tick is an onset).

    A contact starts the ramp from 0. Separation resets it only after `release_s` without
    contact, so a grazing contact that flickers on and off does not restart S every tick.
    """
    if in_contact:
        if state.onset_s is None or t_s - state.last_contact_s > release_s:
            new = RampState(onset_s=t_s, last_contact_s=t_s)
            return new, 0.0, True
        new = RampState(onset_s=state.onset_s, last_contact_s=t_s)
        return new, ramp_value(t_s - state.onset_s, t0_s, shape), False
    if state.onset_s is not None and t_s - state.last_contact_s > release_s:
        return RampState(None, state.last_contact_s), 0.0, False
    s = 0.0 if state.onset_s is None else ramp_value(t_s - state.onset_s, t0_s, shape)
    return state, s, False


# -- low-pass -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LowPass:
    """A digital Butterworth low-pass as second-order sections (scipy's design).

    Attributes:
        sos: (n_sections, 6) [b0, b1, b2, 1, a1, a2] per section.
        cutoff_hz, order, dt_s: what it was designed for.
        sections: the same coefficients as Python floats (b0, b1, b2, a1, a2).
        coefficients: (n_sections, 5) the same again as an array, for the compiled step.
    """

    sos: npt.NDArray[np.float64]
    cutoff_hz: float
    order: int
    dt_s: float
    sections: tuple[tuple[float, float, float, float, float], ...] = ()
    coefficients: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 5)))


def design_lowpass(cutoff_hz: float, dt_s: float, order: int = 2) -> LowPass:
    """Designs a Butterworth low-pass of `order` at `cutoff_hz` for sampling period `dt_s`."""
    where = "low-pass"
    positive(where, "cutoff_hz", cutoff_hz)
    positive(where, "dt_s", dt_s)
    nyquist = 0.5 / dt_s
    if cutoff_hz >= nyquist:
        raise ValueError(f"{where}: cutoff_hz={cutoff_hz} must be below Nyquist ({nyquist} Hz)")
    if order < 1:
        raise ValueError(f"{where}: order must be >= 1, got {order}")
    sos = np.asarray(signal.butter(order, cutoff_hz, btype="low", fs=1.0 / dt_s, output="sos"))
    sections = tuple(
        (float(b0), float(b1), float(b2), float(a1), float(a2)) for b0, b1, b2, _, a1, a2 in sos
    )
    coefficients = np.ascontiguousarray(sos[:, [0, 1, 2, 4, 5]])
    return LowPass(sos, cutoff_hz, order, dt_s, sections, coefficients)


# The filter state: (n_sections, 2, 3), each section's two delay registers for a (3,) vector.
LowPassState = npt.NDArray[np.float64]


def lowpass_init(lp: LowPass, x0: npt.NDArray[np.float64] | None = None) -> LowPassState:
    """Filter state at rest on `x0` (default zero)."""
    zi = signal.sosfilt_zi(lp.sos)  # (n_sections, 2) for a unit step
    x0 = np.zeros(3) if x0 is None else np.asarray(x0, dtype=float)
    return np.ascontiguousarray(zi[:, :, None] * x0[None, None, :])


def lowpass_step(
    lp: LowPass, z: LowPassState, x: npt.NDArray[np.float64]
) -> tuple[LowPassState, npt.NDArray[np.float64]]:
    """One sample of the filter on a (3,) vector (transposed direct form II per section).

    Returns:
        (new state, filtered (3,) vector).
    """
    return sos_step(lp.coefficients, z, np.ascontiguousarray(x, dtype=np.float64))


@kernel
def sos_step(
    c: npt.NDArray[np.float64], z: LowPassState, x: npt.NDArray[np.float64]
) -> tuple[LowPassState, npt.NDArray[np.float64]]:
    """The sections in turn: y = b0 x + z0; z0' = b1 x - a1 y + z1; z1' = b2 x - a2 y."""
    new = np.empty_like(z)
    y = x.copy()
    for s in range(c.shape[0]):
        b0, b1, b2, a1, a2 = c[s, 0], c[s, 1], c[s, 2], c[s, 3], c[s, 4]
        for k in range(3):
            out = b0 * y[k] + z[s, 0, k]
            new[s, 0, k] = b1 * y[k] - a1 * out + z[s, 1, k]
            new[s, 1, k] = b2 * y[k] - a2 * out
            y[k] = out
    return new, y
