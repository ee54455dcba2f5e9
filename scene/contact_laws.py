"""The contact laws: the one truth the simulated slave feels and the renderer renders.

Three laws of a rigid steel sphere (radius R) against an object, each a pure function of the
deformation d (penetration, > 0 inside) and its rate d_dot (> 0 moving in):

- rigid: no penetration; an approach faster than `RESTITUTION_THRESHOLD_M_S` leaves with
  -e times its normal velocity (Newton's restitution, 003 eq 11's e);
- Hertz with Hunt-Crossley damping: F = K d^(3/2) + lambda d^(3/2) d_dot, K = (4/3) E* sqrt(R)
  (000 eq 11, E* = E / (1 - nu^2), the tool rigid), lambda = (3/2) (1 - e) K / v_ref (Hunt and
  Crossley, J. Appl. Mech. 42 (1975) 440: e ~ 1 - (2/3) alpha v, taken at v_ref = 0.1 m/s, the
  project's middle approach speed; the same choice as paper 002's wall simulation);
- Kelvin-Voigt: F = m d_ddot + b d_dot + k d (003 eq 13), k the Hertz stiffness linearised at
  the working depth, b = 2 zeta sqrt(k m).

All clip at 0: an object pushes, never pulls. `implicit_normal_force_n` is how the simulation
applies a law at any stiffness: backward Euler on the contact's normal coordinate, the same
update pybullet's semi-implicit Euler makes (d' = d + dt u'), solved exactly for the scalar force.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from scene.materials import Material, linearised_hertz_stiffness_n_per_m

LAW_MODELS: tuple[str, ...] = ("rigid", "hertz", "kelvin_voigt")
HUNT_CROSSLEY_V_REF_M_S = 0.1
# Below this approach speed a rigid contact does not bounce: a resting contact must not chatter
# (pybullet's own restitution threshold is 0.2 m/s; ours is lower so 0.05 m/s impacts bounce).
RESTITUTION_THRESHOLD_M_S = 0.005
# Share of a rigid contact's penetration removed per tick (Baumgarte's position correction; 0.2
# is Bullet's default ERP).
POSITION_CORRECTION = 0.2
# Johnson, Contact Mechanics (1985) section 11.4: a Hertz impact lasts 2.94 d_max / v.
HERTZ_DURATION_FACTOR = 2.94


@dataclass(frozen=True)
class ContactLaw:
    """One object's law against the tool, its constants resolved.

    Attributes:
        model: one of LAW_MODELS.
        restitution: e in [0, 1].
        hertz_gain: K of F = K d^(3/2), N/m^1.5.
        hc_lambda: Hunt-Crossley's lambda, N s/m^2.5.
        kv_mass_kg, kv_damping_n_s_per_m, kv_stiffness_n_per_m: 003 eq 13's m, b, k.
    """

    model: str
    restitution: float
    hertz_gain: float
    hc_lambda: float
    kv_mass_kg: float
    kv_damping_n_s_per_m: float
    kv_stiffness_n_per_m: float


def hertz_gain(effective_modulus_pa: float, radius_m: float) -> float:
    """000 eq 11's K = (4/3) E* sqrt(R) of F = K d^(3/2)."""
    return 4.0 / 3.0 * effective_modulus_pa * math.sqrt(radius_m)


def hertz_tangent_n_per_m(gain: float, force_n: float) -> float:
    """000 eq 11's tangent dF/dd at the force F: with F = K d^(3/2), 1.5 K^(2/3) F^(1/3)."""
    return 1.5 * gain ** (2.0 / 3.0) * force_n ** (1.0 / 3.0)


def hunt_crossley_lambda(
    gain: float, restitution: float, v_ref_m_s: float = HUNT_CROSSLEY_V_REF_M_S
) -> float:
    """Hunt and Crossley (1975): lambda = (3/2) (1 - e) K / v_ref."""
    return 1.5 * (1.0 - restitution) * gain / v_ref_m_s


def law_for(material: Material, radius_m: float, kv_depth_m: float, model: str = "") -> ContactLaw:
    """The law of `material` against a tool of `radius_m`.

    Args:
        material: the object's material.
        radius_m: the tool sphere's radius R.
        kv_depth_m: the depth at which Kelvin-Voigt's k linearises Hertz.
        model: the law ("" = the material's default model).

    Returns:
        The resolved law.
    """
    model = model or material.default_model
    if model not in LAW_MODELS:
        raise ValueError(f"contact law: model={model!r}; use one of {', '.join(LAW_MODELS)}")
    gain = hertz_gain(material.effective_modulus_pa, radius_m)
    k = linearised_hertz_stiffness_n_per_m(material.effective_modulus_pa, radius_m, kv_depth_m)
    b = 2.0 * material.damping_ratio * math.sqrt(k * material.effective_mass_kg)
    return ContactLaw(
        model,
        material.restitution,
        gain,
        hunt_crossley_lambda(gain, material.restitution),
        material.effective_mass_kg,
        b,
        k,
    )


def hertz_force_n(gain: float, depth_m: float) -> float:
    """000 eq 11: F = K d^(3/2) (0 when not touching)."""
    return gain * depth_m**1.5 if depth_m > 0.0 else 0.0


def hunt_crossley_force_n(gain: float, lam: float, depth_m: float, rate_m_s: float) -> float:
    """Hertz with Hunt-Crossley damping: max(0, (K + lambda d_dot) d^(3/2))."""
    if depth_m <= 0.0:
        return 0.0
    return max(0.0, (gain + lam * rate_m_s) * depth_m**1.5)


def kelvin_voigt_force_n(
    mass_kg: float,
    damping_n_s_per_m: float,
    stiffness_n_per_m: float,
    x_m: float,
    xd_m_s: float,
    xdd_m_s2: float,
) -> float:
    """003 eq 13: max(0, m xdd + b xd + k x) of the deformation x (0 when not touching)."""
    if x_m <= 0.0:
        return 0.0
    return max(0.0, mass_kg * xdd_m_s2 + damping_n_s_per_m * xd_m_s + stiffness_n_per_m * x_m)


def law_force_n(law: ContactLaw, depth_m: float, rate_m_s: float, accel_m_s2: float = 0.0) -> float:
    """The normal force of a compliant law at (d, d_dot, d_ddot); rigid has none (0)."""
    if law.model == "hertz":
        return hunt_crossley_force_n(law.hertz_gain, law.hc_lambda, depth_m, rate_m_s)
    if law.model == "kelvin_voigt":
        return kelvin_voigt_force_n(
            law.kv_mass_kg,
            law.kv_damping_n_s_per_m,
            law.kv_stiffness_n_per_m,
            depth_m,
            rate_m_s,
            accel_m_s2,
        )
    return 0.0


def restitution_impulse_n_s(mass_kg: float, approach_m_s: float, restitution: float) -> float:
    """003 eq 8-11: the impulse that turns an approach u (> 0) into a rebound -e u: M (1 + e) u."""
    return mass_kg * (1.0 + restitution) * approach_m_s if approach_m_s > 0.0 else 0.0


def hertz_impact_duration_s(mass_kg: float, gain: float, speed_m_s: float) -> float:
    """Johnson (1985) eq 11.24: d_max = (5 m v^2 / (4 K))^(2/5), t_c = 2.94 d_max / v.

    (Johnson's 15 m v^2 / (16 E* R^1/2) with K = (4/3) E* R^1/2.)
    """
    if speed_m_s <= 0.0:
        return 0.0
    d_max = (5.0 * mass_kg * speed_m_s * speed_m_s / (4.0 * gain)) ** 0.4
    return HERTZ_DURATION_FACTOR * d_max / speed_m_s


def half_sine_share(t_from_onset_s: float, dt_s: float, duration_s: float) -> float:
    """The share of a half-sine pulse of `duration_s` that falls in [t, t + dt] (sums to 1).

    Hertz's impact force is close to a half sine of its duration (Johnson 1985, fig. 11.9).
    """
    if duration_s <= dt_s:
        return 1.0 if t_from_onset_s <= 0.5 * dt_s else 0.0
    a = min(max(t_from_onset_s, 0.0), duration_s)
    b = min(max(t_from_onset_s + dt_s, 0.0), duration_s)
    return 0.5 * (math.cos(math.pi * a / duration_s) - math.cos(math.pi * b / duration_s))


def implicit_normal_force_n(
    law: ContactLaw,
    depth_m: float,
    rate_m_s: float,
    free_rate_m_s: float,
    mass_kg: float,
    dt_s: float,
) -> float:
    """The normal force over the next step, by backward Euler on the contact coordinate.

    The tool's penetration rate at the step's end is u' = u_free - dt F / m (u_free: the rate
    without contact force, m: the slave's mass along the normal), its depth d' = d + dt u'. A
    compliant law gives F = law(d', u', (u' - u) / dt); the scalar equation is monotone in u',
    so Newton inside its bracket converges for any stiffness (metal Hertz included). Rigid: F
    brings u' to -e u after an approach faster than RESTITUTION_THRESHOLD_M_S, else to what
    closes the gap (or removes POSITION_CORRECTION of the penetration).

    Args:
        law: the object's law.
        depth_m: d at the step's start (< 0: a gap).
        rate_m_s: u = d_dot at the step's start.
        free_rate_m_s: u_free.
        mass_kg: the slave's effective mass along the normal.
        dt_s: the step.

    Returns:
        F >= 0 on the tool along the normal, constant over the step.
    """
    reach = -depth_m / dt_s  # the rate that just reaches the surface at the step's end
    if free_rate_m_s <= reach:
        return 0.0  # the tool does not reach the surface (or leaves it) without help
    if law.model == "rigid":
        if rate_m_s > RESTITUTION_THRESHOLD_M_S:
            target = -law.restitution * rate_m_s
        else:
            target = reach if depth_m < 0.0 else POSITION_CORRECTION * reach
        return max(0.0, mass_kg * (free_rate_m_s - target) / dt_s)

    lo, hi = reach, free_rate_m_s  # residual(lo) <= 0 (no force at the surface), residual(hi) >= 0
    u = hi
    for _ in range(60):
        # Newton on r(u) = u - u_free + dt F(u) / m, kept inside the bracket (bisection when a
        # step leaves it): r is monotone, so the bracket always holds the root.
        r, slope = _residual(law, depth_m, rate_m_s, free_rate_m_s, mass_kg, dt_s, u)
        if r > 0.0:
            hi = u
        else:
            lo = u
        step = u - r / slope if slope > 0.0 else 0.5 * (lo + hi)
        u_next = step if lo < step < hi else 0.5 * (lo + hi)
        if abs(u_next - u) <= 1e-13 * (1.0 + abs(u)) or hi - lo <= 1e-13 * (1.0 + abs(hi)):
            u = u_next
            break
        u = u_next
    return max(0.0, mass_kg * (free_rate_m_s - u) / dt_s)


def _residual(
    law: ContactLaw,
    depth_m: float,
    rate_m_s: float,
    free_rate_m_s: float,
    mass_kg: float,
    dt_s: float,
    u: float,
) -> tuple[float, float]:
    """r(u') = u' - u_free + dt F(d + dt u', u', (u' - u) / dt) / m and dr/du' (>= 1)."""
    d = depth_m + dt_s * u
    if d <= 0.0:
        return u - free_rate_m_s, 1.0
    if law.model == "hertz":
        root = math.sqrt(d)
        force = (law.hertz_gain + law.hc_lambda * u) * d * root
        slope = 1.5 * root * dt_s * (law.hertz_gain + law.hc_lambda * u) + law.hc_lambda * d * root
    else:  # kelvin_voigt
        m, b, k = law.kv_mass_kg, law.kv_damping_n_s_per_m, law.kv_stiffness_n_per_m
        force = m * (u - rate_m_s) / dt_s + b * u + k * d
        slope = m / dt_s + b + k * dt_s
    if force <= 0.0:
        return u - free_rate_m_s, 1.0
    return u - free_rate_m_s + dt_s * force / mass_kg, 1.0 + dt_s * slope / mass_kg


def implicit_friction_n(
    mu: float,
    normal_force_n: float,
    free_slip_m_s: float,
    mass_kg: float,
    dt_s: float,
    v_sigma_m_s: float,
) -> float:
    """The friction magnitude over the next step: Coulomb mu F_n, regularised below v_sigma
    (003 eq 12's threshold), backward Euler in the slip so a stick holds at any mu F_n / v_sigma.

    Returns:
        |F_t| >= 0, acting against the free slip's direction.
    """
    if free_slip_m_s <= 0.0 or normal_force_n <= 0.0 or mu <= 0.0:
        return 0.0
    c = mu * normal_force_n / v_sigma_m_s  # the viscous slope below v_sigma
    return min(mu * normal_force_n, c * free_slip_m_s / (1.0 + c * dt_s / mass_kg))


def implicit_friction_world_n(
    mu: float,
    normal_force_n: float,
    free_slip_m_s: npt.NDArray[np.float64],
    tangent_inverse_mass: npt.NDArray[np.float64],
    tangent_basis: npt.NDArray[np.float64],
    dt_s: float,
    v_sigma_m_s: float,
) -> npt.NDArray[np.float64]:
    """The friction force over the next step in the contact plane, backward Euler in the slip.

    `implicit_friction_n` in two dimensions: with the end slip u = u_free + dt A f (A the tool
    point's inverse mass in the plane), f = -(mu F_n / v_sigma) u below the cone and
    -mu F_n u / |u| on it. That is the f of |f| <= mu F_n minimising
    0.5 f^T (dt A + v_sigma / (mu F_n) I) f + f . u_free: -(H + lam I)^-1 u_free, lam = 0
    inside the cone, else the lam >= 0 that puts f on it (|f(lam)| falls with lam). A sliding
    friction then opposes the slip at the step's end; opposing the free slip instead (right only
    for an isotropic A) turns a push across the slide into a friction across it.

    Args:
        mu: the friction coefficient. normal_force_n: F_n.
        free_slip_m_s: (3,) the slip at the step's end without friction (in the plane).
        tangent_inverse_mass: (3, 3) the tool point's inverse mass.
        tangent_basis: (2, 3) two orthonormal directions of the contact plane.
        dt_s: the step. v_sigma_m_s: the slip below which the friction is viscous.

    Returns:
        (3,) the friction force on the tool, in the plane.
    """
    limit = mu * normal_force_n
    if limit <= 0.0:
        return np.zeros(3)
    T = np.asarray(tangent_basis, dtype=float)
    u = T @ np.asarray(free_slip_m_s, dtype=float)
    K = T @ tangent_inverse_mass @ T.T
    f1, f2 = friction_in_plane_n(
        limit,
        float(u[0]),
        float(u[1]),
        dt_s * float(K[0, 0]),
        dt_s * 0.5 * float(K[0, 1] + K[1, 0]),
        dt_s * float(K[1, 1]),
        v_sigma_m_s / limit,
    )
    return np.asarray(T.T @ np.array([f1, f2]), dtype=float)


def friction_in_plane_n(
    limit_n: float, u1: float, u2: float, g11: float, g12: float, g22: float, reg: float
) -> tuple[float, float]:
    """`implicit_friction_world_n`'s solve in the plane's coordinates, in floats (it runs every
    step of a contact): f = -(H + lam I)^-1 u, H = [[g11, g12], [g12, g22]] + reg I (dt A and
    the regularisation), |f| <= limit_n."""
    if limit_n <= 0.0 or (u1 == 0.0 and u2 == 0.0):
        return 0.0, 0.0
    a, b, d = g11 + reg, g12, g22 + reg
    # H = Q diag(h1, h2) Q^T by the 2 x 2 closed form (c, s: the first eigenvector).
    mean, half = 0.5 * (a + d), math.hypot(0.5 * (a - d), b)
    h1, h2 = mean + half, mean - half
    theta = 0.5 * math.atan2(2.0 * b, a - d)
    c, s = math.cos(theta), math.sin(theta)
    w1, w2 = c * u1 + s * u2, -s * u1 + c * u2
    # |f(lam)|^2 = w1^2 / (h1 + lam)^2 + w2^2 / (h2 + lam)^2 falls from |f(0)| to 0: Newton on
    # the secular equation 1 / |f(lam)| = 1 / limit_n (concave in lam: from lam = 0 it climbs
    # to the root without passing it).
    lam = 0.0
    for _ in range(50):
        g1, g2 = w1 / (h1 + lam), w2 / (h2 + lam)
        norm = math.hypot(g1, g2)
        if norm <= limit_n * (1.0 + 1e-12):
            break
        dnorm = -(g1 * g1 / (h1 + lam) + g2 * g2 / (h2 + lam)) / norm  # d|f| / dlam
        lam += (1.0 / limit_n - 1.0 / norm) * norm * norm / -dnorm
    g1, g2 = w1 / (h1 + lam), w2 / (h2 + lam)
    scale = min(1.0, limit_n / max(math.hypot(g1, g2), 1e-300))
    return -scale * (c * g1 - s * g2), -scale * (s * g1 + c * g2)
