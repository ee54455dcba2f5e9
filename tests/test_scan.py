"""The scanner, the reconstruction, the surface index and the proxy, on real pybullet worlds."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scene.config import ReconstructionConfig, ScannerConfig, SceneConfig
from scene.errors import ScanError
from scene.reconstruction import reconstruct
from scene.robots import RobotModel
from scene.scanner import noise_scan, scan_world, scanner_pose
from scene.scanning import (
    scan_scene,
    surface_error,
    surface_from_reconstruction,
    surface_from_world,
    workspace_box,
)
from scene.surface import ProxyState, SurfaceIndex, box_mesh, proxy_step
from scene.world import PhysicsWorld

R = 0.025  # the tool sphere's radius


@pytest.fixture(scope="module")
def world(panda: RobotModel):
    with PhysicsWorld(panda, SceneConfig()) as w:
        yield w


def _scan(world: PhysicsWorld, config: ScannerConfig):
    return scan_world(
        world.client,
        world.body_names,
        world.robot_body,
        config,
        np.asarray(world.layout.block_center_m),
    )


def _top_points(world: PhysicsWorld, scan) -> np.ndarray:
    """Points labelled "block" within 2 mm of its top face."""
    names = np.array(scan.label_names)[scan.labels]
    pts = scan.points_world_m[names == "block"]
    return pts[np.abs(pts[:, 2] - world.layout.block_top_z_m) < 0.002]


def test_a_noise_free_scan_puts_the_block_top_where_it_is(world: PhysicsWorld) -> None:
    clean = ScannerConfig(noise_sigma0_m=0.0, noise_k_per_m=0.0)
    top = _top_points(world, _scan(world, clean))
    assert top.shape[0] > 5000
    err = np.abs(top[:, 2] - world.layout.block_top_z_m)
    # Exact but for the depth buffer's float32 steps (~0.1 mm at the far edge of the block).
    assert np.median(err) < 1e-6 and err.max() < 2e-4
    # Every top point lies on the block's footprint (within a pixel's footprint, ~1.5 mm).
    cx, cy, _ = world.layout.block_center_m
    hx, hy, _ = world.layout.block_half_extents_m
    assert np.all(np.abs(top[:, 0] - cx) <= hx + 0.0015)
    assert np.all(np.abs(top[:, 1] - cy) <= hy + 0.0015)


def test_the_noisy_scan_sees_the_block_within_its_noise_bound(world: PhysicsWorld) -> None:
    config = ScannerConfig()
    scan = _scan(world, config)
    top = _top_points(world, scan)
    eye = scan.pose.camera_position_m
    depth = np.linalg.norm(eye - top.mean(axis=0))  # ~ the optical depth at the block
    sigma = config.noise_sigma0_m + config.noise_k_per_m * depth**2
    err = top[:, 2] - world.layout.block_top_z_m
    # Unbiased: the mean error is within 4 standard errors; the spread is the model's sigma
    # projected on z (the rays meet the top at ~40-55 degrees) within a factor.
    assert abs(err.mean()) < 4 * sigma / np.sqrt(err.size)
    assert 0.4 * sigma < err.std() < 1.1 * sigma
    # The robot's pixels are filtered out and the projector's shadows cost some points.
    assert scan.counts["robot"] > 0 and "panda" not in scan.label_names
    assert scan.counts["shadowed"] > 0 and scan.counts["grazing"] > 0


def test_a_scan_repeats_for_its_seed(world: PhysicsWorld) -> None:
    a, b = _scan(world, ScannerConfig(seed=3)), _scan(world, ScannerConfig(seed=3))
    np.testing.assert_array_equal(a.points_world_m, b.points_world_m)
    c = _scan(world, ScannerConfig(seed=4))
    assert not np.array_equal(a.points_world_m, c.points_world_m)


@pytest.mark.slow
@pytest.mark.parametrize("method, chamfer_mm", [("ball_pivoting", 1.0), ("poisson", 1.5)])
def test_the_reconstruction_is_close_to_the_true_geometry(
    world: PhysicsWorld, method: str, chamfer_mm: float
) -> None:
    scene = replace(SceneConfig(), reconstruction=ReconstructionConfig(method=method))
    _, rec = scan_scene(world, scene)
    truth = surface_from_world(world)
    lo, hi = workspace_box(world, 0.0)
    seen = _scan(world, ScannerConfig(noise_sigma0_m=0.0, noise_k_per_m=0.0)).points_world_m
    seen = seen[np.all((seen >= lo) & (seen <= hi), axis=1)]
    err = surface_error(rec, truth, seen)
    assert err.chamfer_m < chamfer_mm * 1e-3, err
    assert rec.triangles.shape[0] <= scene.reconstruction.max_triangles
    # Labels: the triangles over the block's centre are the block's.
    index = surface_from_reconstruction(rec)
    cx, cy, _ = world.layout.block_center_m
    c, n, body = index.closest(np.array([cx, cy, world.layout.block_top_z_m + 0.01]))
    assert body == "block"
    assert abs(c[2] - world.layout.block_top_z_m) < 1e-3
    assert n[2] > 0.98  # faces wind toward the scanner: up on the top face


def test_a_camera_looking_away_gives_a_clear_error(world: PhysicsWorld) -> None:
    away = replace(SceneConfig(), scanner=ScannerConfig(look_at_offset_m=(0.0, 0.0, 5.0)))
    with pytest.raises(ScanError, match=r"points lie in the workspace .*looking at the table"):
        scan_scene(world, away)


def test_a_scan_of_noise_is_refused(world: PhysicsWorld) -> None:
    lo, hi = workspace_box(world, 0.0)
    pose = scanner_pose(ScannerConfig(), np.asarray(world.layout.block_center_m))
    scan = noise_scan(20000, lo, hi, pose)
    with pytest.raises(ScanError, match="looks like noise"):
        reconstruct(scan, ReconstructionConfig(), lo, hi)


def test_an_empty_scan_is_refused(world: PhysicsWorld) -> None:
    lo, hi = workspace_box(world, 0.0)
    pose = scanner_pose(ScannerConfig(), np.asarray(world.layout.block_center_m))
    with pytest.raises(ScanError, match="0 of 0 points"):
        reconstruct(noise_scan(0, lo, hi, pose), ReconstructionConfig(), lo, hi)


def test_bad_reconstruction_settings_are_named() -> None:
    with pytest.raises(ValueError, match="method='marching'"):
        from scene.reconstruction import check_config

        check_config(ReconstructionConfig(method="marching"))


# --- the proxy ---------------------------------------------------------------------------


def _sheet(z: float = 0.0, half: float = 1.0) -> SurfaceIndex:
    """A one-sided square sheet at height z, its normal up."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return SurfaceIndex(v, np.array([[0, 1, 2], [0, 2, 3]]), np.zeros(2, int), ("sheet",))


def test_the_proxy_depth_over_a_plane_is_radius_minus_height() -> None:
    # Hand computation: a sphere of r = 25 mm whose centre is 20 mm above a plane overlaps it
    # by 5 mm; the contact point is under the centre, the normal is +z.
    state, rec = proxy_step(_sheet(), ProxyState(), np.array([0.1, 0.2, 0.02]), R)
    assert rec.in_contact
    assert rec.penetration_m == pytest.approx(0.005, abs=1e-7)
    np.testing.assert_allclose(rec.point_world_m, [0.1, 0.2, 0.0], atol=1e-6)
    # The index works in float32: points to ~1e-7 m, so the normal to ~1e-5.
    np.testing.assert_allclose(rec.normal_world, [0.0, 0.0, 1.0], atol=2e-5)
    np.testing.assert_allclose(state.proxy_m, [0.1, 0.2, R], atol=1e-6)
    _, free = proxy_step(_sheet(), ProxyState(), np.array([0.1, 0.2, 0.03]), R)
    assert not free.in_contact


def test_the_proxy_does_not_pop_through_a_thin_sheet() -> None:
    index, state = _sheet(), ProxyState()
    depths = []
    for z in np.arange(0.05, -0.04, -0.002):  # the goal goes right through the sheet
        state, rec = proxy_step(index, state, np.array([0.0, 0.0, z]), R)
        if rec.in_contact:
            assert rec.normal_world[2] == pytest.approx(1.0)
            depths.append(rec.penetration_m)
    assert depths[-1] == pytest.approx(R + 0.038, abs=1e-3)
    assert np.all(np.diff(depths) > 0)


def test_the_proxy_does_not_pop_through_a_thin_closed_box() -> None:
    # A 4 mm slab: past its mid-plane the closest face is the bottom (normal down); the proxy
    # remembers the top face it came in through.
    v, t, labels, names = box_mesh([("slab", (0.0, 0.0, 0.0), (0.1, 0.1, 0.002))])
    index, state = SurfaceIndex(v, t, labels, names), ProxyState()
    for z in np.arange(0.04, -0.03, -0.002):
        state, rec = proxy_step(index, state, np.array([0.01, 0.0, z]), R)
        if rec.in_contact:
            assert rec.normal_world[2] > 0.99, z
    # Without the memory (a fresh proxy) the same goal is pushed out of the bottom.
    _, fresh = proxy_step(index, ProxyState(), np.array([0.01, 0.0, -0.0015]), R)
    assert fresh.normal_world[2] < -0.99


def test_the_proxy_does_not_fall_through_a_gap() -> None:
    # Two sheets with a 20 mm gap between them (narrower than the 50 mm sphere): the goal goes
    # down through the middle of the gap; the sphere stays on top, pushed up by the rims.
    a = np.array([[-1.0, -1, 0], [-0.01, -1, 0], [-0.01, 1, 0], [-1.0, 1, 0]])
    b = a * [-1, 1, 1]
    v = np.vstack([a, b])
    t = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])
    index, state = SurfaceIndex(v, t, np.zeros(4, int), ("gapped",)), ProxyState()
    previous = 0.0
    for z in np.arange(0.04, -0.05, -0.002):
        state, rec = proxy_step(index, state, np.array([0.0, 0.0, z]), R)
        if z < 0.02:
            assert rec.in_contact, z
            assert rec.normal_world[2] > 0.0, z
            assert rec.penetration_m >= previous - 1e-9
            previous = rec.penetration_m


def test_the_distance_bound_skips_queries_only_far_from_the_surface() -> None:
    index, state = _sheet(), ProxyState()
    for z in np.linspace(0.5, 0.0, 501):  # 1 mm a tick from 0.5 m down to the sheet
        state, rec = proxy_step(index, state, np.array([0.0, 0.0, z]), R)
        assert rec.in_contact == (z < R)
    assert state.skipped > 300 and state.queries + state.skipped == 501


def test_the_primitives_proxy_agrees_with_pybullet_on_the_block(world: PhysicsWorld) -> None:
    index = surface_from_world(world)
    cx, cy, _ = world.layout.block_center_m
    top = world.layout.block_top_z_m
    _, rec = proxy_step(index, ProxyState(), np.array([cx + 0.02, cy - 0.03, top + 0.02]), R)
    assert rec.body == "block"
    assert rec.penetration_m == pytest.approx(0.005, abs=1e-6)
    # Over the block's edge the normal tilts toward the centre of the sphere (sphere vs edge).
    hx = world.layout.block_half_extents_m[0]
    goal = np.array([cx + hx + 0.01, cy, top + 0.01])
    _, edge = proxy_step(index, ProxyState(), goal, R)
    np.testing.assert_allclose(edge.normal_world, np.array([1.0, 0.0, 1.0]) / np.sqrt(2), atol=1e-5)
    assert edge.penetration_m == pytest.approx(R - np.sqrt(2) * 0.01, abs=1e-6)


def test_a_bad_mesh_is_refused_with_its_reason() -> None:
    with pytest.raises(ValueError, match="no triangles"):
        SurfaceIndex(np.zeros((3, 3)), np.zeros((0, 3), int), np.zeros(0, int), ("x",))
    with pytest.raises(ValueError, match="out of range"):
        SurfaceIndex(np.zeros((3, 3)), np.array([[0, 1, 5]]), np.zeros(1, int), ("x",))
    with pytest.raises(ValueError, match="labels for"):
        SurfaceIndex(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros(2, int), ("x",))
