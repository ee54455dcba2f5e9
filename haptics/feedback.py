"""Feedback shaping: from the contact force on the slave's tool to the force on the master."""

from __future__ import annotations

import math

import numpy as np

from haptics.config import HapticsConfig


def clamp_force_norm(force_n: np.ndarray, max_force_n: float) -> tuple[np.ndarray, bool]:
    """Scales `force_n` (3,) down to `max_force_n` when its norm exceeds it, keeping direction.

    Returns:
        (the clamped force, whether it was clamped).
    """
    fx, fy, fz = force_n
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm <= max_force_n:
        return force_n, False
    return force_n * (max_force_n / norm), True


def feedback_force(
    contact_force_world_n: np.ndarray, config: HapticsConfig
) -> tuple[np.ndarray, bool]:
    """The force the master device renders for a contact force on the slave's tool.

    Args:
        contact_force_world_n: (3,) force the environment applies to the tool, world frame.
        config: the haptics section (scale, device maximum).

    Returns:
        ((3,) feedback force in the world frame, whether the device clamp was active).
    """
    assert contact_force_world_n.shape == (3,)
    return clamp_force_norm(config.force_scale * contact_force_world_n, config.max_feedback_force_n)
