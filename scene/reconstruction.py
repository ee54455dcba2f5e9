"""From a scan to a haptic-ready surface: Open3D's crop, clean-up, normals and meshing.

Pipeline (timed per stage): crop to the workspace, voxel down-sampling, statistical outlier
removal (after the down-sampling: the same result on a tenth of the points), a flatness check
that refuses noise, normals oriented toward the scanner, Poisson with density trimming or ball
pivoting, decimation to a triangle budget, and each triangle labelled with the object its
nearest scan point lies on. This is offline work (0.3-0.8 s); it never runs in the 1 kHz loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import open3d as o3d
from scipy.spatial import cKDTree

from scene.config import ReconstructionConfig
from scene.errors import ScanError
from scene.scanner import Scan

METHODS = ("poisson", "ball_pivoting")

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)


@dataclass(frozen=True)
class Reconstruction:
    """A reconstructed surface and the cloud it came from.

    Attributes:
        vertices_m: (V, 3) mesh vertices, world frame.
        triangles: (T, 3) vertex indices; faces wind so that their normals face the scanner.
        triangle_labels: (T,) index into `label_names` of the object under each triangle.
        label_names: object names.
        cloud_m: (M, 3) the cleaned, down-sampled points (what the page shows).
        cloud_labels: (M,) their labels.
        scanner_m: (3,) the scanner's position.
        timings_s: seconds per stage ("crop", "downsample", "outliers", "normals", "mesh",
            "decimate", "label", "total").
        method: the meshing method.
    """

    vertices_m: npt.NDArray[np.float64]
    triangles: npt.NDArray[np.integer[Any]]
    triangle_labels: npt.NDArray[np.integer[Any]]
    label_names: tuple[str, ...]
    cloud_m: npt.NDArray[np.float64]
    cloud_labels: npt.NDArray[np.integer[Any]]
    scanner_m: npt.NDArray[np.float64]
    timings_s: dict[str, float]
    method: str

    def __post_init__(self) -> None:
        t = self.triangles.shape[0]
        assert self.vertices_m.ndim == 2 and self.vertices_m.shape[1] == 3, self.vertices_m.shape
        assert self.triangles.shape == (t, 3), self.triangles.shape
        assert self.triangle_labels.shape == (t,), self.triangle_labels.shape
        assert self.cloud_m.shape == (self.cloud_labels.shape[0], 3), self.cloud_m.shape


def check_config(config: ReconstructionConfig) -> None:
    """Names the first unusable setting."""
    if config.method not in METHODS:
        raise ValueError(f"reconstruction: method={config.method!r}; use one of {METHODS}")
    for name in ("voxel_m", "normal_radius_m", "outlier_std_ratio"):
        if not getattr(config, name) > 0:
            raise ValueError(f"reconstruction: {name} must be > 0, got {getattr(config, name)}")
    if not 4 <= config.poisson_depth <= 11:
        raise ValueError(
            f"reconstruction: poisson_depth must be in [4, 11], got {config.poisson_depth}"
        )
    if not 0.0 <= config.density_quantile < 1.0:
        raise ValueError("reconstruction: density_quantile must be in [0, 1)")
    if config.max_triangles < 12 or config.outlier_neighbours < 1 or config.min_points < 4:
        raise ValueError(
            "reconstruction: need max_triangles >= 12, outlier_neighbours >= 1, min_points >= 4"
        )


def _flat_share(pcd: o3d.geometry.PointCloud, radius_m: float) -> float:
    """Share of points whose neighbourhood is flat (surface variation < 0.05).

    Surface variation is lambda_min / sum(lambda) of the local covariance: 0 on a plane, 1/3 for
    points spread evenly in 3-D, which is what a scan of noise looks like.
    """
    pcd.estimate_covariances(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=30))
    cov = np.asarray(pcd.covariances)
    eig = np.linalg.eigvalsh(cov)
    total = eig.sum(axis=1)
    variation = np.divide(eig[:, 0], total, out=np.ones_like(total), where=total > 0)
    return float(np.mean(variation < 0.05))


def reconstruct(
    scan: Scan,
    config: ReconstructionConfig,
    workspace_lo_m: npt.NDArray[np.float64],
    workspace_hi_m: npt.NDArray[np.float64],
) -> Reconstruction:
    """Reconstructs the scanned surface inside the workspace box.

    Args:
        scan: the scan (world frame).
        config: the reconstruction section.
        workspace_lo_m, workspace_hi_m: (3,) corners of the crop box.

    Returns:
        The mesh (decimated to `max_triangles`), labelled per triangle, and the cleaned cloud.

    Raises:
        ScanError: too few points in the workspace (an empty scan, a camera looking away) or
            points that do not lie on surfaces (noise); the message says which and how many.
    """
    check_config(config)
    t = {"start": time.perf_counter()}
    lo = np.asarray(workspace_lo_m, dtype=float).reshape(3)
    hi = np.asarray(workspace_hi_m, dtype=float).reshape(3)
    if not np.all(hi > lo):
        raise ValueError(f"reconstruction: workspace box {lo} .. {hi} is empty")
    pts = scan.points_world_m
    finite = np.all(np.isfinite(pts), axis=1)
    inside = finite & np.all((pts >= lo) & (pts <= hi), axis=1)
    pts, labels = pts[inside], scan.labels[inside]
    t["crop"] = time.perf_counter()
    if pts.shape[0] < config.min_points:
        raise ScanError(
            f"scan: {pts.shape[0]} of {scan.points_world_m.shape[0]} points lie in the workspace "
            f"(need {config.min_points}); is the scanner looking at the table?"
        )
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    origin = pcd.get_min_bound() - 0.5 * config.voxel_m  # Open3D's own voxel grid origin
    pcd = pcd.voxel_down_sample(config.voxel_m)
    voxel_labels = _voxel_labels(pts, labels, np.asarray(pcd.points), origin, config.voxel_m)
    t["downsample"] = time.perf_counter()
    pcd, kept = pcd.remove_statistical_outlier(config.outlier_neighbours, config.outlier_std_ratio)
    cloud_labels = voxel_labels[np.asarray(kept, dtype=np.int64)].astype(np.int32)
    t["outliers"] = time.perf_counter()
    n = len(pcd.points)
    if n < config.min_points:
        raise ScanError(f"scan: {n} points left after outlier removal (need {config.min_points})")
    flat = _flat_share(pcd, config.normal_radius_m)
    if flat < config.min_flat_share:
        raise ScanError(
            f"scan: only {100 * flat:.0f} % of the points lie on locally flat patches (need "
            f"{100 * config.min_flat_share:.0f} %); this looks like noise, not a surface"
        )
    scanner = scan.pose.camera_position_m
    pcd.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius_m, max_nn=30)
    )
    pcd.orient_normals_towards_camera_location(scanner)
    t["normals"] = time.perf_counter()
    mesh = _mesh(pcd, config)
    t["mesh"] = time.perf_counter()
    if config.smooth_iterations > 0:
        mesh = mesh.filter_smooth_taubin(config.smooth_iterations)
    if len(mesh.triangles) > config.max_triangles:
        mesh = mesh.simplify_quadric_decimation(config.max_triangles)
    mesh.remove_unreferenced_vertices()
    mesh.remove_degenerate_triangles()
    t["decimate"] = time.perf_counter()
    vertices = np.asarray(mesh.vertices, dtype=float).copy()
    triangles: npt.NDArray[np.integer[Any]] = np.asarray(mesh.triangles, dtype=np.int32).copy()
    if triangles.shape[0] == 0:
        raise ScanError(f"scan: {n} points gave no surface ({config.method})")
    triangles = _face_scanner(vertices, triangles, scanner)
    cloud = np.asarray(pcd.points, dtype=float).copy()
    _, nearest = cKDTree(cloud).query(vertices[triangles].mean(axis=1))
    triangle_labels = cloud_labels[nearest]
    t["label"] = time.perf_counter()
    stages = ("crop", "downsample", "outliers", "normals", "mesh", "decimate", "label")
    # "decimate" includes the smoothing.
    timings, previous = {}, t["start"]
    for stage in stages:
        if stage in t:
            timings[stage] = t[stage] - previous
            previous = t[stage]
    timings["total"] = t["label"] - t["start"]
    return Reconstruction(
        vertices,
        triangles,
        triangle_labels,
        scan.label_names,
        cloud,
        cloud_labels,
        np.array(scanner, dtype=float),
        timings,
        config.method,
    )


def _voxel_labels(
    raw: npt.NDArray[np.float64],
    raw_labels: npt.NDArray[np.integer[Any]],
    down: npt.NDArray[np.float64],
    origin: npt.NDArray[np.float64],
    voxel_m: float,
) -> npt.NDArray[np.integer[Any]]:
    """The label of each down-sampled point: that of a scan point in the same voxel (a voxel's
    mean lies inside it, so its key finds it)."""
    shift = np.floor((raw.min(axis=0) - origin) / voxel_m).astype(np.int64)
    raw_ijk = np.floor((raw - origin) / voxel_m).astype(np.int64) - shift
    down_ijk = np.floor((down - origin) / voxel_m).astype(np.int64) - shift
    down_ijk = np.clip(down_ijk, 0, raw_ijk.max(axis=0))

    def key(ijk: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]

    keys, first = np.unique(key(raw_ijk), return_index=True)
    pos = np.clip(np.searchsorted(keys, key(down_ijk)), 0, keys.size - 1)
    return raw_labels[first[pos]]


def _mesh(pcd: o3d.geometry.PointCloud, config: ReconstructionConfig) -> o3d.geometry.TriangleMesh:
    """Poisson (trimmed where the points are sparse) or ball pivoting."""
    if config.method == "poisson":
        mesh, density_vector = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pcd, depth=config.poisson_depth
        )
        density = np.asarray(density_vector)
        if config.density_quantile > 0 and density.size:
            mesh.remove_vertices_by_mask(density < np.quantile(density, config.density_quantile))
        # Poisson closes the surface far beyond the points; nothing outside their box is real.
        box = pcd.get_axis_aligned_bounding_box()
        box = o3d.geometry.AxisAlignedBoundingBox(
            box.min_bound - config.voxel_m, box.max_bound + config.voxel_m
        )
        return mesh.crop(box)
    radii = o3d.utility.DoubleVector([1.5 * config.voxel_m, 3.0 * config.voxel_m])
    return o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pcd, radii)


def _face_scanner(
    vertices: npt.NDArray[np.float64],
    triangles: npt.NDArray[np.integer[Any]],
    scanner: npt.NDArray[np.float64],
) -> npt.NDArray[np.integer[Any]]:
    """Re-winds triangles whose normal faces away from the scanner (the proxy's free side)."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    normal = np.cross(b - a, c - a)
    away = np.einsum("ij,ij->i", normal, scanner - (a + b + c) / 3.0) < 0
    out = triangles.copy()
    out[away] = out[away][:, [0, 2, 1]]
    return out
