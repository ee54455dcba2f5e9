"""The contact record read from pybullet's contact points."""

from __future__ import annotations

import numpy as np
import pytest

from scene.contact import NO_CONTACT, contact_from_points

ROBOT, TOOL, BLOCK = 3, 8, 2
NAMES = {BLOCK: "block", ROBOT: "panda"}


def _point(
    body_a: int,
    link_a: int,
    body_b: int,
    link_b: int,
    normal_on_b,
    fn,
    f1,
    d1,
    f2,
    d2,
    distance=-1e-4,
    pos_a=(0.0, 0.0, 0.5),
    pos_b=(0.0, 0.0, 0.4999),
):
    return (
        0,
        body_a,
        body_b,
        link_a,
        link_b,
        pos_a,
        pos_b,
        tuple(normal_on_b),
        distance,
        fn,
        f1,
        tuple(d1),
        f2,
        tuple(d2),
    )


def test_tool_as_body_a_gets_normal_and_friction_as_listed() -> None:
    pts = [_point(ROBOT, TOOL, BLOCK, -1, (0, 0, 1), 10.0, 2.0, (1, 0, 0), -1.0, (0, 1, 0))]
    c = contact_from_points(pts, ROBOT, TOOL, NAMES)
    assert c.in_contact and c.n_points == 1 and c.body == "block"
    assert c.normal_force_n == pytest.approx(10.0)
    np.testing.assert_allclose(c.normal_world, [0, 0, 1])
    np.testing.assert_allclose(c.friction_force_world_n, [2.0, -1.0, 0.0])
    np.testing.assert_allclose(c.force_world_n, [2.0, -1.0, 10.0])
    assert c.penetration_m == pytest.approx(1e-4)
    np.testing.assert_allclose(c.point_world_m, [0.0, 0.0, 0.4999])


def test_tool_as_body_b_gets_the_reaction() -> None:
    """The manifold listed the block first: the tool receives minus the force on the block."""
    pts = [
        _point(
            BLOCK,
            -1,
            ROBOT,
            TOOL,
            (0, 0, -1),
            10.0,
            2.0,
            (1, 0, 0),
            0.0,
            (0, 1, 0),
            pos_a=(0.0, 0.0, 0.4999),
            pos_b=(0.0, 0.0, 0.5),
        )
    ]
    c = contact_from_points(pts, ROBOT, TOOL, NAMES)
    np.testing.assert_allclose(c.force_world_n, [-2.0, 0.0, 10.0])
    np.testing.assert_allclose(c.normal_world, [0, 0, 1])
    np.testing.assert_allclose(c.point_world_m, [0.0, 0.0, 0.4999])


def test_several_points_sum_and_other_links_are_ignored() -> None:
    pts = [
        _point(ROBOT, TOOL, BLOCK, -1, (0, 0, 1), 4.0, 0.0, (1, 0, 0), 0.0, (0, 1, 0)),
        _point(ROBOT, TOOL, BLOCK, -1, (0, 0, 1), 6.0, 0.0, (1, 0, 0), 0.0, (0, 1, 0)),
        _point(ROBOT, 5, BLOCK, -1, (0, 0, 1), 100.0, 0.0, (1, 0, 0), 0.0, (0, 1, 0)),
    ]
    c = contact_from_points(pts, ROBOT, TOOL, NAMES)
    assert c.n_points == 2
    assert c.normal_force_n == pytest.approx(10.0)


def test_no_tool_points_is_no_contact() -> None:
    pts = [_point(ROBOT, 5, BLOCK, -1, (0, 0, 1), 100.0, 0.0, (1, 0, 0), 0.0, (0, 1, 0))]
    assert contact_from_points(pts, ROBOT, TOOL, NAMES) is NO_CONTACT
    assert contact_from_points([], ROBOT, TOOL, NAMES) is NO_CONTACT
    assert not NO_CONTACT.in_contact and NO_CONTACT.force_world_n.tolist() == [0, 0, 0]


def test_a_point_beyond_the_margin_with_no_force_is_not_contact() -> None:
    pts = [
        _point(
            ROBOT, TOOL, BLOCK, -1, (0, 0, 1), 0.0, 0.0, (1, 0, 0), 0.0, (0, 1, 0), distance=2e-3
        )
    ]
    assert contact_from_points(pts, ROBOT, TOOL, NAMES) is NO_CONTACT
