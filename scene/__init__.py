"""The world: robot models, the pybullet world and its contact record."""

from __future__ import annotations

from scene.config import RobotConfig, SceneConfig
from scene.contact import NO_CONTACT, ContactRecord
from scene.errors import RobotFileError, UnknownRobotError
from scene.robots import ROBOT_NAMES, RobotModel, load_robot
from scene.world import PhysicsWorld, WorldLayout

__all__ = [
    "NO_CONTACT",
    "ROBOT_NAMES",
    "ContactRecord",
    "PhysicsWorld",
    "RobotConfig",
    "RobotFileError",
    "RobotModel",
    "SceneConfig",
    "UnknownRobotError",
    "WorldLayout",
    "load_robot",
]
