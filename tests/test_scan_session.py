"""Sessions rendering contact from a surface index: the true primitives and the scan."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scene.robots import RobotModel
from scene.surface import ProxyState, proxy_step
from teleop.config import Config
from teleop.events import AddObstacle, MoveObject
from teleop.session import Session


def _config(surface: str, **scene) -> Config:
    config = Config()
    return replace(config, scene=replace(config.scene, contact_surface=surface, **scene))


def _press(session: Session, steps: int) -> np.ndarray:
    return np.array([session.step(session.dt_s).feedback_force_n for _ in range(steps)])


@pytest.mark.slow
def test_the_proxy_on_the_true_boxes_renders_what_pybullet_renders(panda: RobotModel) -> None:
    # With no skin the proxy's contact (sphere against the box mesh) is pybullet's own: the
    # same press gives the same feedback. This checks the proxy against an independent model.
    with Session(_config("simulation"), robot=panda) as sim:
        truth = _press(sim, 2500)
    with Session(_config("primitives", proxy_skin_m=0.0), robot=panda) as prim:
        assert prim.surface is not None and prim.surface.status().triangles == 24
        proxied = _press(prim, 2500)
    assert np.abs(truth).max() > 1.0  # the press touched
    assert np.sqrt(np.mean(np.sum((proxied - truth) ** 2, axis=1))) < 1e-3


@pytest.mark.slow
def test_an_obstacle_changes_the_scanned_surface_within_one_scan(panda: RobotModel) -> None:
    with Session(_config("scan"), robot=panda) as session:
        surface = session.surface
        assert surface is not None and surface.status().version == 1
        top = session.world.layout.block_top_z_m
        cx, cy, _ = session.world.layout.block_center_m
        above = np.array([cx, cy + 0.08, top + 0.04 + 0.02])  # 2 cm above the post's top
        _, before = proxy_step(surface.index, ProxyState(), above, 0.025)
        assert not before.in_contact  # nothing there yet: the block is 6 cm down
        session.command(AddObstacle("post", (cx, cy + 0.08, top + 0.02), (0.04, 0.04, 0.04)))
        session.step(session.dt_s)
        status = surface.status()
        assert status.version == 2 and status.scene_version == 1
        _, after = proxy_step(surface.index, ProxyState(), above, 0.025)
        assert after.in_contact and after.body == "post"
        assert after.penetration_m == pytest.approx(0.005, abs=1.5e-3)  # within the scan's error
        # The post moves 6 cm along -x: the next scan has it there, and not where it was.
        session.command(MoveObject("post", (cx - 0.06, cy + 0.08, top + 0.02)))
        session.step(session.dt_s)
        assert surface.status().version == 3
        _, old = proxy_step(surface.index, ProxyState(), above, 0.025)
        _, new = proxy_step(surface.index, ProxyState(), above - [0.06, 0.0, 0.0], 0.025)
        assert not old.in_contact and new.in_contact and new.body == "post"


@pytest.mark.slow
def test_a_scan_session_presses_the_block_close_to_the_true_one(panda: RobotModel) -> None:
    with Session(_config("primitives"), robot=panda) as prim:
        truth = _press(prim, 2500)
    with Session(_config("scan"), robot=panda) as scan:
        scanned = _press(scan, 2500)
    rms = np.sqrt(np.mean(np.sum((scanned - truth) ** 2, axis=1)))
    assert rms < 1.0, rms  # of a 12 N press; measured 0.2 N (BENCHMARKS.md)


def test_an_unknown_contact_surface_is_named(panda: RobotModel) -> None:
    with pytest.raises(ValueError, match="contact_surface='lidar'"):
        Session(_config("lidar"), robot=panda)


def test_a_move_of_a_missing_object_names_the_objects(panda: RobotModel) -> None:
    with Session(_config("simulation"), robot=panda) as session:
        session.command(MoveObject("ghost", (0.0, 0.0, 0.5)))
        with pytest.raises(ValueError, match="no object named 'ghost'; objects: table, block"):
            session.apply_events()
        session.step(session.dt_s)  # the session goes on
