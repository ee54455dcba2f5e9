"""The page's first view and visual mode, without a browser (issue 20 items 2 and 4)."""

from __future__ import annotations

import numpy as np
import pytest

from web.browser import project
from web.drawing import FRAME_FILL, frame_view, is_software_renderer, visuals_for
from web.panels import renderer_probe_html

SWIFTSHADER = "ANGLE (Google, Vulkan 1.3.0 (SwiftShader Device (Subzero)), SwiftShader driver)"
NVIDIA = "ANGLE (NVIDIA, NVIDIA GeForce RTX 3060 Direct3D11 vs_5_0 ps_5_0, D3D11)"


def test_software_renderers_are_recognised() -> None:
    assert is_software_renderer(SWIFTSHADER)
    assert is_software_renderer("llvmpipe (LLVM 15.0.6, 256 bits)")
    assert not is_software_renderer(NVIDIA)
    assert not is_software_renderer("Apple M1")


def test_auto_is_light_until_a_hardware_renderer_reports() -> None:
    assert visuals_for("auto", None) == "light"
    assert visuals_for("auto", SWIFTSHADER) == "light"
    assert visuals_for("auto", NVIDIA) == "full"
    assert visuals_for("full", SWIFTSHADER) == "full"  # asked for: kept
    assert visuals_for("light", NVIDIA) == "light"
    with pytest.raises(ValueError, match="'fancy'"):
        visuals_for("fancy", None)


def test_frame_view_by_hand() -> None:
    """Two points 0.4 m apart: centre (0.2, 0, 0), radius 0.2 m; a 60 deg field of view fits
    it at 0.2 / (0.8 sin 30 deg) = 0.5 m, from azimuth -45 deg and elevation 30 deg."""
    position, look_at = frame_view([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0]], np.deg2rad(60.0), 1.6)
    np.testing.assert_allclose(look_at, [0.2, 0.0, 0.0])
    c30, s45 = np.cos(np.deg2rad(30.0)), np.sin(np.deg2rad(45.0))
    expected = np.array([0.2, 0.0, 0.0]) + 0.5 * np.array([c30 * s45, -c30 * s45, 0.5])
    np.testing.assert_allclose(position, expected, atol=1e-12)
    assert FRAME_FILL == 0.8  # the hand value above assumes it


@pytest.mark.parametrize("aspect", [0.5, 1.0, 1.78])
def test_the_framed_view_shows_every_workspace_point_large(aspect: float) -> None:
    """Projected by the browser tests' own pinhole model: every point lands inside the canvas,
    and the points span at least a third of its smaller side (not a sixth of the view)."""
    rng = np.random.default_rng(1)
    points = rng.uniform([-0.2, -0.3, 0.0], [0.8, 0.3, 0.6], size=(12, 3))
    fov = np.deg2rad(50.0)
    position, look_at = frame_view(points, fov, aspect)
    height = 600.0
    width = aspect * height
    pixels = np.array([project(p, position, look_at, fov, width, height) for p in points])
    assert np.all(pixels >= 0) and np.all(pixels[:, 0] <= width) and np.all(pixels[:, 1] <= height)
    span = pixels.max(axis=0) - pixels.min(axis=0)
    assert max(span[0] / width, span[1] / height) > 1 / 3


def test_the_probe_lowers_the_pixel_ratio_only_where_the_page_is_light() -> None:
    assert "q.set('fixedDpr','0.5')" in renderer_probe_html("light")
    assert "if((true)" in renderer_probe_html("light")
    assert "if((false)" in renderer_probe_html("full")
    assert "swiftshader" in renderer_probe_html("auto")


def test_a_still_scene_pushes_nothing_to_the_page() -> None:
    """A snapshot that only jitters in its last digits sends no node updates (each would make
    the page render for 250 ms); a visible move sends them. Ablation: with no tolerance the
    jitter is pushed every frame."""
    import contextlib
    import sys
    from dataclasses import replace

    import viser

    from teleop.config import Config
    from teleop.engine import EngineSnapshot
    from web import drawing
    from web.browser import free_port
    from web.drawing import SceneView

    with contextlib.redirect_stdout(sys.stderr):
        server = viser.ViserServer(host="127.0.0.1", port=free_port())
    try:
        view = SceneView(server, Config(), lambda event: None, "light")
        rng = np.random.default_rng(0)
        at = np.array([0.4, 0.0, 0.3])

        def snap(offset_m: float) -> EngineSnapshot:
            jitter = 1e-9 * rng.standard_normal(3)
            where = at + offset_m + jitter
            return replace(
                EngineSnapshot(),
                handle_world_m=where,
                tool_world_m=where,
                master_target_world_m=where + np.array([0.01, 0.0, 0.0]),
                feedback_force_n=np.array([1.0, 0.0, 0.0]) + 1e-6 * rng.standard_normal(3),
                predicted_normal=np.array([0.0, 0.0, -1.0]),
            )

        view.draw(snap(0.0))
        first = view.scene_pushes
        for _ in range(20):
            view.draw(snap(0.0))
        assert first > 0 and view.scene_pushes == first
        view.draw(snap(0.01))  # 1 cm: handle, feedback, normal and offset move
        assert view.scene_pushes == first + 4
        original, drawing.DRAW_EPS_M = drawing.DRAW_EPS_M, 0.0
        try:
            view.draw(snap(0.01))
            assert view.scene_pushes >= first + 8
        finally:
            drawing.DRAW_EPS_M = original
    finally:
        with contextlib.redirect_stdout(sys.stderr):
            server.stop()


def test_arrows_without_length_are_hidden_and_come_back() -> None:
    """Out of contact, with no feedback and the handle on its target, the contact, feedback
    and normal arrows and the offset line are hidden (each still cost the page draw calls);
    contact shows its arrow again, and a force jittering at the threshold does not toggle it."""
    import contextlib
    import sys
    from dataclasses import replace

    import viser

    from teleop.config import Config
    from teleop.engine import EngineSnapshot
    from web.browser import free_port
    from web.drawing import DRAW_EPS_M, SceneView

    with contextlib.redirect_stdout(sys.stderr):
        server = viser.ViserServer(host="127.0.0.1", port=free_port())
    try:
        view = SceneView(server, Config(), lambda event: None, "light")
        at = np.array([0.4, 0.0, 0.3])
        still = replace(
            EngineSnapshot(), handle_world_m=at, tool_world_m=at, master_target_world_m=at
        )
        view.draw(still)
        arrows = (view.contact_arrow, view.feedback_arrow, view.normal_arrow, view.offset_line)
        assert [a.visible for a in arrows] == [False] * 4
        assert view.hidden_segments == 4
        force = np.array([0.0, 0.0, 2.0])  # 2 N: a 2 cm arrow
        touching = replace(
            still, in_contact=True, contact_point_world_m=at, contact_force_world_n=force
        )
        view.draw(touching)
        assert view.contact_arrow.visible
        np.testing.assert_allclose(view.contact_arrow.points, [[at, at + 0.01 * force]])
        # a feedback arrow whose length jitters about DRAW_EPS_M (0.8 and 1.2 of it) stays
        # hidden: no push a frame (it shows past twice the tolerance)
        before = view.scene_pushes
        for k in range(10):
            length = DRAW_EPS_M * (1.0 + 0.2 * (-1) ** k)
            view.draw(replace(touching, feedback_force_n=np.array([100 * length, 0.0, 0.0])))
            assert not view.feedback_arrow.visible
        assert view.scene_pushes == before
        view.draw(replace(touching, feedback_force_n=np.array([100 * 2.4 * DRAW_EPS_M, 0, 0])))
        assert view.feedback_arrow.visible
    finally:
        with contextlib.redirect_stdout(sys.stderr):
            server.stop()


def test_the_light_cloud_is_every_kth_point_each_sqrt_k_wider_by_hand() -> None:
    from web.drawing import CLOUD_POINT_SIZE_M, LIGHT_CLOUD_POINTS, cloud_for_visuals

    points = np.arange(15_000 * 3, dtype=float).reshape(-1, 3)
    colours = np.zeros((15_000, 3), dtype=np.uint8)
    # 15,000 points over 2,000: k = ceil(7.5) = 8, so 1,875 points, each sqrt(8) = 2.83x wide.
    light, _, size = cloud_for_visuals(points, colours, "light")
    assert LIGHT_CLOUD_POINTS == 2000 and light.shape == (1875, 3)
    np.testing.assert_array_equal(light[1], points[8])
    assert size == pytest.approx(CLOUD_POINT_SIZE_M * 2.8284271247)
    full, _, size = cloud_for_visuals(points, colours, "full")
    assert full is points and size == CLOUD_POINT_SIZE_M
    few, _, _ = cloud_for_visuals(points[:1500], colours[:1500], "light")
    assert few.shape == (1500, 3)  # already under the cap: all of it


def test_a_visual_mode_switch_asks_for_the_cloud_again() -> None:
    """The cloud's density follows the mode, so a switch marks it unshown (the app's next pass
    pushes it at the new density); no switch, no push."""
    import contextlib
    import sys

    import viser

    from teleop.config import Config
    from web.browser import free_port
    from web.drawing import SceneView

    with contextlib.redirect_stdout(sys.stderr):
        server = viser.ViserServer(host="127.0.0.1", port=free_port())
    try:
        view = SceneView(server, Config(), lambda event: None, "light")
        q = np.array(view.robot.home_q_rad, dtype=float)
        view.cloud_version = 3  # the page shows scan 3
        assert not view.set_visuals("light", q) and view.cloud_version == 3
        assert view.set_visuals("full", q) and view.cloud_version == 0
        # Without the robot a snapshot moves nothing of it; a mode switch draws it again.
        from dataclasses import replace

        from teleop.engine import EngineSnapshot

        view.remove_robot()
        view.remove_robot()  # twice is harmless
        q_all = np.zeros_like(EngineSnapshot().q_rad)
        q_all[: q.shape[0]] = q + 0.1
        moved = replace(EngineSnapshot(), nq=q.shape[0], q_rad=q_all)
        before = view.robot_updates
        view.draw(moved)
        assert view.robot_updates == before
        assert view.set_visuals("light", q)
        view.draw(moved)
        assert view.robot_updates == before + 1
    finally:
        with contextlib.redirect_stdout(sys.stderr):
            server.stop()
