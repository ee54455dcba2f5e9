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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Keeps each module's tests on one pytest-xdist worker (scripts/test runs two).

    `--dist loadgroup` sends a group to one worker; a test without an `xdist_group` mark joins
    its module's group, so module fixtures (an engine, a browser, a Ray cluster) start once.
    Modules that must not overlap each other (the Ray clusters) share a named group.
    """
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))
