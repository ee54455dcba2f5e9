"""Master-to-slave mapping: where the slave's tool should be for a master position."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FixedMapping:
    """Slave target = anchor + scale * master position, with a fixed tool orientation.

    Attributes:
        anchor_world_m: (3,) slave tool position for the master at its origin.
        R_world_tool: (3, 3) the tool orientation the slave holds.
        scale: master-to-slave position scale.
    """

    anchor_world_m: np.ndarray
    R_world_tool: np.ndarray
    scale: float = 1.0


def map_to_slave(mapping: FixedMapping, master_m: np.ndarray) -> np.ndarray:
    """(3,) slave tool target in the world frame for a (3,) master position."""
    return mapping.anchor_world_m + mapping.scale * master_m
