"""Per-step contact and feedback math, as pure functions over explicit state.

The public surface: `HapticRenderer` (composed by `Session.step`), its `RendererParams`,
`RenderInput` and `RenderOutput`, the `HapticsConfig` section and the slave's `SlaveDynamics`.
"""

from __future__ import annotations

from haptics.config import HapticsConfig
from haptics.dynamics import SlaveDynamics, slave_dynamics
from haptics.renderer import HapticRenderer, RendererParams, RenderInput, RenderOutput

__all__ = [
    "HapticRenderer",
    "HapticsConfig",
    "RenderInput",
    "RenderOutput",
    "RendererParams",
    "SlaveDynamics",
    "slave_dynamics",
]
