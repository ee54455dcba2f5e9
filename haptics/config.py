"""Configuration section owned by `haptics/`: how the contact force becomes feedback."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HapticsConfig:
    """Feedback shaping.

    Args:
        force_scale: slave-to-master force scaling (1.0: the operator feels the contact force).
        max_feedback_force_n: the master's maximum force (Omega.3: 12 N); the clamp is last.
    """

    force_scale: float = 1.0
    max_feedback_force_n: float = 12.0
