"""The world's contact record owns its arrays: it freezes only arrays it made itself."""

from __future__ import annotations

import numpy as np

from scene.world import LawContact, _record


def _row(
    point: tuple[float, ...], normal: tuple[float, ...], distance_m: float
) -> tuple[object, ...]:
    """A pybullet closest-points row: the point on the object at 6, the normal at 7."""
    return (0, 1, 2, -1, -1, (0.0, 0.0, 0.0), point, normal, distance_m)


def test_the_record_of_the_laws_leaves_their_arrays_alone() -> None:
    point, normal, friction = np.array([0.1, 0.2, 0.0]), np.array([0.0, 0.0, 2.0]), np.ones(3)
    law = LawContact("block", point, normal, 4.0, friction, 1e-3)
    touching = [("block", _row((0.1, 0.2, 0.0), (0.0, 0.0, 1.0), -1e-3))]
    record = _record((law,), touching)
    # the caller's arrays stay writeable; the record's are new and frozen
    assert all(a.flags.writeable for a in (point, normal, friction))
    ours = (record.point_world_m, record.normal_world, record.friction_force_world_n)
    assert not any(a.flags.writeable for a in ours)
    assert not any(np.shares_memory(a, b) for a in ours for b in (point, normal, friction))
    # a caller reusing its buffers does not move the record
    point[:], normal[:], friction[:] = 9.0, 9.0, 9.0
    np.testing.assert_array_equal(record.point_world_m, [0.1, 0.2, 0.0])
    np.testing.assert_array_equal(record.normal_world, [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(record.friction_force_world_n, [1.0, 1.0, 1.0])
    assert (record.body, record.normal_force_n, record.penetration_m) == ("block", 8.0, 1e-3)


def test_the_record_of_a_touch_without_laws_is_the_deepest_point() -> None:
    touching = [
        ("slab", _row((0.0, 0.0, 0.01), (0.0, 0.0, 1.0), -1e-4)),
        ("block", _row((0.1, 0.0, 0.02), (1.0, 0.0, 0.0), -2e-4)),
    ]
    record = _record((), touching)
    assert (record.body, record.n_points, record.normal_force_n) == ("block", 2, 0.0)
    assert record.penetration_m == 2e-4
    np.testing.assert_array_equal(record.normal_world, [1.0, 0.0, 0.0])
    ours = (record.point_world_m, record.normal_world, record.friction_force_world_n)
    assert not any(a.flags.writeable for a in ours)
