"""The scan worker's loop, run in a thread on a real pipe: it mirrors each request's scene."""

from __future__ import annotations

import multiprocessing as mp
import threading

import numpy as np
import pytest

from scene.robots import RobotModel
from scene.world import PhysicsWorld, layout_for
from teleop.config import Config
from teleop.config_io import config_to_dict
from teleop.engine.scan_worker import _worker_main, load_reconstruction

pytestmark = pytest.mark.slow  # a real process (engine, worker or browser): seconds to minutes each


def test_the_worker_scans_the_scene_each_request_describes(panda: RobotModel, tmp_path) -> None:
    config = Config()
    with PhysicsWorld(panda, config.scene) as world:
        base = [
            (o.name, list(o.center_m), list(o.half_extents_m), o.material.name)
            for o in world.objects.values()
        ]
    top = layout_for(panda, config.scene).block_top_z_m
    a, b = [0.307, 0.08, top + 0.02], [0.247, 0.08, top + 0.02]
    post = ("post", a, [0.02, 0.02, 0.02], "steel")
    moved = ("post", b, [0.02, 0.02, 0.02], "steel")
    ours, theirs = mp.Pipe()
    worker = threading.Thread(target=_worker_main, args=(theirs, str(tmp_path)), daemon=True)
    worker.start()

    def request(i: int, objects: list) -> tuple[str, dict]:
        payload = {
            "id": i,
            "config": config_to_dict(config),
            "objects": objects,
            "q_rad": panda.home_q_rad.tolist(),
        }
        ours.send(("scan", payload))
        assert ours.poll(120), "the worker never answered"
        return ours.recv()

    def post_points(message: dict) -> np.ndarray:
        """The cloud's points on the post's top face (its sides are seen from one side only)."""
        rec = load_reconstruction(message)
        names = np.array(rec.label_names)[rec.cloud_labels]
        pts = rec.cloud_m[names == "post"]
        return pts[pts[:, 2] > top + 0.038]

    try:
        kind, first = request(1, [*base, post])
        assert kind == "surface" and first["id"] == 1
        assert np.linalg.norm(post_points(first).mean(axis=0)[:2] - a[:2]) < 0.01
        kind, second = request(2, [*base, moved])
        assert np.linalg.norm(post_points(second).mean(axis=0)[:2] - b[:2]) < 0.01
        kind, third = request(3, base)  # a reset session: the post is gone
        assert kind == "surface" and "post" not in third["label_names"]
        kind, bad = request(4, [("box", [0, 0, 0.5], [0.1, 0.1, 0.1], "unobtainium")])
        assert kind == "scan_failed" and "unobtainium" in bad["error"]
        kind, _ = request(5, base)  # and it goes on serving
        assert kind == "surface"
    finally:
        ours.send(("stop", None))
        worker.join(10)
    assert not worker.is_alive()
