"""Friction on the tool: Coulomb with a threshold (003 eq 12) and Hertz-corrected (000 eq 13)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from haptics._checks import finite_vector, non_negative, positive


def coulomb_threshold_friction(
    mu: float, normal_force_n: float, v_t_m_s: npt.NDArray[np.float64], v_sigma_m_s: float
) -> npt.NDArray[np.float64]:
    """003 eq 12: F_t = -mu F_n v_t/|v_t| for |v_t| >= v_sigma, scaled by |v_t|/v_sigma below it.

    The paper writes mu sgn(v_t) F_n for the magnitude; the force on the tool opposes sliding,
    so the sign here is minus the sliding direction. The ramp under v_sigma stops the chatter a
    sign function makes around v_t = 0.

    Args:
        mu: Coulomb coefficient.
        normal_force_n: F_n >= 0.
        v_t_m_s: (3,) tangential velocity of the tool on the surface.
        v_sigma_m_s: the threshold v_sigma > 0.

    Returns:
        (3,) friction force on the tool.
    """
    where = "Coulomb friction (003 eq 12)"
    non_negative(where, "mu", mu)
    non_negative(where, "normal_force_n", normal_force_n)
    finite_vector(where, "v_t_m_s", v_t_m_s)
    positive(where, "v_sigma_m_s", v_sigma_m_s)
    speed = math.sqrt(float(v_t_m_s @ v_t_m_s))
    if speed == 0.0:
        return np.zeros(3)
    magnitude = mu * normal_force_n * min(1.0, speed / v_sigma_m_s)
    return v_t_m_s * (-magnitude / speed)


def hertz_corrected_friction(
    mu: float,
    normal_force_n: float,
    poisson_ratio: float,
    radius_m: float,
    depth_m: float,
    v_t_m_s: npt.NDArray[np.float64],
    delta: float,
    stiffness_n_per_m: float,
    v_sigma_m_s: float,
) -> npt.NDArray[np.float64]:
    """000 eq 13: F_f = mu F_n [1 + (2 nu - 1) 3 a^2 / (10 R^2)] n_v + delta sqrt(K) v_e, a^2 = R d.

    n_v is the unit vector against the sliding velocity v_e (so friction opposes sliding), and
    the viscous term acts against v_e too. The Coulomb part keeps 003 eq 12's ramp below
    v_sigma, so the force is continuous at rest.

    Args:
        mu: Coulomb coefficient. normal_force_n: F_n >= 0.
        poisson_ratio: nu of the object. radius_m: R of the tool. depth_m: d >= 0.
        v_t_m_s: (3,) sliding velocity v_e.
        delta: the contact stiffness coefficient (>= 0), stiffness_n_per_m: K (>= 0).
        v_sigma_m_s: the ramp threshold.

    Returns:
        (3,) friction force on the tool.
    """
    where = "Hertz-corrected friction (000 eq 13)"
    positive(where, "radius_m", radius_m)
    non_negative(where, "depth_m", depth_m)
    non_negative(where, "delta", delta)
    non_negative(where, "stiffness_n_per_m", stiffness_n_per_m)
    a2 = radius_m * depth_m
    correction = 1.0 + (2.0 * poisson_ratio - 1.0) * 3.0 * a2 / (10.0 * radius_m * radius_m)
    coulomb = coulomb_threshold_friction(mu * correction, normal_force_n, v_t_m_s, v_sigma_m_s)
    return coulomb - delta * math.sqrt(stiffness_n_per_m) * v_t_m_s
