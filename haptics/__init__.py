"""Per-step contact and feedback math, as pure functions over explicit state."""

from __future__ import annotations

from haptics.config import HapticsConfig
from haptics.feedback import clamp_force_norm, feedback_force

__all__ = ["HapticsConfig", "clamp_force_norm", "feedback_force"]
