"""Scan a `PhysicsWorld`, reconstruct it, index it, and measure the result against the truth."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from scene.config import SceneConfig
from scene.reconstruction import Reconstruction, reconstruct
from scene.scanner import Scan, scan_world
from scene.surface import SurfaceIndex, box_mesh
from scene.world import PhysicsWorld

# Above the table the workspace reaches this high (the tallest obstacle a scan keeps).
_WORKSPACE_HEIGHT_M = 0.4


def workspace_box(
    world: PhysicsWorld, margin_m: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The crop box: the table's top footprint and what stands on it, grown by `margin_m`."""
    table = world.objects["table"]
    c, h = np.asarray(table.center_m), np.asarray(table.half_extents_m)
    top = c[2] + h[2]
    lo = np.array([c[0] - h[0], c[1] - h[1], top]) - margin_m
    hi = np.array([c[0] + h[0], c[1] + h[1], top + _WORKSPACE_HEIGHT_M]) + margin_m
    return lo, hi


def scan_scene(
    world: PhysicsWorld, scene: SceneConfig, scan_index: int = 0
) -> tuple[Scan, Reconstruction]:
    """Scans the world as it stands and reconstructs the surface (0.5-1 s; never per tick).

    Args:
        world: the world to scan (only read).
        scene: the scene section (its scanner and reconstruction settings).
        scan_index: which scan of the session this is: the noise is seeded with
            (scanner.seed, scan_index), so a session's scans differ but repeat run to run.

    Raises:
        ScanError: the scan cannot become a surface (see `reconstruct`).
    """
    scan = scan_world(
        world.client,
        world.body_names,
        world.robot_body,
        scene.scanner,
        np.asarray(world.layout.block_center_m),
        np.random.default_rng((scene.scanner.seed, scan_index)),
    )
    lo, hi = workspace_box(world, scene.reconstruction.workspace_margin_m)
    return scan, reconstruct(scan, scene.reconstruction, lo, hi)


def surface_from_reconstruction(rec: Reconstruction) -> SurfaceIndex:
    """The haptic index of a reconstruction."""
    return SurfaceIndex(rec.vertices_m, rec.triangles, rec.triangle_labels, rec.label_names, "scan")


def surface_from_world(world: PhysicsWorld) -> SurfaceIndex:
    """The haptic index of the world's true boxes (table, block or slabs, obstacles)."""
    v, t, labels, names = box_mesh(
        (obj.name, obj.center_m, obj.half_extents_m, obj.shape, obj.orientation_xyzw)
        for obj in world.objects.values()
    )
    return SurfaceIndex(v, t, labels, names, "primitives")


@dataclass(frozen=True)
class SurfaceError:
    """How far a reconstruction is from the truth, both ways, in metres.

    Attributes:
        accuracy_mean_m, accuracy_max_m: reconstructed surface -> true surface.
        completeness_mean_m, completeness_max_m: the truth the scanner saw -> reconstruction.
        chamfer_m: the mean of the two means; hausdorff_m: the larger maximum.
    """

    accuracy_mean_m: float
    accuracy_max_m: float
    completeness_mean_m: float
    completeness_max_m: float

    @property
    def chamfer_m(self) -> float:
        """Symmetric Chamfer distance (mean of both directions' mean distances)."""
        return 0.5 * (self.accuracy_mean_m + self.completeness_mean_m)

    @property
    def hausdorff_m(self) -> float:
        """Symmetric Hausdorff distance."""
        return max(self.accuracy_max_m, self.completeness_max_m)


def surface_error(
    rec: Reconstruction,
    truth: SurfaceIndex,
    seen_truth_m: npt.NDArray[np.float64],
    samples: int = 20000,
    seed: int = 0,
) -> SurfaceError:
    """Chamfer and Hausdorff parts of a reconstruction against the true geometry.

    The truth is only compared where the scanner could see it: `seen_truth_m` are the points of
    a noise-free scan (hidden faces are not the reconstruction's fault).

    Args:
        rec: the reconstruction.
        truth: the true surface's index.
        seen_truth_m: (N, 3) true surface points the scanner sees, inside the workspace.
        samples: points sampled uniformly on the reconstructed mesh.
        seed: the sampling seed.
    """
    mesh_points = _sample_mesh(rec.vertices_m, rec.triangles, samples, seed)
    accuracy = truth.distances(mesh_points)
    recon = SurfaceIndex(rec.vertices_m, rec.triangles, rec.triangle_labels, rec.label_names)
    completeness = recon.distances(seen_truth_m)
    return SurfaceError(
        float(accuracy.mean()),
        float(accuracy.max()),
        float(completeness.mean()),
        float(completeness.max()),
    )


def _sample_mesh(
    vertices: npt.NDArray[np.float64], triangles: npt.NDArray[np.integer[Any]], n: int, seed: int
) -> npt.NDArray[np.float64]:
    """`n` points uniform over the mesh's area."""
    rng = np.random.default_rng(seed)
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    pick = rng.choice(area.size, size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return (
        (1 - s)[:, None] * a[pick] + (s * (1 - r2))[:, None] * b[pick] + (s * r2)[:, None] * c[pick]
    )
