"""A haptic dyno: a 1-DoF device pressing a sampled virtual wall, and its stable-stiffness map.

The device is the master model of `teleop.master.device` on one axis: a handle of mass m with
viscous damping b, held by the operator's hand (a spring-damper to a target, "hand on") or
pushed by a constant force with no hand impedance ("hand off", the device alone, the setting of
the passivity theory). The wall occupies x < 0 and is rendered at rate f = 1/T: each sample
reads the position, estimates the velocity by a backward difference (optionally low-passed),
computes F = K p - B v on penetration p = -x, optionally passes it through the time-domain
passivity controller of `haptics.passivity`, and holds it (zero-order hold) for one period,
after an optional output delay. Between samples the handle is integrated with the device
model's semi-implicit Euler at T / substeps, standing in for the continuous mechanics.

A run is a standard poke: the handle starts outside the wall moving in at the approach speed;
the hand's target runs on to the press depth and holds there (or the push stays on). The run
ends `settle_s + observe_s` after first contact; its last two windows (each `window_s`, or two
natural periods of the contact if longer) are compared. It is unstable when (a) it blows up
(non-finite or beyond 1 m); or (b) the oscillation survives: the position's half peak-to-peak
in the last window is above `amplitude_floor_m` and above `growth_ratio` times that of the
window before; or (c) the energy the wall gives the hand does not die out: what the wall
generated over the last window (its work on the handle less the change of what its spring
stores) is above `energy_floor_j` and above `growth_ratio` times that of the window before; or
(d) the handle still leaves the wall in the last window (its rest is inside) and its amplitude
has not halved since the window before. A stable loop's oscillation decays, so its amplitude
and the wall's generated energy shrink window to window; a limit cycle keeps both; a growing
one raises both. The verdict's resolution: a mode decaying by less than 1 - `growth_ratio` per
window counts as surviving.

K_max(B) is the onset: K scanned up from `k_min` by factors of 2 to the first unstable poke,
then bisected in log K. Theory:
`colgate_k_max` is the passivity bound b > K T / 2 + |B| (Colgate and Schenkel 1997), which
`theory_k_max` applies to undelayed loops only (the delayed variant is not implemented: see
DELAY_BOUND_STATUS);
`linear_k_max` is the exact stability boundary of the linearised loop (the continuous plant
discretised exactly under the zero-order hold, the delay, the filter and the backward
difference; no unilateral contact, no passivity controller), computed from the closed loop's
spectral radius, which the simulation's detector should reproduce.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from haptics.jit import kernel
from haptics.passivity import MIN_SPEED_M_S, passivity_port

_BLOW_UP_M = 1.0
PASSIVITY_MODES = ("off", "renderer")


@dataclass(frozen=True)
class DynoConfig:
    """One device + wall configuration (the wall's K and B are the swept variables).

    Args:
        rate_hz: the wall's sampling rate f (T = 1/f).
        handle_mass_kg: the handle's mass m (`MasterConfig.handle_mass_kg`).
        device_damping_n_s_per_m: the device's viscous damping b.
        hand: True: the hand's spring-damper holds the handle; False: a constant push only.
        arm_stiffness_n_per_m: the hand's spring (`MasterConfig.arm_stiffness_n_per_m`).
        arm_damping_n_s_per_m: the hand's damper (`MasterConfig.arm_damping_n_s_per_m`).
        delay_ms: the wall force's output delay.
        velocity_filter_hz: first-order low-pass of the backward-difference velocity (0: none).
        passivity: the time-domain passivity controller on the wall's force (PASSIVITY_MODES):
            "off", or "renderer": `haptics.passivity.passivity_step` as the renderer wires it
            (the force about to be applied times the handle's velocity now).
        substeps: mechanics integration steps per wall period.
        approach_speed_m_s: the poke's speed into the wall.
        start_gap_m: the handle's start distance outside the wall.
        press_depth_m: where the hand's target stops, inside the wall.
        push_force_n: the constant push when the hand is off.
        settle_s: first contact to the observation's start.
        window_s: the least length of each of the two analysis windows.
        observe_s: the least observation; the run ends settle_s + observe_s after contact.
        amplitude_floor_m: oscillation below this half peak-to-peak counts as gone.
        energy_floor_j: the wall's generated energy per window below this counts as gone.
        growth_ratio: last window / the one before above this counts as surviving.
    """

    rate_hz: float = 1000.0
    handle_mass_kg: float = 0.2
    device_damping_n_s_per_m: float = 2.0
    hand: bool = False
    arm_stiffness_n_per_m: float = 300.0
    arm_damping_n_s_per_m: float = 8.0
    delay_ms: float = 0.0
    velocity_filter_hz: float = 0.0
    passivity: str = "off"
    substeps: int = 16
    approach_speed_m_s: float = 0.1
    start_gap_m: float = 0.002
    press_depth_m: float = 0.005
    push_force_n: float = 1.0
    settle_s: float = 0.3
    window_s: float = 0.2
    observe_s: float = 1.0
    amplitude_floor_m: float = 1e-7
    energy_floor_j: float = 1e-8
    growth_ratio: float = 0.9

    def __post_init__(self) -> None:
        positive = ("rate_hz", "handle_mass_kg", "approach_speed_m_s", "window_s", "observe_s")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"dyno: {name} must be > 0, got {value}")
        nonneg = (
            "device_damping_n_s_per_m",
            "arm_stiffness_n_per_m",
            "arm_damping_n_s_per_m",
            "delay_ms",
            "velocity_filter_hz",
            "start_gap_m",
            "press_depth_m",
            "push_force_n",
            "settle_s",
        )
        for name in nonneg:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"dyno: {name} must be >= 0, got {value}")
        if self.passivity not in PASSIVITY_MODES:
            raise ValueError(
                f"dyno: passivity={self.passivity!r}; use one of {', '.join(PASSIVITY_MODES)}"
            )
        if self.substeps < 1:
            raise ValueError(f"dyno: substeps must be >= 1, got {self.substeps}")
        if self.observe_s < 2 * self.window_s:
            raise ValueError("dyno: observe_s must hold two windows (>= 2 window_s)")

    @property
    def period_s(self) -> float:
        """The wall's sampling period T."""
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class PokeResult:
    """One poke's verdict and the figures it rests on.

    Attributes:
        unstable: blew up, or the oscillation or the wall's energy output survived, or it still
            bounces off the wall without clearly dying out.
        blew_up: non-finite or beyond 1 m.
        bouncing: the handle was out of the wall in the late window (its rest is inside).
        amplitude_prev_m: half peak-to-peak position in the window before the last.
        amplitude_late_m: the same in the last window.
        wall_work_prev_j: the wall's net work on the handle over the window before the last.
        wall_work_late_j: the same over the last window.
        peak_force_n: the largest wall force applied.
        passivity_dissipated_j: what the passivity controller removed (0 when off).
    """

    unstable: bool
    blew_up: bool
    bouncing: bool
    amplitude_prev_m: float
    amplitude_late_m: float
    wall_work_prev_j: float
    wall_work_late_j: float
    peak_force_n: float
    passivity_dissipated_j: float


@kernel
def device_step_1d(
    x: float, v: float, force_n: float, mass_kg: float, damping: float, dt_s: float
) -> tuple[float, float]:
    """`teleop.master.device.device_step` on one axis (semi-implicit Euler), no workspace box.

    `force_n` is every force but the device's own damping (hand, push, wall).
    """
    v_new = v + (dt_s / mass_kg) * (force_n - damping * v)
    return x + dt_s * v_new, v_new


@kernel
def passivity_step_1d(
    energy_j: float, force_n: float, velocity_m_s: float, dt_s: float, control: bool
) -> tuple[float, float, float]:
    """`haptics.passivity.passivity_step` on one axis, by its kernel with the other two axes
    at zero: (balance, force to apply, dissipated)."""
    damped, _, (energy, dissipated, _) = passivity_port(
        (force_n, 0.0, 0.0),
        (velocity_m_s, 0.0, 0.0),
        dt_s,
        control,
        (energy_j, 0.0, 0),
        MIN_SPEED_M_S,
    )
    return energy, damped[0], dissipated


@kernel
def _poke_kernel(params: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """One poke; `params` and the returned figures are laid out as in `_pack` and `poke`."""
    K, B, rate, m, b, hand = params[0], params[1], params[2], params[3], params[4], params[5]
    k_h, b_h, delay_s, fc_hz, pc, n_sub = (
        params[6],
        params[7],
        params[8],
        params[9],
        params[10],
        params[11],
    )
    v0, gap, depth, push = params[12], params[13], params[14], params[15]
    settle, window, observe = params[16], params[17], params[18]
    T = 1.0 / rate
    # Windows span at least two periods of the contact's natural oscillation (soft walls ring
    # slowly), so a window's amplitude and work are whole cycles, not a phase.
    period_nat = 2.0 * math.pi * math.sqrt(m / (K + (k_h if hand > 0.5 else 0.0)))
    settle = max(settle, 2.0 * period_nat)
    window = max(window, 2.0 * period_nat)
    observe = max(observe, 5.0 * window)
    N = int(n_sub)
    dt = T / N
    delay_sub = round(delay_s / dt)
    # Wall forces held per sample; the delay reads them delay_sub substeps late.
    t_end_max = gap / v0 + settle + observe + 1.0
    n_samples = int(t_end_max / T) + 2
    forces = np.zeros(n_samples)
    a_f = 1.0 - math.exp(-2.0 * math.pi * fc_hz * T) if fc_hz > 0 else 1.0
    x, v = gap, -v0
    x_prev = x
    v_filt = -v0
    energy = 0.0
    dissipated = 0.0
    peak = 0.0
    t_contact = -1.0
    t_early0, t_early1, t_late0, t_end = 1e9, 1e9, 1e9, t_end_max
    lo_e, hi_e, lo_l, hi_l = 1e9, -1e9, 1e9, -1e9
    work_e, work_l = 0.0, 0.0
    blew_up = 0.0
    i = 0
    k = 0
    while True:
        t = i * dt
        if t >= t_end:
            break
        if i % N == 0:  # a wall sample
            v_raw = (x - x_prev) / T
            x_prev = x
            v_filt += a_f * (v_raw - v_filt)
            f = K * (-x) - B * v_filt if x < 0.0 else 0.0
            if pc == 1.0:
                # The port as the renderer wires it: this force and the handle's velocity now.
                energy, f, d = passivity_step_1d(energy, f, v, T, True)
                dissipated += d

            if k < n_samples:
                forces[k] = f
            k += 1
        j = (i - delay_sub) // N
        f_wall = forces[min(j, n_samples - 1)] if j >= 0 else 0.0
        if hand > 0.5:
            target = max(gap - v0 * t, -depth)
            v_target = -v0 if target > -depth else 0.0
            f_ext = k_h * (target - x) + b_h * (v_target - v)
        else:
            f_ext = -push
        x_new, v_new = device_step_1d(x, v, f_ext + f_wall, m, b, dt)
        # The wall's work on the handle less what its spring stores: the energy it generated
        # (an ideal continuous spring generates none; sampling and delay make it positive).
        p_old = -x if x < 0.0 else 0.0
        p_new = -x_new if x_new < 0.0 else 0.0
        work = f_wall * (x_new - x) + 0.5 * K * (p_new * p_new - p_old * p_old)
        x, v = x_new, v_new
        peak = max(peak, abs(f_wall))
        if not (abs(x) < _BLOW_UP_M and math.isfinite(v)):
            blew_up = 1.0
            break
        if t_contact < 0.0 and x < 0.0:
            t_contact = t
            t_end = min(t + settle + observe, t_end_max)
            t_late0 = t_end - window
            t_early0 = t_late0 - window
            t_early1 = t_late0
        if t_early0 <= t < t_early1:
            lo_e, hi_e = min(lo_e, x), max(hi_e, x)
            work_e += work
        if t >= t_late0:
            lo_l, hi_l = min(lo_l, x), max(hi_l, x)
            work_l += work
        i += 1
    out = np.zeros(8)
    out[7] = 1.0 if hi_l > 0.0 else 0.0  # out of the wall in the late window
    out[0] = blew_up
    out[1] = 0.5 * (hi_e - lo_e) if hi_e >= lo_e else 0.0
    out[2] = 0.5 * (hi_l - lo_l) if hi_l >= lo_l else 0.0
    out[3] = work_e
    out[4] = work_l
    out[5] = peak
    out[6] = dissipated
    return out


def _pack(config: DynoConfig, k_n_per_m: float, b_wall_n_s_per_m: float) -> npt.NDArray[np.float64]:
    """The kernel's parameter vector."""
    c = config
    return np.array(
        [
            k_n_per_m,
            b_wall_n_s_per_m,
            c.rate_hz,
            c.handle_mass_kg,
            c.device_damping_n_s_per_m,
            float(c.hand),
            c.arm_stiffness_n_per_m,
            c.arm_damping_n_s_per_m,
            c.delay_ms * 1e-3,
            c.velocity_filter_hz,
            float(PASSIVITY_MODES.index(c.passivity)),
            float(c.substeps),
            c.approach_speed_m_s,
            c.start_gap_m,
            c.press_depth_m,
            c.push_force_n,
            c.settle_s,
            c.window_s,
            c.observe_s,
        ]
    )


def window_verdict(
    config: DynoConfig,
    blew_up: bool,
    bouncing: bool,
    amplitude_prev_m: float,
    amplitude_late_m: float,
    work_prev_j: float,
    work_late_j: float,
) -> bool:
    """The poke's instability verdict from its last two windows (criteria (a)-(d) above).

    Args:
        config: supplies `amplitude_floor_m`, `energy_floor_j` and `growth_ratio`.
        blew_up: non-finite or beyond bounds.
        bouncing: out of contact in the last window.
        amplitude_prev_m, amplitude_late_m: half peak-to-peak position, window before / last.
        work_prev_j, work_late_j: the energy the wall generated, window before / last.

    Returns:
        True when unstable.
    """
    r = config.growth_ratio
    oscillating = amplitude_late_m > config.amplitude_floor_m and amplitude_late_m > r * (
        amplitude_prev_m
    )
    energetic = work_late_j > config.energy_floor_j and work_late_j > r * abs(work_prev_j)
    # A bounce that is plainly dying out (halving per window) is the end of a stable poke; one
    # that is not is a limit cycle, however irregular its window-to-window amplitude.
    bouncing_on = bouncing and amplitude_late_m > 0.5 * amplitude_prev_m
    return blew_up or oscillating or energetic or bouncing_on


def poke(config: DynoConfig, k_n_per_m: float, b_wall_n_s_per_m: float) -> PokeResult:
    """Runs one poke into a wall of stiffness K and damping B and judges it.

    Args:
        config: the device and the loop.
        k_n_per_m: the wall's stiffness K.
        b_wall_n_s_per_m: the wall's damping B.

    Returns:
        The verdict and the windows' figures.
    """
    out = _poke_kernel(_pack(config, k_n_per_m, b_wall_n_s_per_m))
    blew_up = bool(out[0] > 0.5)
    amp_e, amp_l, work_e, work_l = (float(v) for v in out[1:5])
    bouncing = bool(out[7] > 0.5)
    return PokeResult(
        unstable=window_verdict(config, blew_up, bouncing, amp_e, amp_l, work_e, work_l),
        blew_up=blew_up,
        bouncing=bouncing,
        amplitude_prev_m=amp_e,
        amplitude_late_m=amp_l,
        wall_work_prev_j=work_e,
        wall_work_late_j=work_l,
        peak_force_n=float(out[5]),
        passivity_dissipated_j=float(out[6]),
    )


@dataclass(frozen=True)
class Boundary:
    """K_max at one wall damping B.

    Attributes:
        k_max_n_per_m: the largest stable K found (the bracket's stable end).
        k_unstable_n_per_m: the bracket's unstable end (inf when `k_max` itself was stable).
        pokes: simulations run.
        censored: "" inside the range, "below" when even k_min is unstable, "above" when k_max is
            stable.
    """

    k_max_n_per_m: float
    k_unstable_n_per_m: float
    pokes: int
    censored: str


def find_k_max(
    config: DynoConfig,
    b_wall_n_s_per_m: float,
    k_min: float = 10.0,
    k_max: float = 1e6,
    rel_tol: float = 0.01,
    scan_ratio: float = 2.0,
) -> Boundary:
    """The onset of instability at wall damping B: the smallest unstable K, bracketed and bisected.

    K rises from `k_min` by factors of `scan_ratio` until a poke is unstable, then log K is
    bisected between the last stable and that first unstable K. Scanning up first, rather than
    bisecting the whole range, keeps K_max the onset even where stability is not monotone in K
    (an island of apparent stability above the onset would otherwise capture the bisection).

    Args:
        config: the device and the loop.
        b_wall_n_s_per_m: the wall's damping B.
        k_min: the scan's start (N/m).
        k_max: the scan's end (N/m).
        rel_tol: stop when the bracket's ends are within this ratio of each other.
        scan_ratio: the scan's step factor.

    Returns:
        The boundary, censored "below" when `k_min` is already unstable and "above" when no K up
        to `k_max` is.
    """
    if not (0 < k_min < k_max and rel_tol > 0 and scan_ratio > 1):
        raise ValueError(
            "find_k_max: need 0 < k_min < k_max, rel_tol > 0 and scan_ratio > 1, got "
            f"{k_min}, {k_max}, {rel_tol}, {scan_ratio}"
        )
    pokes = 1
    if poke(config, k_min, b_wall_n_s_per_m).unstable:
        return Boundary(0.0, k_min, pokes, "below")
    lo = k_min
    while True:
        hi = min(lo * scan_ratio, k_max)
        pokes += 1
        if poke(config, hi, b_wall_n_s_per_m).unstable:
            break
        if hi >= k_max:
            return Boundary(k_max, math.inf, pokes, "above")
        lo = hi
    while hi / lo > 1.0 + rel_tol:
        mid = math.sqrt(lo * hi)
        pokes += 1
        if poke(config, mid, b_wall_n_s_per_m).unstable:
            hi = mid
        else:
            lo = mid
    return Boundary(lo, hi, pokes, "")


# -- theory ------------------------------------------------------------------------------------


def colgate_k_max(
    device_damping_n_s_per_m: float, b_wall_n_s_per_m: float, period_s: float
) -> float:
    """The passivity bound b > K T / 2 + |B| solved for K (Colgate and Schenkel 1997); 0 if none.

    Args:
        device_damping_n_s_per_m: the device's physical damping b.
        b_wall_n_s_per_m: the wall's damping B.
        period_s: the sampling period T.

    Returns:
        K = 2 (b - |B|) / T, or 0 when |B| >= b (no stiffness is passive).
    """
    return max(0.0, 2.0 * (device_damping_n_s_per_m - abs(b_wall_n_s_per_m)) / period_s)


COLGATE_CITATION = "Colgate & Schenkel 1997, b > KT/2 + |B|"
# The delayed wall's passivity bound is Hulin, Albu-Schaffer and Hirzinger, "Passivity and
# stability boundaries for haptic systems with time delay", IEEE TCST 2014 (doi
# 10.1109/TCST.2013.2283372). The project's stored copy of that paper holds its title page only,
# not its passivity condition, so no delayed bound is implemented: a delayed configuration has
# no cited theory line rather than a guessed one (Colgate's bound assumes no delay beyond the
# hold's and would overstate K_max there).
DELAY_BOUND_STATUS = (
    "Hulin, Albu-Schaffer, Hirzinger, IEEE TCST 2014 (doi 10.1109/TCST.2013.2283372): its "
    "delayed passivity condition is not in the stored text, so not implemented; delayed "
    "configurations have no theory line"
)
# Abbott and Okamura 2005's K <= 2 f_c / Delta needs Coulomb friction f_c and a position
# quantum Delta; the dyno's device (`device_step_1d`) has viscous damping only and reads the
# position exactly, so that bound has nothing to act on.
QUANTISATION_BOUND_STATUS = (
    "Abbott & Okamura 2005 (K <= 2 f_c / Delta) does not apply: the device model has neither "
    "Coulomb friction nor position quantisation"
)


def theory_k_max(
    device_damping_n_s_per_m: float, b_wall_n_s_per_m: float, period_s: float, delay_ms: float
) -> float | None:
    """The cited passivity bound for a configuration, None where no cited bound applies.

    Args:
        device_damping_n_s_per_m: the device's physical damping b.
        b_wall_n_s_per_m: the wall's damping B.
        period_s: the sampling period T.
        delay_ms: the wall force's output delay (beyond the zero-order hold).

    Returns:
        `colgate_k_max` without delay; None with any delay (see DELAY_BOUND_STATUS).
    """
    if delay_ms > 0.0:
        return None
    return colgate_k_max(device_damping_n_s_per_m, b_wall_n_s_per_m, period_s)


def _zoh_terms(
    A: npt.NDArray[np.float64], g: npt.NDArray[np.float64], tau_s: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(e^{A tau}, integral_0^tau e^{A s} ds g) by one augmented matrix exponential."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n] = g
    E = expm(M * tau_s)
    return E[:n, :n], E[:n, n]


@functools.lru_cache(maxsize=256)
def _plant_terms(
    c: DynoConfig,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64], int, float]:
    """The plant over one period: (Phi, the newer force's input, the older one's, q, r) for a
    delay of q T + r (u_{k-q-1} acts over [kT, kT + r), then u_{k-q})."""
    T = c.period_s
    m = c.handle_mass_kg
    damping = c.device_damping_n_s_per_m + (c.arm_damping_n_s_per_m if c.hand else 0.0)
    spring = c.arm_stiffness_n_per_m if c.hand else 0.0
    A = np.array([[0.0, 1.0], [-spring / m, -damping / m]])
    g = np.array([0.0, 1.0 / m])
    delay_s = c.delay_ms * 1e-3
    q = math.floor(delay_s / T + 1e-9)
    r = max(0.0, delay_s - q * T)
    Phi, _ = _zoh_terms(A, g, T)
    _, Gam_r = _zoh_terms(A, g, r)
    Phi_rest, Gam_rest = _zoh_terms(A, g, T - r)
    return Phi, Gam_rest, Phi_rest @ Gam_r, q, r


def closed_loop_radius(config: DynoConfig, k_n_per_m: float, b_wall_n_s_per_m: float) -> float:
    """Spectral radius of the linearised sampled loop over one period (< 1: stable).

    The state: the plant (x, v), the previous sample x_{k-1}, the filtered velocity, and the
    wall forces still in the delay line. The plant is the continuous m x'' = u - (b [+ b_h]) x'
    [- k_h x] discretised exactly; a delay of q T + r splits each period between two held forces.
    """
    c = config
    T = c.period_s
    Phi, G_new, G_old, q, r = _plant_terms(c)
    a_f = (
        1.0 - math.exp(-2.0 * math.pi * c.velocity_filter_hz * T)
        if c.velocity_filter_hz > 0
        else 1.0
    )
    L = q + 1  # forces u_{k-1} ... u_{k-q-1} kept in the line
    n = 4 + L
    # u_k = -K x_k - B vf_k, vf_k = (1 - a) vf_{k-1} + a (x_k - x_{k-1}) / T
    u_row = np.zeros(n)
    u_row[0] = -k_n_per_m - b_wall_n_s_per_m * a_f / T
    u_row[2] = b_wall_n_s_per_m * a_f / T
    u_row[3] = -b_wall_n_s_per_m * (1.0 - a_f)
    M = np.zeros((n, n))

    # the force applied in this period: u_{k-q} (index) and u_{k-q-1}
    def force_row(lag: int) -> npt.NDArray[np.float64]:
        """The row that reads u_{k-lag} from the state (lag 0: computed now)."""
        if lag == 0:
            return u_row
        row = np.zeros(n)
        row[4 + lag - 1] = 1.0
        return row

    new_row = force_row(q)
    old_row = force_row(q + 1) if r > 0 else np.zeros(n)
    M[0:2, 0:2] = Phi
    M[0:2, :] += np.outer(G_new, new_row) + np.outer(G_old, old_row)
    M[2, 0] = 1.0  # x_{k-1} <- x_k
    M[3, :] = u_row * 0.0
    M[3, 0] = a_f / T
    M[3, 2] = -a_f / T
    M[3, 3] = 1.0 - a_f
    M[4, :] = u_row  # u_{k-1} <- u_k
    for lag in range(1, L):
        M[4 + lag, 4 + lag - 1] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def linear_k_max(
    config: DynoConfig,
    b_wall_n_s_per_m: float,
    k_min: float = 10.0,
    k_max: float = 1e6,
    rel_tol: float = 1e-3,
) -> float:
    """The linearised loop's K_max at B by bisection on the spectral radius (0: none stable).

    Args:
        config: the device and the loop (the passivity controller is ignored: it is not linear).
        b_wall_n_s_per_m: the wall's damping B.
        k_min: the bracket's low end (N/m).
        k_max: the bracket's high end; returned when it is still stable.
        rel_tol: the bracket's final ratio.

    Returns:
        The largest K found stable.
    """
    config = replace(config, passivity="off")
    if closed_loop_radius(config, k_max, b_wall_n_s_per_m) < 1.0:
        return k_max
    if closed_loop_radius(config, k_min, b_wall_n_s_per_m) >= 1.0:
        return 0.0
    lo, hi = k_min, k_max
    while hi / lo > 1.0 + rel_tol:
        mid = math.sqrt(lo * hi)
        if closed_loop_radius(config, mid, b_wall_n_s_per_m) >= 1.0:
            hi = mid
        else:
            lo = mid
    return lo
