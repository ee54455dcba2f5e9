"""003 eq 16: the flexible-joint restoring force and torque on a link.

A simulator that integrates each link as its own body (maximal coordinates, as 003's engine
does) lets a link drift from the pose its joints imply; eq 16 pulls it back with a joint-like
spring k_p and damper k_v. pybullet's multibodies are integrated in reduced coordinates, where a
link's pose is always exactly the pose its joint state implies, so this project's simulation has
no such gap; the function is here for a maximal-coordinate world and is not applied in the loop.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from haptics._checks import non_negative, positive


def link_restoring_wrench(
    mass_kg: float,
    inertia_kg_m2: np.ndarray,
    x_theory: pin.SE3,
    x_actual: pin.SE3,
    v_theory_m_s: np.ndarray,
    v_actual_m_s: np.ndarray,
    w_theory_rad_s: np.ndarray,
    w_actual_rad_s: np.ndarray,
    k_v: float,
    k_p: float,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """003 eq 16: [F; N] = k_v [m (v - v') / T; I (w - w') / T] + k_p (x - x').

    The pose error x - x' is the position difference and, for the torque, the rotation vector
    log3(R R'^T). Quantities are in the link's frame, as in the paper.

    Args:
        mass_kg: m_i. inertia_kg_m2: (3, 3) I_i about the centre of mass.
        x_theory, x_actual: the link pose from the joint state, and its actual pose.
        v_theory_m_s, v_actual_m_s: (3,) centre-of-mass velocities.
        w_theory_rad_s, w_actual_rad_s: (3,) angular velocities.
        k_v: joint damping gain (dimensionless, per 003). k_p: joint stiffness (N/m, N m/rad).
        dt_s: the sampling period T.

    Returns:
        ((3,) force, (3,) torque) to add to the link.
    """
    where = "flexible-joint correction (003 eq 16)"
    positive(where, "mass_kg", mass_kg)
    non_negative(where, "k_v", k_v)
    non_negative(where, "k_p", k_p)
    positive(where, "dt_s", dt_s)
    force = k_v * mass_kg * (v_theory_m_s - v_actual_m_s) / dt_s + k_p * (
        x_theory.translation - x_actual.translation
    )
    rot_err = pin.log3(x_theory.rotation @ x_actual.rotation.T)
    torque = k_v * inertia_kg_m2 @ (w_theory_rad_s - w_actual_rad_s) / dt_s + k_p * rot_err
    return force, torque
