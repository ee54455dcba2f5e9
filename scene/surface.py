"""The haptic-ready surface: a closest-point index over a triangle mesh, and the tool's proxy.

`SurfaceIndex` wraps Open3D's `RaycastingScene` (an Embree BVH): one closest-point query costs
~12-20 us here, where trimesh's proximity query costs 1.2-3.5 ms. Building it holds the GIL for
~0.3 us a triangle, so a reconstruction is decimated before it is indexed.

`proxy_step` is a god-object for the tool sphere: the contact is the sphere against the surface,
with the surface's face normal deciding which side is free (faces wind toward the scanner), and
a memory of the plane it touched, so that a goal pushed through a thin shell, or between the
points of a sparse patch, keeps being pushed back out of the side it came from instead of popping
through to the far side.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import open3d as o3d
import trimesh

from scene.contact import NO_CONTACT, ContactRecord

_BEHIND_TOLERANCE_M = 1e-6


class SurfaceIndex:
    """Closest-point queries over a labelled triangle mesh (owns the Open3D scene).

    Args:
        vertices_m: (V, 3) world-frame vertices.
        triangles: (T, 3) vertex indices; each face's normal (right-hand winding) points to the
            free side.
        triangle_labels: (T,) index into `label_names` per triangle.
        label_names: object names (the contact record's `body`).
        source: what the mesh is ("scan", "primitives"), for the UI and logs.
    """

    def __init__(
        self,
        vertices_m: npt.NDArray[np.float64],
        triangles: npt.NDArray[np.integer[Any]],
        triangle_labels: npt.NDArray[np.integer[Any]],
        label_names: Sequence[str],
        source: str = "mesh",
    ) -> None:
        vertices = np.ascontiguousarray(vertices_m, dtype=np.float32)
        tris = np.ascontiguousarray(triangles, dtype=np.uint32)
        labels = np.asarray(triangle_labels, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or tris.ndim != 2 or tris.shape[1] != 3:
            raise ValueError(
                f"surface: need (V, 3) vertices and (T, 3) triangles, got "
                f"{vertices.shape} and {tris.shape}"
            )
        if tris.shape[0] == 0:
            raise ValueError("surface: the mesh has no triangles")
        if labels.shape != (tris.shape[0],):
            raise ValueError(f"surface: {labels.shape[0]} labels for {tris.shape[0]} triangles")
        if int(tris.max()) >= vertices.shape[0] or not np.all(np.isfinite(vertices)):
            raise ValueError("surface: triangle indices out of range or non-finite vertices")
        if labels.min() < 0 or labels.max() >= len(label_names):
            raise ValueError("surface: a triangle label is not in label_names")
        self.source = source
        self.n_triangles = int(tris.shape[0])
        self.label_names = tuple(label_names)
        self._triangle_names = [self.label_names[i] for i in labels]
        self._scene = o3d.t.geometry.RaycastingScene()
        # open3d's stub makes Tensor's dtype and device required; they default at run time.
        self._scene.add_triangles(
            o3d.core.Tensor(vertices),  # type: ignore[call-overload]
            o3d.core.Tensor(tris),  # type: ignore[call-overload]
        )
        # The query tensor shares memory with this array: each query writes into it in place.
        self._query = np.zeros((1, 3), dtype=np.float32)
        self._query_tensor = o3d.core.Tensor.from_numpy(self._query)
        self.closest(vertices[0].astype(float))  # builds the BVH now, not on the first tick

    def closest(
        self, point_m: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], str]:
        """The closest surface point to `point_m` (3,): (point (3,), face normal (3,), label)."""
        x, y, z = (float(v) for v in point_m)
        cx, cy, cz, nx, ny, nz, label = self.closest_xyz(x, y, z)
        return np.array((cx, cy, cz)), np.array((nx, ny, nz)), label

    def closest_xyz(
        self, x: float, y: float, z: float
    ) -> tuple[float, float, float, float, float, float, str]:
        """`closest` in plain floats: (cx, cy, cz, nx, ny, nz, label); the per-tick form
        (small numpy arrays cost ~1 us an operation, floats ~50 ns)."""
        q = self._query
        q[0, 0], q[0, 1], q[0, 2] = x, y, z
        r = self._scene.compute_closest_points(self._query_tensor)
        cx, cy, cz = r["points"].numpy()[0].tolist()
        nx, ny, nz = r["primitive_normals"].numpy()[0].tolist()
        return cx, cy, cz, nx, ny, nz, self._triangle_names[int(r["primitive_ids"].numpy()[0])]

    def distances(self, points_m: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """(N,) unsigned distances of (N, 3) points to the surface (batched, for evaluation)."""
        pts = o3d.core.Tensor(  # type: ignore[call-overload]  # dtype, device default (stub)
            np.ascontiguousarray(points_m, dtype=np.float32).reshape(-1, 3)
        )
        return self._scene.compute_distance(pts).numpy().astype(float)


def box_mesh(
    boxes: Iterable[tuple[Any, ...]],
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.integer[Any]],
    npt.NDArray[np.integer[Any]],
    tuple[str, ...],
]:
    """Triangle meshes of boxes and cylinders, faces wound outward.

    Args:
        boxes: (name, centre, half extents) for axis-aligned boxes, or (name, centre, half
            extents, shape, orientation xyzw) as `scene.world.SceneObject` holds them (a
            cylinder's half extents are (r, r, length / 2), its axis along its own z).

    Returns:
        (vertices (V, 3), triangles (T, 3), triangle labels (T,), label names).
    """
    vertices, triangles, labels, names = [], [], [], []
    offset = 0
    for i, item in enumerate(boxes):
        name, center, half = item[:3]
        shape = item[3] if len(item) > 3 else "box"
        xyzw = item[4] if len(item) > 4 else (0.0, 0.0, 0.0, 1.0)
        half = np.asarray(half, dtype=float)
        if shape == "cylinder":
            mesh = trimesh.creation.cylinder(radius=half[0], height=2.0 * half[2], sections=96)
        else:
            mesh = trimesh.creation.box(extents=2.0 * half)
        x, y, z, w = xyzw
        R = trimesh.transformations.quaternion_matrix((w, x, y, z))[:3, :3]
        v = np.asarray(mesh.vertices) @ R.T + np.asarray(center, dtype=float)
        f = np.asarray(mesh.faces)
        vertices.append(v)
        triangles.append(f + offset)
        labels.append(np.full(f.shape[0], i))
        names.append(name)
        offset += v.shape[0]
    if not names:
        raise ValueError("surface: no boxes to mesh")
    return (
        np.concatenate(vertices),
        np.concatenate(triangles),
        np.concatenate(labels),
        tuple(names),
    )


def _zeros3() -> npt.NDArray[np.float64]:
    return np.zeros(3)


@dataclass(frozen=True)
class ProxyState:
    """The tool proxy between ticks.

    Attributes:
        in_contact: whether the proxy touched the surface last tick.
        proxy_m: (3,) the proxy sphere's centre (= the goal when free).
        point_m: (3,) the last contact point on the surface.
        normal: (3,) the last contact normal (out of the surface, toward the proxy).
        body: the last touched object.
        query_m: (3,) where the surface was last queried; query_dist_m its distance (-1: none).
        queries, skipped: how many ticks queried the index, and how many a distance bound let
            skip the query (the goal provably too far from the surface to touch it).
    """

    in_contact: bool = False
    proxy_m: npt.NDArray[np.float64] = field(default_factory=_zeros3)
    point_m: npt.NDArray[np.float64] = field(default_factory=_zeros3)
    normal: npt.NDArray[np.float64] = field(default_factory=_zeros3)
    body: str = ""
    query_m: npt.NDArray[np.float64] = field(default_factory=_zeros3)
    query_dist_m: float = -1.0
    queries: int = 0
    skipped: int = 0


def proxy_reset_cache(state: ProxyState) -> ProxyState:
    """The state for a new index: the touched plane is kept, the distance bound is not."""
    return ProxyState(
        state.in_contact,
        state.proxy_m,
        state.point_m,
        state.normal,
        state.body,
        state.query_m,
        -1.0,
        state.queries,
        state.skipped,
    )


def proxy_step(
    index: SurfaceIndex,
    state: ProxyState,
    goal_m: npt.NDArray[np.float64],
    radius_m: float,
    skin_m: float = 0.0,
    margin_m: float = 0.002,
) -> tuple[ProxyState, ContactRecord]:
    """One tick of the tool proxy against the surface.

    Args:
        index: the surface.
        state: last tick's proxy state.
        goal_m: (3,) where the tool sphere's centre is (the proxy's goal).
        radius_m: the tool sphere's radius.
        skin_m: contact starts when the sphere is this close to the surface (the depth is
            still measured from the surface: 0 until the sphere meets it).
        margin_m: the distance bound skips the query only when the goal is this much clear of
            the skin.

    Returns:
        (new state, contact record). The record's `penetration_m` is the goal's depth past the
        proxy along the normal; its forces are zero (the session adds the simulation's).
    """
    # Plain floats throughout: this runs every tick, and 3-vectors in numpy cost ~1 us an op.
    gx, gy, gz = (float(v) for v in goal_m)
    if state.query_dist_m >= 0.0:
        qx, qy, qz = state.query_m.tolist()
        moved = math.sqrt((gx - qx) ** 2 + (gy - qy) ** 2 + (gz - qz) ** 2)
        # The distance to a surface changes no faster than the point moves (1-Lipschitz).
        if state.query_dist_m - moved > radius_m + skin_m + margin_m:
            return (
                ProxyState(
                    False,
                    np.array((gx, gy, gz)),
                    state.point_m,
                    state.normal,
                    state.body,
                    state.query_m,
                    state.query_dist_m,
                    state.queries,
                    state.skipped + 1,
                ),
                NO_CONTACT,
            )
    cx, cy, cz, nx, ny, nz, body = index.closest_xyz(gx, gy, gz)
    dist = math.sqrt((gx - cx) ** 2 + (gy - cy) ** 2 + (gz - cz) ** 2)
    if state.in_contact:
        px, py, pz = state.proxy_m.tolist()
        if (px - cx) * nx + (py - cy) * ny + (pz - cz) * nz < -_BEHIND_TOLERANCE_M:
            # The closest face turns its back to the proxy: the goal went through a surface
            # (a thin shell, a gap). The proxy stays on the side it came from, on the plane it
            # touched.
            cx, cy, cz = state.point_m.tolist()
            nx, ny, nz = state.normal.tolist()
            body = state.body
    dx, dy, dz = gx - cx, gy - cy, gz - cz
    s = dx * nx + dy * ny + dz * nz
    if s > _BEHIND_TOLERANCE_M and dist > 0.0:
        # In front of the face: the sphere against its closest point (edges and corners too).
        ux, uy, uz = dx / dist, dy / dist, dz / dist
        depth = radius_m - dist
    else:
        ux, uy, uz = nx, ny, nz  # on or behind the surface: pushed out along the face normal
        depth = radius_m - s
    query_m = np.array((gx, gy, gz))
    query_dist = dist if s > 0.0 else 0.0
    if depth <= -skin_m:
        return (
            ProxyState(
                False,
                query_m,
                state.point_m,
                state.normal,
                state.body,
                query_m,
                query_dist,
                state.queries + 1,
                state.skipped,
            ),
            NO_CONTACT,
        )
    depth = max(depth, 0.0)
    normal = np.array((ux, uy, uz))
    proxy = np.array((gx + depth * ux, gy + depth * uy, gz + depth * uz))
    point = proxy - radius_m * normal
    normal.flags.writeable = False
    point.flags.writeable = False
    new = ProxyState(
        True, proxy, point, normal, body, query_m, query_dist, state.queries + 1, state.skipped
    )
    record = ContactRecord(
        in_contact=True,
        n_points=1,
        body=body,
        point_world_m=point,
        normal_world=normal,
        penetration_m=depth,
    )
    return new, record
