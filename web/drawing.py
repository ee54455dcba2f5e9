"""The page's 3-D scene: the robot, the world's objects, the gizmo, the handle, the force arrows
and the scan's cloud, drawn where the engine's snapshot says they are (world frame; the page
does no mapping math)."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import viser
from viser.extras import ViserUrdf

from scene.materials import get_material
from scene.robots import load_robot, tool_pose
from scene.world import layout_for, preset_boxes
from teleop.config import Config
from teleop.engine import EngineSnapshot
from teleop.engine.commands import ScanReady

CLOUD_COLOURS = ("height", "material")
VISUALS = ("auto", "light", "full")  # auto: light until the page reports a hardware renderer
GIZMO_SCALE_M = 0.2  # the drag gizmo's arrows (world m): a grabbable size in the framed view
GIZMO_LINE_WIDTH_PX = 5.0
LIGHT_ROBOT_RGB = (0.78, 0.78, 0.82)  # the collision meshes carry no material of their own
# The first view: the workspace's bounding sphere fills this share of the smaller field of view.
FRAME_FILL = 0.8
# Joint changes smaller than this are not drawn (0.1 mm at a metre's reach): a robot at rest
# costs the graphics loop nothing (the URDF's update is most of a frame's CPU time).
DRAW_EPS_RAD = 1e-4
# Handle, arrows and lines that moved less than this (0.1 mm; 0.01 N of force at the arrows'
# 1 cm/N) are not pushed. Every push makes the page render for 250 ms, and on software WebGL
# a frame costs ~100 ms of CPU: a snapshot's last-digit jitter kept a still scene rendering.
DRAW_EPS_M = 1e-4
_NOTHING_SHOWN = np.zeros(0)  # no node value has this shape
CLOUD_POINT_SIZE_M = 0.004
# The light page's cloud: at most this many points. Software WebGL sets up each point as its own
# primitive, and the scan's ~15 k points were most of a light frame's CPU in the GPU process
# (python -m web.page_probe --scene static: ~40-70 ms of ~60-110 ms a frame; without the cloud
# ~30-40 ms).
LIGHT_CLOUD_POINTS = 2000


def is_software_renderer(renderer: str) -> bool:
    """Whether a WebGL renderer string names a CPU rasteriser (SwiftShader, llvmpipe, ...)."""
    text = renderer.lower()
    return any(name in text for name in ("swiftshader", "llvmpipe", "softpipe", "software"))


def visuals_for(requested: str, renderer: str | None) -> str:
    """The visual mode to draw: `requested` unless "auto", where a software renderer (or none
    reported yet) gets "light" and a hardware one "full".

    Raises:
        ValueError: an unknown mode.
    """
    if requested not in VISUALS:
        raise ValueError(f"visuals: {requested!r}; use one of {', '.join(VISUALS)}")
    if requested != "auto":
        return requested
    return "full" if renderer and not is_software_renderer(renderer) else "light"


def frame_view(
    points_world_m: npt.ArrayLike, fov_rad: float, aspect: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """A camera (position, look_at; world m, +z up) that frames `points_world_m`.

    The camera looks at the points' bounding-box centre from the front-right and above
    (azimuth -45 deg from +x, elevation 30 deg), far enough that their bounding sphere fills
    `FRAME_FILL` of the smaller of the vertical and horizontal fields of view.

    Args:
        points_world_m: (N, 3) what must be in view (robot base, block corners, tool).
        fov_rad: the camera's vertical field of view.
        aspect: width / height of the canvas.
    """
    pts = np.asarray(points_world_m, dtype=float).reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.05)
    half_fov = 0.5 * fov_rad
    if aspect < 1.0:  # a tall canvas: the horizontal field is the smaller one
        half_fov = float(np.arctan(np.tan(half_fov) * aspect))
    distance = radius / (FRAME_FILL * np.sin(half_fov))
    azimuth, elevation = np.deg2rad(-45.0), np.deg2rad(30.0)
    direction = np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    )
    return center + distance * direction, center


def cloud_colours(
    points_m: npt.NDArray[np.float64],
    labels: npt.NDArray[np.int_],
    label_materials: list[str],
    by: str,
) -> npt.NDArray[np.uint8]:
    """(N, 3) uint8 colours of the scan points: by height (a viridis ramp) or by material.

    Args:
        points_m: (N, 3) the points.
        labels: (N,) index into `label_materials`.
        label_materials: each label's material name ("" for something without one: grey).
        by: "height" or "material".
    """
    if by not in CLOUD_COLOURS:
        raise ValueError(f"cloud colours: by={by!r}; use one of {CLOUD_COLOURS}")
    if points_m.shape[0] == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    if by == "height":
        from matplotlib import colormaps

        z = points_m[:, 2]
        span = float(z.max() - z.min()) or 1.0
        rgb = colormaps["viridis"]((z - z.min()) / span)[:, :3]
    else:
        table = np.array(
            [get_material(m).color_rgb if m else (0.6, 0.6, 0.6) for m in label_materials]
        )
        rgb = table[labels]
    return (255 * rgb).astype(np.uint8)


def cloud_for_visuals(
    points_m: npt.NDArray[np.floating[Any]], colours: npt.NDArray[np.uint8], visuals: str
) -> tuple[npt.NDArray[np.floating[Any]], npt.NDArray[np.uint8], float]:
    """The cloud to draw (points, colours, point size in m): all of it in full mode; in light
    mode every k-th point, k = ceil(N / LIGHT_CLOUD_POINTS), each sqrt(k) times as wide, so the
    cloud still covers the surface it shows."""
    n = points_m.shape[0]
    if visuals != "light" or n <= LIGHT_CLOUD_POINTS:
        return points_m, colours, CLOUD_POINT_SIZE_M
    k = -(-n // LIGHT_CLOUD_POINTS)
    return points_m[::k], colours[::k], CLOUD_POINT_SIZE_M * float(np.sqrt(k))


class SceneView:
    """The scene nodes of the page and how they are drawn from an `EngineSnapshot`.

    Args:
        server: the viser server.
        config: the session's configuration (robot, scene).
        on_drag: the gizmo's update callback (it only records intent).
        visuals: "light" (collision meshes, no shadows or environment map: for software
            WebGL) or "full" (the visual meshes, shadows).

    Attributes:
        anchor: (3,) the tool's home position, where the gizmo starts (world frame).
        cloud_version: the scan version the page shows (0: none yet, or pushed again next).
        cloud_pushes: clouds pushed to the page.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        config: Config,
        on_drag: Callable[[Any], None],
        visuals: str = "full",
    ):
        if visuals not in ("light", "full"):
            raise ValueError(f"scene view: visuals {visuals!r}; use light or full")
        self.server = server
        self.visuals = visuals
        self.robot_switches = 0  # times the robot was drawn again for a new visual mode
        self.robot_updates = 0  # frames that moved the robot's links
        self.scene_pushes = 0  # handle, arrow and line updates sent to the page
        self.hidden_segments = 0  # times an arrow or line was hidden for having no length
        self._pushed: dict[str, npt.NDArray[np.float64]] = {}  # what each node last showed
        self._on_drag = on_drag
        self._urdf: ViserUrdf | None = None
        self._cloud_node: Any = None
        self.object_nodes: dict[str, Any] = {}
        self.cloud_pushes = 0
        self.cloud_points_drawn = 0  # points of the last cloud pushed
        self.build(config)

    def build(self, config: Config) -> None:
        """Draws the robot at home, the table, the preset's objects, the gizmo and the arrows
        (again after a robot or preset change)."""
        self.material_set = config.scene.material_set
        self._pushed = {}  # new nodes: the next draw pushes everything
        robot = load_robot(config.robot)
        self.robot = robot
        self.anchor = tool_pose(robot, robot.home_q_rad).translation.copy()
        scene = self.server.scene
        self._draw_robot(robot.home_q_rad, self.visuals)
        layout = layout_for(robot, config.scene)
        tx, ty, tz = layout.table_half_extents_m
        scene.add_box(
            "/world/table",
            color=(150, 115, 80),
            dimensions=(2 * tx, 2 * ty, 2 * tz),
            position=layout.table_center_m,
        )
        for handle in self.object_nodes.values():
            handle.remove()
        self.object_nodes = {}
        self.cloud_version = 0  # a new scene: the next scan is pushed whatever its version
        for spec in preset_boxes(layout, config.scene):
            self.add_object(
                spec.name,
                spec.center_m,
                spec.half_extents_m,
                spec.material,
                spec.shape,
                spec.orientation_xyzw,
            )
        # The block's corners, the robot's base and the tool: what the first view frames.
        corners = [
            np.asarray(spec.center_m) + np.asarray(spec.half_extents_m) * np.array(sign)
            for spec in preset_boxes(layout, config.scene)
            for sign in ((-1, -1, -1), (1, 1, 1))
        ]
        self.workspace_world_m = np.array([np.zeros(3), self.anchor, *corners])
        self.target = scene.add_transform_controls(
            "/target",
            scale=GIZMO_SCALE_M,
            line_width=GIZMO_LINE_WIDTH_PX,
            disable_rotations=True,
            depth_test=False,  # drawn over the robot: the tool's own links never hide it
            position=self.anchor,
        )
        self.target.on_update(self._on_drag)
        self.handle = scene.add_icosphere(
            "/handle", radius=0.012, color=(60, 140, 255), position=self.anchor
        )
        # After a fault: where to bring the master back to (hidden otherwise).
        self.fault_ghost = scene.add_icosphere(
            "/fault_pose", radius=0.02, color=(255, 150, 0), opacity=0.5, visible=False
        )
        self.contact_arrow = scene.add_arrows(
            "/contact_force",
            np.zeros((1, 2, 3)),
            (230, 60, 40),
            shaft_radius=0.004,
            head_radius=0.01,
            head_length=0.02,
        )
        self.offset_line = scene.add_line_segments(
            "/handle_offset", np.zeros((1, 2, 3)), (60, 140, 255), thickness=0.002
        )
        self.normal_arrow = scene.add_arrows(
            "/predicted_normal",
            np.zeros((1, 2, 3)),
            (40, 170, 60),
            shaft_radius=0.003,
            head_radius=0.008,
            head_length=0.015,
        )
        self.feedback_arrow = scene.add_arrows(
            "/feedback_force",
            np.zeros((1, 2, 3)),
            (60, 140, 255),
            shaft_radius=0.004,
            head_radius=0.01,
            head_length=0.02,
        )

    def remove_robot(self) -> None:
        """Takes the robot's meshes off the page; `draw` leaves it off until a visual mode is
        set again (`web.page_probe` measures the scene without it)."""
        if self._urdf is not None:
            with warnings.catch_warnings():
                # ViserUrdf removes each link after its parent already took it along.
                warnings.simplefilter("ignore", UserWarning)
                self._urdf.remove()
            self._urdf = None

    def _draw_robot(self, q_rad: npt.NDArray[np.float64], visuals: str) -> None:
        """The robot's meshes for a visual mode (and the lights that go with it)."""
        self.remove_robot()
        scene = self.server.scene
        if visuals == "light":
            # The collision meshes: 3.4 k triangles for the Panda against 128 k visual ones.
            self._urdf = ViserUrdf(
                self.server,
                self.robot.urdf_path,
                root_node_name="/robot",
                load_meshes=False,
                load_collision_meshes=True,
                collision_mesh_color_override=LIGHT_ROBOT_RGB,
            )
            scene.configure_default_lights(enabled=True, cast_shadow=False)
            scene.configure_environment_map(None)
        else:
            self._urdf = ViserUrdf(self.server, self.robot.urdf_path, root_node_name="/robot")
            scene.configure_default_lights(enabled=True, cast_shadow=True)
            scene.configure_environment_map()
        self._urdf.update_cfg(q_rad)
        self._pushed["robot"] = np.array(q_rad, dtype=float)

    def set_visuals(self, visuals: str, q_rad: npt.NDArray[np.float64]) -> bool:
        """Draws the robot in `visuals` ("light" or "full"); returns whether it changed."""
        if visuals not in ("light", "full"):
            raise ValueError(f"scene view: visuals {visuals!r}; use light or full")
        if visuals == self.visuals:
            return False
        self._draw_robot(q_rad, visuals)
        self.robot_switches += 1
        self.cloud_version = 0  # the cloud is pushed again, at the new mode's density
        self.visuals = visuals  # last: a reader that sees the mode sees the meshes drawn
        return True

    def add_object(
        self,
        name: str,
        center: Any,
        half: Any,
        material_name: str,
        shape: str = "box",
        xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
    ) -> None:
        """Draws a scene object (a preset's, or an obstacle the engine reports)."""
        material = get_material(material_name, self.material_set)
        r, g, b = (int(255 * c) for c in material.color_rgb)
        color = (r, g, b)
        wxyz = (xyzw[3], xyzw[0], xyzw[1], xyzw[2])
        if shape == "cylinder":
            import trimesh

            mesh = trimesh.creation.cylinder(radius=half[0], height=2 * half[2], sections=64)
            self.object_nodes[name] = self.server.scene.add_mesh_simple(
                f"/world/{name}",
                np.asarray(mesh.vertices, dtype=np.float32),
                np.asarray(mesh.faces, dtype=np.uint32),
                color=color,
                wxyz=wxyz,
                position=tuple(center),
            )
            return
        self.object_nodes[name] = self.server.scene.add_box(
            f"/world/{name}",
            color=color,
            dimensions=tuple(2 * h for h in half),
            wxyz=wxyz,
            position=tuple(center),
        )

    def show_scan(self, scan: ScanReady, show_cloud: bool, colour_by: str) -> str:
        """Draws a scan's objects and pushes its cloud (or removes it when hidden).

        Returns:
            A line for the status line when the cloud could not be shown, else "".
        """
        for name, center, half, material in scan.objects:
            if name == "table":
                continue
            node = self.object_nodes.get(name)
            if node is None:
                self.add_object(name, center, half, material)  # an obstacle appeared
            else:
                node.position = tuple(center)  # it may have moved
        if not show_cloud:
            if self._cloud_node is not None:
                self._cloud_node.remove()
                self._cloud_node = None
            return ""
        from teleop.engine.scan_worker import load_cloud

        try:
            points, labels = load_cloud(scan.path)
        except (OSError, ValueError, KeyError) as err:  # the folder went with a stopped engine
            return f"cannot show scan {scan.version}: {err}"
        materials = scan.materials
        label_materials = [materials.get(name, "") for name in scan.label_names]
        colours = cloud_colours(points, labels, label_materials, colour_by)
        points, colours, size_m = cloud_for_visuals(points, colours, self.visuals)
        self._cloud_node = self.server.scene.add_point_cloud(
            "/scan/cloud", points, colours, point_size=size_m, point_shape="rounded"
        )
        self.cloud_points_drawn = int(points.shape[0])
        self.cloud_pushes += 1
        return ""

    def draw(self, snap: EngineSnapshot) -> None:
        """The scene nodes where the engine says things are (world frame: no mapping here)."""
        q = snap.joints_rad
        urdf = self._urdf
        if urdf is not None and snap.nq == self.robot.nq and self._moved("robot", q, DRAW_EPS_RAD):
            urdf.update_cfg(q)
            self.robot_updates += 1
        handle_world = np.asarray(snap.handle_world_m, dtype=float)
        if self._pushes("handle", handle_world):
            self.handle.position = tuple(handle_world)
        point, force = snap.contact_point_world_m, snap.contact_force_world_n
        # Out of contact the arrow has no length: hidden (where it sits is not drawn).
        tip = point + 0.01 * force if snap.in_contact else point
        self._segment(self.contact_arrow, "contact", np.array([[point, tip]]))
        feedback = snap.feedback_force_n
        arrow = np.array([[handle_world, handle_world + 0.01 * feedback]])
        self._segment(self.feedback_arrow, "feedback", arrow)
        # The assist's predicted normal (into the surface), 5 cm long, from the tool's centre.
        tool = snap.tool_world_m
        self._segment(
            self.normal_arrow, "normal", np.array([[tool, tool + 0.05 * snap.predicted_normal]])
        )
        # The offset between the operator's target and the handle it pulls: contact pushes the
        # handle off the target (with a device master), and this line shows by how much.
        offset = np.array([[snap.master_target_world_m, handle_world]])
        self._segment(self.offset_line, "offset", offset)
        if snap.faulted:
            self.fault_ghost.position = tuple(snap.fault_pose_world_m)
        if self.fault_ghost.visible != snap.faulted:
            self.fault_ghost.visible = snap.faulted

    def _moved(self, key: str, value: npt.NDArray[np.float64], eps: float) -> bool:
        """Whether a node's new value differs from what the page shows by more than `eps`
        (then it is taken as shown: the caller pushes it). The robot's joints and the
        handle, arrows and lines share this one rule, each with its own tolerance."""
        last = self._pushed.get(key, _NOTHING_SHOWN)
        # nan compares as moved (<= is False): a nan is pushed, not hidden as unchanged
        if last.shape == value.shape and np.abs(value - last).max() <= eps:
            return False
        self._pushed[key] = np.array(value, dtype=float)
        return True

    def _segment(self, node: Any, key: str, segments: npt.NDArray[np.float64]) -> None:
        """An arrow's or line's (1, 2, 3) points, pushed when they moved; hidden while shorter
        than DRAW_EPS_M: a zero-length arrow still cost the page its draw calls (each ~0.5-1 ms
        of a frame's CPU on software WebGL, python -m web.page_probe)."""
        length = float(np.linalg.norm(segments[:, 1] - segments[:, 0], axis=-1).max())
        # Shown past twice the tolerance, hidden under it: a length jittering at the threshold
        # does not toggle it every frame. nan: not >, hidden.
        visible = length > (DRAW_EPS_M if node.visible else 2 * DRAW_EPS_M)
        if visible and self._pushes(key, segments):
            node.points = segments
        if node.visible != visible:
            node.visible = visible
            self.scene_pushes += 1
            self.hidden_segments += not visible

    def _pushes(self, key: str, value: npt.NDArray[np.float64]) -> bool:
        """`_moved` at `DRAW_EPS_M` for a handle, arrow or line, counted in `scene_pushes`."""
        moved = self._moved(key, value, DRAW_EPS_M)
        self.scene_pushes += moved
        return moved
