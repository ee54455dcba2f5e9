"""A simulated structured-light scanner: a pybullet depth render, a noise model, world points.

A structured-light scanner measures a point only where its camera sees the surface *and* its
projector lights it, so the model renders two depth maps (camera and projector) of the same
pybullet world. On top of the ideal depth it adds what real scanners show: Gaussian noise along
the ray growing with depth (sigma = sigma0 + k z^2), dropouts where the ray grazes the surface,
and the projector's shadows. The robot's own pixels are removed (a robot-body filter).

Rendering uses pybullet's CPU TinyRenderer (no display needed): ~0.14 s for 640 x 480 here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pybullet as p
from scipy.ndimage import maximum_filter

from scene.config import ScannerConfig

_LABEL_MASK = (1 << 24) - 1  # segmentation value = body + ((link + 1) << 24)


@dataclass(frozen=True)
class ScannerPose:
    """Where the scanner is and how it projects (OpenGL camera convention: looks along -z).

    Attributes:
        T_world_camera: (4, 4) the camera frame in the world.
        T_world_projector: (4, 4) the projector frame in the world.
        view: pybullet's camera view matrix (16, column-major); projector_view likewise.
        projection: pybullet's projection matrix (16, column-major).
    """

    T_world_camera: npt.NDArray[np.float64]
    T_world_projector: npt.NDArray[np.float64]
    view: tuple[float, ...]
    projector_view: tuple[float, ...]
    projection: tuple[float, ...]

    @property
    def camera_position_m(self) -> npt.NDArray[np.float64]:
        """(3,) the camera's centre in the world."""
        return self.T_world_camera[:3, 3]


@dataclass(frozen=True)
class Scan:
    """One scan: the measured points in the world frame and what the scanner lost.

    Attributes:
        points_world_m: (N, 3) measured points.
        labels: (N,) index into `label_names` of the object each point lies on.
        label_names: object names (pybullet's segmentation mask names them).
        pose: the scanner's pose when it scanned.
        counts: pixel counts: "pixels", "surface" (hit something), "robot", "grazing",
            "shadowed", "measured".
        scan_s: wall time of the scan.
    """

    points_world_m: npt.NDArray[np.float64]
    labels: npt.NDArray[np.integer[Any]]
    label_names: tuple[str, ...]
    pose: ScannerPose
    counts: dict[str, int]
    scan_s: float

    def __post_init__(self) -> None:
        n = self.points_world_m.shape[0]
        assert self.points_world_m.shape == (n, 3), self.points_world_m.shape
        assert self.labels.shape == (n,), self.labels.shape


def _check(config: ScannerConfig) -> None:
    """Names the first unusable setting."""
    if config.width_px < 8 or config.height_px < 8 or config.shadow_width_px < 8:
        raise ValueError("scanner: width_px, height_px and shadow_width_px must be >= 8")
    if not 1.0 <= config.fov_deg <= 150.0:
        raise ValueError(f"scanner: fov_deg must be in [1, 150], got {config.fov_deg}")
    if not 0.0 < config.near_m < config.far_m:
        raise ValueError(f"scanner: need 0 < near_m < far_m, got {config.near_m}, {config.far_m}")
    if config.noise_sigma0_m < 0 or config.noise_k_per_m < 0:
        raise ValueError("scanner: noise_sigma0_m and noise_k_per_m must be >= 0")
    if not 0.0 <= config.grazing_start_deg < config.grazing_max_deg <= 90.0:
        raise ValueError("scanner: need 0 <= grazing_start_deg < grazing_max_deg <= 90")


def _look_at(
    eye: npt.NDArray[np.float64], target: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """(4, 4) an OpenGL camera frame at `eye` looking at `target`, world z up."""
    forward = target - eye
    norm = float(np.linalg.norm(forward))
    if norm < 1e-9:
        raise ValueError("scanner: the camera sits on the point it looks at")
    forward /= norm
    up = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x = np.cross(forward, up)
    x /= np.linalg.norm(x)
    y = np.cross(x, forward)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, -forward, eye
    return T


def _view_matrix(T_world_camera: npt.NDArray[np.float64]) -> tuple[float, ...]:
    """pybullet's column-major view matrix (world -> camera) of a camera frame."""
    return tuple(np.linalg.inv(T_world_camera).T.reshape(-1).tolist())


def scanner_pose(config: ScannerConfig, anchor_world_m: npt.NDArray[np.float64]) -> ScannerPose:
    """The scanner's pose: the camera at `anchor + camera_offset_m` aiming at
    `anchor + look_at_offset_m`, the projector `baseline_m` beside it aiming at the same point.

    Args:
        config: the scanner section.
        anchor_world_m: (3,) the point the offsets are relative to (the block's centre).

    Returns:
        The pose, with pybullet's view and projection matrices.
    """
    _check(config)
    anchor = np.asarray(anchor_world_m, dtype=float).reshape(3)
    eye = anchor + np.asarray(config.camera_offset_m, dtype=float)
    target = anchor + np.asarray(config.look_at_offset_m, dtype=float)
    T_cam = _look_at(eye, target)
    T_proj = _look_at(eye + config.baseline_m * T_cam[:3, 0], target)
    aspect = config.width_px / config.height_px
    projection = p.computeProjectionMatrixFOV(config.fov_deg, aspect, config.near_m, config.far_m)
    return ScannerPose(T_cam, T_proj, _view_matrix(T_cam), _view_matrix(T_proj), projection)


def _render(
    client: int, view: tuple[float, ...], projection: tuple[float, ...], w: int, h: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.integer[Any]]]:
    """(depth buffer in [0, 1], segmentation) each (h, w), from pybullet's TinyRenderer."""
    _, _, _, depth, seg = p.getCameraImage(
        w,
        h,
        view,
        projection,
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        physicsClientId=client,
    )
    return np.asarray(depth, dtype=float).reshape(h, w), np.asarray(seg).reshape(h, w)


def _eye_depth(buffer: npt.NDArray[np.float64], near: float, far: float) -> npt.NDArray[np.float64]:
    """The OpenGL depth buffer as distance along the optical axis (m)."""
    return far * near / (far - (far - near) * buffer)


def _camera_points(
    z: npt.NDArray[np.float64], projection: tuple[float, ...]
) -> npt.NDArray[np.float64]:
    """(h, w, 3) points in the camera frame from axis depth `z`.

    TinyRenderer samples pixel (row i, column j) at NDC (2 j / w - 1, 1 - 2 (i + 1) / h), not at
    the pixel centre: measured on tilted planes, the centre convention puts them 0.35 mm off.
    """
    h, w = z.shape
    P = np.asarray(projection).reshape(4, 4).T
    u = (2.0 * np.arange(w) / w - 1.0)[None, :]
    v = (1.0 - 2.0 * (np.arange(h) + 1.0) / h)[:, None]
    return np.stack((u * z / P[0, 0], v * z / P[1, 1], -z), axis=-1)


def _grazing_cosine(
    points: npt.NDArray[np.float64], eye: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """(h, w) |cos| of the angle between each pixel's ray and the surface normal there.

    The normal comes from central differences of the ideal depth image; across a depth jump it is
    nearly perpendicular to the ray, so silhouettes drop out as they do on real scanners.
    """
    cos = np.zeros(points.shape[:2])
    dx = points[1:-1, 2:] - points[1:-1, :-2]
    dy = points[2:, 1:-1] - points[:-2, 1:-1]
    n = np.cross(dx, dy)
    ray = points[1:-1, 1:-1] - eye
    num = np.abs(np.einsum("ijk,ijk->ij", n, ray))
    den = np.linalg.norm(n, axis=-1) * np.linalg.norm(ray, axis=-1)
    cos[1:-1, 1:-1] = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    return cos


def _lit(
    points_world: npt.NDArray[np.float64],
    pose: ScannerPose,
    shadow_z: npt.NDArray[np.float64],
    projection: tuple[float, ...],
    tolerance_m: float,
) -> npt.NDArray[np.bool_]:
    """(N,) whether the projector lights each point (shadow mapping on its depth map)."""
    h, w = shadow_z.shape
    T_proj_world = np.linalg.inv(pose.T_world_projector)
    pts = points_world @ T_proj_world[:3, :3].T + T_proj_world[:3, 3]
    z = -pts[:, 2]
    P = np.asarray(projection).reshape(4, 4).T
    safe = np.where(z > 1e-9, z, 1.0)
    # The projector has the camera's field of view and aspect, at its own resolution.
    # The inverse of `_camera_points`' sampling convention.
    u = ((P[0, 0] * pts[:, 0] / safe + 1.0) * 0.5 * w).round().astype(int)
    v = ((1.0 - P[1, 1] * pts[:, 1] / safe) * 0.5 * h - 1.0).round().astype(int)
    inside = (z > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    lit = np.zeros(points_world.shape[0], dtype=bool)
    # The deepest of the 3 x 3 neighbours: a coarse map must not shadow a sloped surface itself.
    deepest = maximum_filter(shadow_z, size=3, mode="nearest")
    lit[inside] = z[inside] <= deepest[v[inside], u[inside]] + tolerance_m
    return lit


def scan_world(
    client: int,
    body_names: dict[int, str],
    robot_body: int,
    config: ScannerConfig,
    anchor_world_m: npt.NDArray[np.float64],
    rng: np.random.Generator | None = None,
) -> Scan:
    """Scans a pybullet world.

    Args:
        client: the pybullet client to render (its state is only read).
        body_names: body id -> object name (labels of the points).
        robot_body: the robot's body id (its pixels are dropped when `exclude_robot`).
        config: the scanner section.
        anchor_world_m: (3,) what the scanner's offsets are relative to (see `scanner_pose`).
        rng: the noise generator; default one seeded with `config.seed`.

    Returns:
        The scan; it may hold no points (a camera looking away), which the reconstruction
        refuses with a clear error.
    """
    t0 = time.perf_counter()
    pose = scanner_pose(config, anchor_world_m)
    rng = rng if rng is not None else np.random.default_rng(config.seed)
    w, h = config.width_px, config.height_px
    buffer, seg = _render(client, pose.view, pose.projection, w, h)
    z = _eye_depth(buffer, config.near_m, config.far_m)
    cam = _camera_points(z, pose.projection)
    world = cam @ pose.T_world_camera[:3, :3].T + pose.T_world_camera[:3, 3]
    eye = pose.camera_position_m
    body = np.where(seg >= 0, seg & _LABEL_MASK, -1)
    surface = (seg >= 0) & (buffer < 1.0) & (z < config.far_m * 0.999)
    robot = surface & (body == robot_body)
    keep = surface & ~robot if config.exclude_robot else surface.copy()
    # Grazing-angle dropouts: the chance of losing a pixel ramps from 0 to 1 over the band.
    angle = np.degrees(np.arccos(np.clip(_grazing_cosine(world, eye), 0.0, 1.0)))
    span = config.grazing_max_deg - config.grazing_start_deg
    chance = np.clip((angle - config.grazing_start_deg) / span, 0.0, 1.0)
    grazing = keep & (rng.random(chance.shape) < chance)
    keep &= ~grazing
    pts = world[keep]
    depth = z[keep]
    labels_raw = body[keep]
    shadowed = 0
    if config.projector_shadows and pts.shape[0]:
        sw = config.shadow_width_px
        sh = max(8, round(sw * h / w))
        sbuf, _ = _render(client, pose.projector_view, pose.projection, sw, sh)
        lit = _lit(
            pts,
            pose,
            _eye_depth(sbuf, config.near_m, config.far_m),
            pose.projection,
            config.shadow_tolerance_m,
        )
        shadowed = int(np.count_nonzero(~lit))
        pts, depth, labels_raw = pts[lit], depth[lit], labels_raw[lit]
    # Depth noise along each pixel's ray: scale the ray by the noisy depth over the true one.
    sigma = config.noise_sigma0_m + config.noise_k_per_m * depth * depth
    noisy = depth + sigma * rng.standard_normal(depth.shape)
    pts = eye + (pts - eye) * (noisy / depth)[:, None]
    ids, inverse = np.unique(labels_raw, return_inverse=True)
    names = tuple(body_names.get(int(b), f"body{int(b)}") for b in ids)
    counts = {
        "pixels": w * h,
        "surface": int(np.count_nonzero(surface)),
        "robot": int(np.count_nonzero(robot)),
        "grazing": int(np.count_nonzero(grazing)),
        "shadowed": shadowed,
        "measured": int(pts.shape[0]),
    }
    labels = inverse.astype(np.int32).reshape(-1)
    return Scan(pts, labels, names, pose, counts, time.perf_counter() - t0)


def noise_scan(
    n_points: int,
    lo_m: npt.NDArray[np.float64],
    hi_m: npt.NDArray[np.float64],
    pose: ScannerPose,
    seed: int = 0,
) -> Scan:
    """A scan of nothing but noise: points uniform in a box (for tests and bad-input checks)."""
    if n_points < 0 or not math.isfinite(float(np.sum(hi_m) - np.sum(lo_m))):
        raise ValueError("noise_scan: need n_points >= 0 and a finite box")
    rng = np.random.default_rng(seed)
    pts = rng.uniform(lo_m, hi_m, size=(n_points, 3))
    counts = {
        "pixels": n_points,
        "surface": n_points,
        "robot": 0,
        "grazing": 0,
        "shadowed": 0,
        "measured": n_points,
    }
    return Scan(pts, np.zeros(n_points, dtype=np.int32), ("noise",), pose, counts, 0.0)
