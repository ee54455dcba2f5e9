"""Shared fixtures: robots are loaded once per test session (pinocchio parsing is the slow part)."""

from __future__ import annotations

import pytest
from hypothesis import settings

from scene.config import RobotConfig
from scene.robots import ROBOT_NAMES, RobotModel, load_robot

# No per-example deadline: hypothesis's default (200 ms) times each example by the wall clock,
# which on a loaded host, or on the first call of a compiled kernel (numba loading its cache),
# measures the machine, not the code.
settings.register_profile("telehaptics", deadline=None)
settings.load_profile("telehaptics")


@pytest.fixture(scope="session", params=ROBOT_NAMES)
def robot(request: pytest.FixtureRequest) -> RobotModel:
    """Each robot of the registry in turn."""
    return load_robot(RobotConfig(name=request.param))


@pytest.fixture(scope="session")
def panda() -> RobotModel:
    return load_robot(RobotConfig(name="panda"))


@pytest.fixture(scope="session")
def tx60l() -> RobotModel:
    return load_robot(RobotConfig(name="tx60l"))
