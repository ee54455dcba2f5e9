"""The contact record: what touches the tool, read from pybullet's contact points."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from scene.frozen import fast_init

# Indices into a pybullet contact-point tuple (see pybullet's getContactPoints).
_BODY_A, _BODY_B, _LINK_A, _LINK_B = 1, 2, 3, 4
_POS_ON_A, _POS_ON_B, _NORMAL_ON_B, _DISTANCE, _NORMAL_FORCE = 5, 6, 7, 8, 9
_FRICTION_1, _FRICTION_DIR_1, _FRICTION_2, _FRICTION_DIR_2 = 10, 11, 12, 13


def _zeros3() -> npt.NDArray[np.float64]:
    out = np.zeros(3)
    out.flags.writeable = False
    return out


@fast_init
@dataclass(frozen=True)
class ContactRecord:
    """The contact on the tool after one physics step, summed over its contact points.

    Attributes:
        in_contact: whether any contact point carries force or touches (distance <= 0).
        n_points: number of pybullet contact points on the tool.
        body: name of the object touched ("" when none; the largest normal force wins).
        point_world_m: (3,) contact point on the object, weighted by normal force.
        normal_world: (3,) unit normal, pointing from the object into the tool.
        normal_force_n: magnitude of the normal force on the tool (>= 0).
        friction_force_world_n: (3,) tangential force on the tool.
        penetration_m: deepest overlap of the tool into the object (>= 0).
    """

    in_contact: bool = False
    n_points: int = 0
    body: str = ""
    point_world_m: npt.NDArray[np.float64] = field(default_factory=_zeros3)
    normal_world: npt.NDArray[np.float64] = field(default_factory=_zeros3)
    normal_force_n: float = 0.0
    friction_force_world_n: npt.NDArray[np.float64] = field(default_factory=_zeros3)
    penetration_m: float = 0.0

    @property
    def force_world_n(self) -> npt.NDArray[np.float64]:
        """(3,) total contact force on the tool: normal plus friction."""
        return self.normal_force_n * self.normal_world + self.friction_force_world_n


NO_CONTACT = ContactRecord()


def contact_from_points(
    points: Sequence[tuple[Any, ...]],  # pybullet's getContactPoints rows
    robot_body: int,
    tool_link: int,
    body_names: Mapping[int, str],
) -> ContactRecord:
    """Sums the pybullet contact points that involve the tool link into one record.

    `points` must come from an unfiltered `getContactPoints()` call, which lists points in the
    contact manifold's own body order. pybullet swaps the normal, but not the friction
    directions, when a query names the bodies the other way round; its friction vector is the
    force on the manifold's first body. Reading unfiltered points and assigning the sign here
    keeps the friction on the tool opposed to sliding whichever body pybullet listed first.

    Args:
        points: pybullet contact-point tuples.
        robot_body: pybullet body id of the robot.
        tool_link: pybullet link index of the tool sphere.
        body_names: body id -> object name, for the record's `body`.

    Returns:
        The summed record, or `NO_CONTACT` when the tool touches nothing.
    """
    fx = fy = fz = 0.0  # total force on the tool
    nx = ny = nz = 0.0  # normal force on the tool
    px = py = pz = 0.0  # normal-force-weighted contact point
    normal_total = 0.0
    deepest = 0.0
    n = 0
    best_body, best_force = -1, -1.0
    touching = False
    first: tuple[Any, ...] | None = None
    first_sign = 1.0
    for pt in points:
        if pt[_BODY_A] == robot_body and pt[_LINK_A] == tool_link:
            sign, other = 1.0, pt[_BODY_B]
        elif pt[_BODY_B] == robot_body and pt[_LINK_B] == tool_link:
            sign, other = -1.0, pt[_BODY_A]
        else:
            continue
        n += 1
        if first is None:
            first, first_sign = pt, sign
        fn = pt[_NORMAL_FORCE]
        nb, d1, d2 = pt[_NORMAL_ON_B], pt[_FRICTION_DIR_1], pt[_FRICTION_DIR_2]
        f1, f2 = pt[_FRICTION_1], pt[_FRICTION_2]
        # Force on body A of the manifold: fn * normalOnB + friction; the tool gets `sign` of it.
        nfx, nfy, nfz = sign * fn * nb[0], sign * fn * nb[1], sign * fn * nb[2]
        nx, ny, nz = nx + nfx, ny + nfy, nz + nfz
        fx += nfx + sign * (f1 * d1[0] + f2 * d2[0])
        fy += nfy + sign * (f1 * d1[1] + f2 * d2[1])
        fz += nfz + sign * (f1 * d1[2] + f2 * d2[2])
        pos = pt[_POS_ON_B] if sign > 0 else pt[_POS_ON_A]
        px, py, pz = px + fn * pos[0], py + fn * pos[1], pz + fn * pos[2]
        normal_total += fn
        distance = pt[_DISTANCE]
        touching = touching or distance <= 0.0 or fn > 0.0
        deepest = max(deepest, -distance)
        if fn > best_force:
            best_body, best_force = other, fn
    if first is None or not touching:
        return NO_CONTACT
    normal_mag = math.sqrt(nx * nx + ny * ny + nz * nz)
    if normal_mag > 0.0:
        unit = np.array((nx / normal_mag, ny / normal_mag, nz / normal_mag))
        point = np.array((px / normal_total, py / normal_total, pz / normal_total))
    else:
        # Touching with zero force: the geometric normal and point of the first tool point.
        unit = first_sign * np.asarray(first[_NORMAL_ON_B], dtype=float)
        point = np.asarray(first[_POS_ON_B] if first_sign > 0 else first[_POS_ON_A], dtype=float)
    friction = np.array((fx - nx, fy - ny, fz - nz))
    for arr in (unit, point, friction):
        arr.setflags(write=False)  # cheaper than `arr.flags.writeable = False`
    return ContactRecord(
        in_contact=True,
        n_points=n,
        body=body_names.get(best_body, f"body{best_body}"),
        point_world_m=point,
        normal_world=unit,
        normal_force_n=normal_mag,
        friction_force_world_n=friction,
        penetration_m=deepest,
    )
