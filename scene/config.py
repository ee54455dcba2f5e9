"""Configuration sections owned by `scene/`: the robot choice and the world's geometry."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RobotConfig:
    """Which slave robot to load.

    Args:
        name: a key of `scene.robots.ROBOT_NAMES` ("panda" or "tx60l").
        urdf_path: load this URDF instead of the built-in one (same tool-frame conventions).
    """

    name: str = "panda"
    urdf_path: str | None = None


@dataclass(frozen=True)
class SceneConfig:
    """The pybullet world: fixed step, gravity, a table and one rigid block under the tool.

    The block is placed under the robot's tool at its home pose so that every robot gets the
    same task geometry: its top face sits `clearance_m` below the tool sphere's lowest point.
    """

    dt_s: float = 1e-3
    gravity_m_per_s2: float = 9.81
    # The table is a solid box from the floor to the block's underside, its near edge clear of
    # the robot's base so the two never overlap.
    table_near_edge_x_m: float = 0.15
    table_depth_m: float = 0.6
    table_width_m: float = 0.8
    block_size_m: tuple[float, float, float] = (0.30, 0.30, 0.06)
    clearance_m: float = 0.05
    # The block's material (scene.materials): its friction, and, for a soft material, the
    # simulation's contact compliance. Bullet multiplies the two bodies' friction coefficients,
    # so the tool is 1.0 and the block carries the pair's coefficient against steel.
    block_material: str = "wood"
    material_set: str = "realistic"
    # "block": one block of `block_material`; "slabs": a row of slabs of `slab_materials` along
    # +y in the block's footprint (seed 000's order: wood, silica gel, foam, sponge).
    preset: str = "block"
    slab_materials: tuple[str, ...] = ("wood", "silica_gel", "foam", "sponge")
    tool_friction: float = 1.0
    # A soft block is simulated with a linear contact spring: Hertz linearised at this depth.
    soft_contact_depth_m: float = 0.005
    solver_iterations: int = 50
