"""The browser teleop session: a viser page in front of the haptic engine process.

Threads and processes: the engine runs `Session.step` at 1 kHz in its own process
(`teleop.engine`); this process runs viser and one graphics loop (30-60 Hz) that reads the
engine's latest snapshot and updates the page. viser callbacks only record intent (the latest
drag target, a GUI command in a queue); the loop forwards it to the engine, so no callback ever
touches physics.
"""

from __future__ import annotations

import contextlib
import queue
import secrets
import sys
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot
from viser.extras import ViserUrdf

from haptics.config import CONTACT_MODEL_CHOICES
from scene.config import CONTACT_SURFACES, RobotConfig
from scene.materials import MATERIAL_NAMES, get_material
from scene.robots import ROBOT_NAMES, load_robot, tool_pose
from scene.world import PRESETS, layout_for, preset_boxes
from teleop.config import FORCE_LAWS, Config
from teleop.engine import (
    Engine,
    EngineConfig,
    EngineSnapshot,
    MasterTarget,
    Record,
    Reset,
    Scan,
    SendEvent,
    Set,
    Target,
)
from teleop.engine.commands import ScanReady
from teleop.events import AddObstacle, Clutch, SetFriction, SetMaterial
from teleop.master.filters import MOTION_FILTERS

GRAPHICS_HZ = 40.0
TARGET_HZ = 20.0  # drags reach the engine at most this often (viser throttles to ~20 Hz too)
PLOT_SECONDS = 5.0
PLOT_HZ = 10.0
LOOPBACK = ("127.0.0.1", "localhost", "::1")
CLOUD_COLOURS = ("height", "material")
OBSTACLE_SIZE_M = (0.04, 0.04, 0.04)


def cloud_colours(
    points_m: np.ndarray, labels: np.ndarray, label_materials: list[str], by: str
) -> np.ndarray:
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


@dataclass(frozen=True)
class Playable:
    """What the page can play: a master path over time, events, a name and a duration."""

    name: str
    master_path: Any  # has target_m(t_s)
    events: tuple
    duration_s: float


def load_playable(path: str) -> Playable:
    """A scripted session (.toml) or a recording (.mcap) as something the page can play.

    Raises:
        ValueError: naming the file and what is wrong.
    """
    from teleop.record.recording import read_recording
    from teleop.record.scripted import RecordedSource, load_script

    if path.endswith(".mcap"):
        rec = read_recording(path)
        dt = rec.config.scene.dt_s
        source = RecordedSource([t["raw_target_m"] for t in rec.ticks], dt)
        events = tuple((step * dt, e) for step, e in rec.events)
        return Playable(Path(path).name, source, events, len(rec.ticks) * dt)
    script = load_script(path)
    return Playable(script.name, script.master_path, script.events, script.duration_s)


@dataclass(frozen=True)
class ChooseRobot:
    """The page's intent: another robot (the engine rebuilds, the page redraws its scene)."""

    name: str


@dataclass(frozen=True)
class ChoosePreset:
    """The page's intent: another scene preset."""

    preset: str


@dataclass(frozen=True)
class AddObstacleBesideTool:
    """The page's intent: a steel cube where the next slide will meet it."""


@dataclass(frozen=True)
class Recolour:
    """The page's intent: push the cloud again (its colouring or visibility changed)."""


@dataclass(frozen=True)
class Play:
    """The page's intent: play a scripted session or a recording into the engine (anything
    with a name, a master path, events and a duration: a `Playable`, a loaded script)."""

    playable: Any


@dataclass(frozen=True)
class PlayFile:
    """The page's intent: load a script (.toml) or a recording (.mcap) and play it."""

    path: str


@dataclass(frozen=True)
class RestartEngine:
    """The page's intent: a fresh engine process after a failure."""


@dataclass
class Intent:
    """What the callbacks recorded since the last loop pass (guarded by `lock`)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    target_world_m: np.ndarray | None = None
    target_time: float | None = None  # time.monotonic() of the drag event, until forwarded
    controller: int | None = None  # the client id that drives the master
    commands: queue.SimpleQueue = field(default_factory=queue.SimpleQueue)


class TeleopApp:
    """The viser app: owns the server, the engine process and the graphics loop.

    Args:
        config: the session's configuration (`config.web` gives host and port).
        engine: the engine process's settings.
    """

    def __init__(self, config: Config, engine: EngineConfig | None = None) -> None:
        # Off loopback a client must show the token (printed on start) before it may take
        # control; on loopback the first client controls.
        self.token: str | None = None
        if config.web.host not in LOOPBACK:
            self.token = secrets.token_urlsafe(9)
            warnings.warn(
                f"serving on {config.web.host}: anyone who can reach port {config.web.port} "
                "can watch; control needs the token printed at start",
                stacklevel=2,
            )
        self._token_fields: dict[int, Any] = {}
        self.config = config
        self.intent = Intent()
        self._stop = threading.Event()
        self.graphics_hz = 0.0
        self.drag_events = 0
        self.refused_gui = 0  # GUI commands from clients without control
        self.loop_errors = 0  # exceptions the graphics loop caught (and showed)
        self.notice = ""  # the last message for the status line (a file played, an error)
        self.cloud_version = 0  # the scan version the page shows
        self.cloud_pushes = 0
        self._cloud_node: Any = None
        self._obstacles = 0
        self._engine_config = engine
        self.engine = Engine(config, engine)
        self.engine_restarts = 0
        # viser prints its banner on stdout; headless commands keep stdout for their JSON.
        with contextlib.redirect_stdout(sys.stderr):
            self.server = viser.ViserServer(host=config.web.host, port=config.web.port)
        self.server.scene.set_up_direction("+z")
        self._urdf: ViserUrdf | None = None
        self._history: deque[tuple[float, ...]] = deque(maxlen=round(PLOT_SECONDS * PLOT_HZ))
        self._build_scene(config)
        self._build_gui()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._script: Any = None  # a scripted session playing into the page, and its start time
        self._script_start = 0.0
        self._script_events: list = []
        # The one decoder of the page's own intents (engine commands are forwarded as they are).
        self._intent_handlers: dict[type, Callable[[Any, float], None]] = {
            ChooseRobot: self._on_choose_robot,
            ChoosePreset: self._on_choose_preset,
            AddObstacleBesideTool: self._on_add_obstacle,
            Recolour: self._on_recolour,
            Play: self._on_play,
            PlayFile: self._on_play_file,
            RestartEngine: self._on_restart,
        }
        self._thread = threading.Thread(target=self._loop, name="graphics", daemon=True)
        self._thread.start()

    # -- scene ------------------------------------------------------------------------------

    def _build_scene(self, config: Config) -> None:
        robot = load_robot(config.robot)
        self.robot = robot
        self.anchor = tool_pose(robot, robot.home_q_rad).translation.copy()
        scene = self.server.scene
        if self._urdf is not None:
            with warnings.catch_warnings():
                # ViserUrdf removes each link after its parent already took it along.
                warnings.simplefilter("ignore", UserWarning)
                self._urdf.remove()
        self._urdf = ViserUrdf(self.server, robot.urdf_path, root_node_name="/robot")
        self._urdf.update_cfg(robot.home_q_rad)
        layout = layout_for(robot, config.scene)
        scene.add_box(
            "/world/table",
            color=(150, 115, 80),
            dimensions=tuple(2 * h for h in layout.table_half_extents_m),
            position=layout.table_center_m,
        )
        for handle in getattr(self, "_object_nodes", {}).values():
            handle.remove()
        self._object_nodes: dict[str, Any] = {}
        self.cloud_version = 0  # a new scene: the next scan is pushed whatever its version
        for spec in preset_boxes(layout, config.scene):
            self._add_object(
                spec.name,
                spec.center_m,
                spec.half_extents_m,
                spec.material,
                spec.shape,
                spec.orientation_xyzw,
            )
        self.target = scene.add_transform_controls(
            "/target",
            scale=0.12,
            disable_rotations=True,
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

    def _add_object(
        self,
        name: str,
        center: Any,
        half: Any,
        material_name: str,
        shape: str = "box",
        xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
    ) -> None:
        """Draws a scene object (a preset's, or an obstacle the engine reports)."""
        material = get_material(material_name, self.config.scene.material_set)
        color = tuple(int(255 * c) for c in material.color_rgb)
        wxyz = (xyzw[3], xyzw[0], xyzw[1], xyzw[2])
        if shape == "cylinder":
            import trimesh

            mesh = trimesh.creation.cylinder(radius=half[0], height=2 * half[2], sections=64)
            self._object_nodes[name] = self.server.scene.add_mesh_simple(
                f"/world/{name}",
                np.asarray(mesh.vertices, dtype=np.float32),
                np.asarray(mesh.faces, dtype=np.uint32),
                color=color,
                wxyz=wxyz,
                position=tuple(center),
            )
            return
        self._object_nodes[name] = self.server.scene.add_box(
            f"/world/{name}",
            color=color,
            dimensions=tuple(2 * h for h in half),
            wxyz=wxyz,
            position=tuple(center),
        )

    # -- gui --------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.server.gui
        cfg = self.config
        self.status = gui.add_markdown("starting...")
        # Shown when the engine process has failed: starts a fresh one (same settings).
        self.restart_button = gui.add_button("Restart engine", color="red", visible=False)
        with gui.add_folder("Robot and scene"):
            self.robot_dropdown = gui.add_dropdown(
                "Robot", ROBOT_NAMES, initial_value=cfg.robot.name
            )
            self.preset_dropdown = gui.add_dropdown(
                "Scene", PRESETS, initial_value=cfg.scene.preset
            )
            self.object_dropdown = gui.add_dropdown("Object", self._object_names(cfg))
            self.material_dropdown = gui.add_dropdown(
                "Material", MATERIAL_NAMES, initial_value=cfg.scene.block_material
            )
            self.mu_slider = gui.add_slider(
                "Friction mu",
                0.0,
                1.5,
                0.01,
                get_material(cfg.scene.block_material).friction_coefficient,
            )
            reset = gui.add_button("Reset")
        with gui.add_folder("Scan"):
            self.surface_dropdown = gui.add_dropdown(
                "Haptic surface", CONTACT_SURFACES, initial_value=cfg.scene.contact_surface
            )
            self.colour_dropdown = gui.add_dropdown("Colour cloud by", CLOUD_COLOURS)
            self.show_cloud = gui.add_checkbox("Show cloud", True)
            scan = gui.add_button("Scan")
            obstacle = gui.add_button("Add obstacle")
        with gui.add_folder("Safety limits", expand_by_default=False):
            self.safety_md = gui.add_markdown(self._limits_text(cfg))
        with gui.add_folder("Normal-force assist (001)"):
            assist = gui.add_checkbox(
                "Assist",
                cfg.teleop.controller.mode == "hybrid_force",
                hint="you drive the tangential motion; the sensorless hybrid controller holds "
                "F_d along the predicted normal (lower the target onto the surface first)",
            )
            fd = self.fd_slider = gui.add_slider(
                "F_d (N)", 5.0, 50.0, 1.0, cfg.teleop.controller.hybrid.desired_force_n
            )
            law = gui.add_dropdown(
                "Force law",
                FORCE_LAWS,
                initial_value=cfg.teleop.controller.hybrid.force_law,
                hint="impedance: 001 eq 22-23; mpc: 000's MPC on the EKF's stiffness; gape and "
                "cfe: 000's baselines (the page plots the EKF's stiffness with mpc and gape)",
            )
        with gui.add_folder("Rendering"):
            self.model_dropdown = gui.add_dropdown(
                "Contact model", CONTACT_MODEL_CHOICES, initial_value=cfg.haptics.contact_model
            )
            mu_sigma = gui.add_slider(
                "v_sigma (mm/s)", 0.5, 50.0, 0.5, 1e3 * cfg.haptics.v_sigma_m_s
            )
            t0 = gui.add_slider("S(t) t0 (ms)", 5, 100, 5, round(1e3 * cfg.haptics.ramp_t0_s))
            lowpass = gui.add_checkbox("Low-pass", cfg.haptics.lowpass)
            cutoff = gui.add_slider("Cut-off (Hz)", 5, 200, 5, cfg.haptics.lowpass_cutoff_hz)
        with gui.add_folder("Master"):
            motion = gui.add_dropdown(
                "Motion filter", tuple(MOTION_FILTERS), initial_value=cfg.teleop.filter.kind
            )
            scale = gui.add_slider("Scale", 0.25, 4.0, 0.25, cfg.teleop.mapping.scale)
            clutch = gui.add_checkbox("Clutch (hold to index)", False)
            take = gui.add_button("Take control")
        with gui.add_folder("Record and play"):
            self.record_path = gui.add_text(
                "Record to", f"out/recordings/session-{int(time.time())}.mcap"
            )
            record = gui.add_checkbox("Recording", False)
            self.play_path = gui.add_text("Play file", "scenarios/press_block.toml")
            play = gui.add_button("Play script or recording")
        self.plot = gui.add_uplot(
            data=tuple(np.zeros(2) for _ in range(8)),
            series=(
                uplot.Series(label="t (s)"),
                uplot.Series(label="normal N", stroke="red"),
                uplot.Series(label="friction N", stroke="orange"),
                uplot.Series(label="feedback N", stroke="blue"),
                uplot.Series(label="S(t)", stroke="green"),
                # The slave's contact force, true (simulation) and estimated (sensorless, 001).
                uplot.Series(label="|F| true N", stroke="black"),
                uplot.Series(label="|F| estimated N", stroke="purple"),
                # 000's EKF contact stiffness (mpc and gape force laws), in kN/m.
                uplot.Series(label="k kN/m", stroke="brown"),
            ),
            title="forces",
            aspect=1.6,
        )
        put = self.intent.commands.put
        self.robot_dropdown.on_update(
            self._guard(lambda _: put(ChooseRobot(self.robot_dropdown.value)))
        )

        def on_material(_: object) -> None:
            put(SendEvent(SetMaterial(self.object_dropdown.value, self.material_dropdown.value)))

        def on_friction(_: object) -> None:
            put(SendEvent(SetFriction(self.object_dropdown.value, float(self.mu_slider.value))))

        self.material_dropdown.on_update(self._guard(on_material))
        self.mu_slider.on_update(self._guard(on_friction))
        reset.on_click(self._guard(lambda _: put(Reset())))
        scan.on_click(self._guard(lambda _: put(Scan())))
        obstacle.on_click(self._guard(lambda _: put(AddObstacleBesideTool())))
        self.surface_dropdown.on_update(
            self._guard(lambda _: put(Set({"scene.contact_surface": self.surface_dropdown.value})))
        )
        self.colour_dropdown.on_update(self._guard(lambda _: put(Recolour())))

        def on_assist(_: object) -> None:
            on = assist.value
            put(
                Set(
                    {
                        "teleop.controller.mode": "hybrid_force" if on else "impedance",
                        "haptics.sensorless.enabled": on,
                        "teleop.controller.hybrid.force_source": "estimated",
                    }
                )
            )

        assist.on_update(self._guard(on_assist))
        self.show_cloud.on_update(self._guard(lambda _: put(Recolour())))
        self.preset_dropdown.on_update(
            self._guard(lambda _: put(ChoosePreset(self.preset_dropdown.value)))
        )

        def setting(key: str, getter: Callable[[], Any]) -> Callable[[Any], None]:
            return lambda _: put(Set({key: getter()}))

        fd.on_update(
            self._guard(
                setting("teleop.controller.hybrid.desired_force_n", lambda: float(fd.value))
            )
        )
        law.on_update(self._guard(setting("teleop.controller.hybrid.force_law", lambda: law.value)))

        self.model_dropdown.on_update(
            self._guard(setting("haptics.contact_model", lambda: self.model_dropdown.value))
        )
        mu_sigma.on_update(
            self._guard(setting("haptics.v_sigma_m_s", lambda: mu_sigma.value * 1e-3))
        )
        t0.on_update(self._guard(setting("haptics.ramp_t0_s", lambda: t0.value * 1e-3)))
        lowpass.on_update(self._guard(setting("haptics.lowpass", lambda: lowpass.value)))
        cutoff.on_update(
            self._guard(setting("haptics.lowpass_cutoff_hz", lambda: float(cutoff.value)))
        )
        motion.on_update(self._guard(setting("teleop.filter.kind", lambda: motion.value)))
        scale.on_update(self._guard(setting("teleop.mapping.scale", lambda: float(scale.value))))
        clutch.on_update(self._guard(lambda _: put(SendEvent(Clutch(bool(clutch.value))))))

        def take_control(event: viser.GuiEvent) -> None:
            client = event.client
            if client is None:
                return
            if self.token is not None:
                field = self._token_fields.get(client.client_id)
                if field is None or not secrets.compare_digest(field.value, self.token):
                    self.refused_gui += 1
                    self.notice = f"client {client.client_id}: wrong or missing token"
                    return
            with self.intent.lock:
                self.intent.controller = client.client_id

        take.on_click(take_control)
        record.on_update(
            self._guard(lambda _: put(Record(self.record_path.value if record.value else None)))
        )
        play.on_click(self._guard(lambda _: put(PlayFile(self.play_path.value))))
        self.restart_button.on_click(self._guard(lambda _: put(RestartEngine())))

    def _guard(self, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        """A GUI callback that runs only for the client holding control (watchers are refused,
        told so in the status line)."""

        def guarded(event: Any) -> None:
            client = getattr(event, "client", None)
            with self.intent.lock:
                controller = self.intent.controller
            if client is not None and client.client_id != controller:
                self.refused_gui += 1
                self.notice = (
                    f"refused a command from client {client.client_id}: it does not hold "
                    "control (press Take control)"
                )
                return
            handler(event)

        return guarded

    def play(self, script: Any) -> None:
        """Plays a scripted session's master path and events into the page (instead of drags)."""
        self.intent.commands.put(Play(script))

    def _object_names(self, config: Config) -> tuple[str, ...]:
        """The preset's object names (for the material and friction panels)."""
        layout = layout_for(self.robot, config.scene)
        return tuple(spec.name for spec in preset_boxes(layout, config.scene))

    # -- callbacks: record intent only ------------------------------------------------------

    def _on_connect(self, client: viser.ClientHandle) -> None:
        client.camera.position = tuple(self.anchor + np.array([0.9, -0.9, 0.5]))
        client.camera.look_at = tuple(self.anchor - np.array([0.0, 0.0, 0.1]))
        if self.token is not None:
            # Its own field: what one client types is not shown to the others.
            self._token_fields[client.client_id] = client.gui.add_text("Token", "")
            return
        with self.intent.lock:
            if self.intent.controller is None:
                self.intent.controller = client.client_id  # the first client controls

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self._token_fields.pop(client.client_id, None)
        with self.intent.lock:
            if self.intent.controller == client.client_id:
                self.intent.controller = None  # the watchdog then holds the slave

    def _on_drag(self, event: Any) -> None:
        client = getattr(event, "client", None)
        with self.intent.lock:
            if client is not None and client.client_id != self.intent.controller:
                return  # watchers cannot drive
            self.intent.target_world_m = np.array(self.target.position, dtype=float)
            self.intent.target_time = time.monotonic()
            self.drag_events += 1

    # -- the graphics loop ------------------------------------------------------------------

    def _forward(self, now: float, last_sent: float) -> float:
        """Commands and the drag target to the engine; returns when the target was last sent."""
        if self.engine.poll_error() is not None:
            # The status line shows the engine's error; only a restart is worth taking now.
            while True:
                try:
                    item = self.intent.commands.get_nowait()
                except queue.Empty:
                    return last_sent
                if isinstance(item, RestartEngine):
                    self._restart_engine()
                    return last_sent
        while True:
            try:
                item = self.intent.commands.get_nowait()
            except queue.Empty:
                break
            handler = self._intent_handlers.get(type(item))
            if handler is not None:
                handler(item, now)
            else:
                self.engine.send(item)  # an engine command, forwarded as it is
        if now - last_sent < 1.0 / TARGET_HZ:
            return last_sent
        if self._script is not None:
            return self._forward_script(now)
        with self.intent.lock:
            controller, target = self.intent.controller, self.intent.target_world_m
            event_time, self.intent.target_time = self.intent.target_time, None
        if controller is not None:
            # Sent at 20 Hz while a client controls, moved or not: silence means input lost.
            # Where the gizmo is, in the world: the engine maps it with its own mapping.
            world = target if target is not None else self.anchor
            self.engine.send(Target(tuple(float(x) for x in world), event_time))
            return now
        return last_sent

    def _on_choose_robot(self, item: ChooseRobot, now: float) -> None:
        self.engine.scan = None  # the old scene's cloud; the rebuilt engine scans anew
        self.engine.switch_robot(item.name)
        self.config = replace(self.config, robot=RobotConfig(name=item.name))
        self._rebuild_scene()

    def _on_choose_preset(self, item: ChoosePreset, now: float) -> None:
        self.engine.scan = None
        self.engine.send(Set({"scene.preset": item.preset}))
        self.config = replace(self.config, scene=replace(self.config.scene, preset=item.preset))
        self._rebuild_scene()

    def _rebuild_scene(self) -> None:
        """The scene drawn again for the page's config (a new robot or preset)."""
        self._build_scene(self.config)
        self.object_dropdown.options = self._object_names(self.config)
        with self.intent.lock:
            self.intent.target_world_m = None

    def _on_add_obstacle(self, item: AddObstacleBesideTool, now: float) -> None:
        self.engine.send(SendEvent(self._next_obstacle()))

    def _on_recolour(self, item: Recolour, now: float) -> None:
        self.cloud_version = 0  # pushed again by the next pass, in the new colours

    def _on_play(self, item: Play, now: float) -> None:
        self._script, self._script_start = item.playable, now
        self._script_events = sorted(item.playable.events, key=lambda te: te[0])

    def _on_play_file(self, item: PlayFile, now: float) -> None:
        try:
            playable = load_playable(item.path)
        except ValueError as err:  # a bad file is reported in the page, nothing stops
            self.notice = f"cannot play {item.path}: {err}"
            return
        self._on_play(Play(playable), now)

    def _on_restart(self, item: RestartEngine, now: float) -> None:
        pass  # only taken after a failure (above)

    def _restart_engine(self) -> None:
        """A fresh engine process with the page's current settings (the failed one is reaped;
        a recording it was writing stays readable up to its last flushed second)."""
        self.engine.stop()
        self.engine = Engine(self.config, self._engine_config)
        self.engine_restarts += 1
        self.cloud_version = 0
        self.notice = f"engine restarted ({self.engine_restarts})"
        with self.intent.lock:
            self.intent.target_world_m = None

    def _next_obstacle(self) -> AddObstacle:
        """An obstacle event: a steel cube on the block, 7 cm beside the tool (along +y,
        alternating sides), where the next slide will meet it."""
        self._obstacles += 1
        tool = self.engine.snapshot().tool_world_m
        layout = layout_for(self.robot, self.config.scene)
        side = 1.0 if self._obstacles % 2 else -1.0
        size = OBSTACLE_SIZE_M
        center = (
            float(tool[0]),
            float(tool[1]) + side * 0.07,
            layout.block_top_z_m + 0.5 * size[2],
        )
        return AddObstacle(f"obstacle_{self._obstacles}", center, size, "steel")

    def _push_cloud(self) -> None:
        """Pushes the latest scan's cloud (only when it changed) and draws new obstacles."""
        scan = self.engine.scan
        if scan is None or scan.version == self.cloud_version:
            return
        try:
            self._show_scan(scan)
        finally:
            # Set once the push is done (a reader that sees the version sees the cloud); a
            # scan that failed to show is not retried every frame.
            self.cloud_version = scan.version

    def _show_scan(self, scan: ScanReady) -> None:
        """Draws a scan's objects and pushes its cloud."""
        for name, center, half, material in scan.objects:
            if name == "table":
                continue
            node = self._object_nodes.get(name)
            if node is None:
                self._add_object(name, center, half, material)  # an obstacle appeared
            else:
                node.position = tuple(center)  # it may have moved
        if not self.show_cloud.value:
            if self._cloud_node is not None:
                self._cloud_node.remove()
                self._cloud_node = None
            return
        from teleop.engine.scan_worker import load_cloud

        try:
            points, labels = load_cloud(scan.path)
        except (OSError, ValueError, KeyError) as err:  # the folder went with a stopped engine
            self.notice = f"cannot show scan {scan.version}: {err}"
            return
        materials = scan.materials
        label_materials = [materials.get(name, "") for name in scan.label_names]
        colours = cloud_colours(points, labels, label_materials, self.colour_dropdown.value)
        self._cloud_node = self.server.scene.add_point_cloud(
            "/scan/cloud", points, colours, point_size=0.004, point_shape="rounded"
        )
        self.cloud_pushes += 1

    def _forward_script(self, now: float) -> float:
        """The playing script's target (and due events) at 20 Hz, as a browser would send them
        (its path is in the master frame already)."""
        t = now - self._script_start
        while self._script_events and self._script_events[0][0] <= t:
            self.engine.send(SendEvent(self._script_events.pop(0)[1]))
        master_m = self._script.master_path.target_m(t)
        self.engine.send(MasterTarget(tuple(float(x) for x in master_m)))
        if t > self._script.duration_s:
            self.notice = f"played {self._script.name}"
            self._script = None  # done: the drag target drives again
        return now

    def _draw(self, snap: EngineSnapshot) -> None:
        """The scene nodes where the engine says things are (world frame: no mapping here)."""
        if self._urdf is not None and snap.nq == self.robot.nq:
            self._urdf.update_cfg(snap.joints_rad)
        handle_world = snap.handle_world_m
        self.handle.position = tuple(handle_world)
        point, force = snap.contact_point_world_m, snap.contact_force_world_n
        self.contact_arrow.points = np.array(
            [[point, point + 0.01 * force]] if snap.in_contact else [[point, point]]
        )
        feedback = snap.feedback_force_n
        self.feedback_arrow.points = np.array([[handle_world, handle_world + 0.01 * feedback]])
        # The assist's predicted normal (into the surface), 5 cm long, from the tool's centre.
        tool = snap.tool_world_m
        self.normal_arrow.points = np.array([[tool, tool + 0.05 * snap.predicted_normal]])
        # The offset between the operator's target and the handle it pulls: contact pushes the
        # handle off the target (with a device master), and this line shows by how much.
        self.offset_line.points = np.array([[snap.master_target_world_m, handle_world]])
        if snap.faulted:
            self.fault_ghost.position = tuple(snap.fault_pose_world_m)
        if self.fault_ghost.visible != snap.faulted:
            self.fault_ghost.visible = snap.faulted

    def _status(self, snap: EngineSnapshot) -> str:
        """The status line: the session's state, the loop's timing, contact, safety, scans."""
        held = "HELD (no input)" if snap.held else ("clutch" if snap.clutched else "following")
        error = self.engine.poll_error()
        lines = [
            f"**{self.config.robot.name}**, {held}",
            f"physics {snap.rate_hz:.0f} Hz, p99 period error {snap.p99_us:.0f} us, "
            f"dropped {snap.dropped:.0f}; graphics {self.graphics_hz:.0f} Hz",
            f"contact: {snap.model or '-'}, normal {snap.normal_force_n:.2f} N, "
            f"penetration {1e3 * snap.penetration_m:.2f} mm",
        ]
        lines += self._safety_status(snap)
        lines.append(self._scan_status(snap))
        if snap.controller_mode == "hybrid_force":
            est = float(np.linalg.norm(snap.estimated_force_world_n))
            true = float(np.linalg.norm(snap.contact_force_world_n))
            line = (
                f"normal-force assist: F_d {self.fd_slider.value:g} N; contact force estimated "
                f"{est:.1f} N, true {true:.1f} N"
            )
            k = snap.stiffness_n_per_m
            if np.isfinite(k):
                line += f"; stiffness {k:.0f} +- {snap.stiffness_std_n_per_m:.0f} N/m (EKF)"
            lines.append(line)
        if snap.recognition:
            lines.append(self._recognition_status(snap))
        if snap.recording:
            lines.append(f"recording to `{self.engine.recording_path or '?'}`")
        if self._script is not None:
            lines.append(f"playing {self._script.name}")
        if self.engine.rejected:
            last = self.engine.rejected[-1]
            lines.append(f"refused {last.command}: {last.error}")
        if self.notice:
            lines.append(self.notice)
        if error:
            lines.append(f"**engine failed:** `{error.splitlines()[-1]}` (press Restart engine)")
        return "  \n".join(lines)

    @staticmethod
    def _limits_text(cfg: Config) -> str:
        """The limits in force (all from Config), for the Safety folder."""
        safety, box = cfg.teleop.safety, cfg.teleop.mapping.slave_box_half_m
        return "  \n".join(
            [
                f"stall fault: a tick gap over {1e3 * safety.stall_threshold_s:g} ms; resumes "
                f"within {1e3 * safety.resume_distance_m:g} mm of the held pose",
                f"contact force on the slave: <= {safety.max_contact_force_n:g} N",
                "workspace box (half extents, mm): " + " x ".join(f"{1e3 * h:g}" for h in box),
                f"joint limits: URDF, virtual walls {safety.joint_margin_rad:g} rad inside; "
                "URDF speed and effort limits",
                f"feedback to the master: <= {cfg.haptics.max_feedback_force_n:g} N (last)",
            ]
        )

    @staticmethod
    def _safety_status(snap: EngineSnapshot) -> list[str]:
        """The fault state (a stall holds the slave) and the limits' counters."""
        lines = []
        if snap.faulted:
            lines.append(
                f"**FAULT: host stall ({snap.last_stall_ms:.0f} ms), the slave holds.** Bring "
                f"the master back to the held pose ({1e3 * snap.resume_distance_m:.0f} mm away)"
            )
        names = ("joint", "speed", "torque", "box", "force cap")
        counts = ", ".join(f"{n} {h}" for n, h in zip(names, snap.limit_hits, strict=True))
        faults = f"{snap.faults} faults ({snap.stalls} stalls seen)"
        lines.append(f"safety: {faults}; limits hit: {counts}")
        return lines

    @staticmethod
    def _recognition_status(snap: EngineSnapshot) -> str:
        """The live classifier's line: the material it names, how sure, how fast."""
        latency = (
            f"{snap.surface_latency_ms:.2f} ms (p99 {snap.surface_latency_p99_ms:.2f} ms), "
            f"{snap.surface_predictions} predictions"
        )
        if not snap.surface_material:
            return f"surface recognition: - (not sliding on a surface); last {latency}"
        return (
            f"surface recognition: **{snap.surface_material}** "
            f"{100 * snap.surface_probability:.0f} %; {latency}"
        )

    def _scan_status(self, snap: EngineSnapshot) -> str:
        """The surface line: which surface renders, the scan behind it, and scan failures."""
        mode = snap.surface_mode
        scan = self.engine.scan
        line = f"haptic surface: {mode}"
        if mode != "simulation":
            line += f" v{snap.surface_version}, swap {snap.swap_ms:.1f} ms"
        if scan is not None:
            total = scan.timings_s.get("total", 0.0)
            line += (
                f"; scan {scan.version}: {scan.points} points, "
                f"{scan.triangles} triangles, reconstructed in {total:.2f} s"
            )
        if snap.scan_in_flight:
            line += "; scanning..."
        if self.engine.scan_failures:
            line += f"; scan failed: {self.engine.scan_failures[-1].error.splitlines()[-1]}"
        return line

    def _loop(self) -> None:
        period = 1.0 / GRAPHICS_HZ
        last_sent = last_plot = last_status = 0.0
        frames, window_start = 0, time.monotonic()
        snap: EngineSnapshot | None = None
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                last_sent = self._forward(now, last_sent)
                if self.engine.poll_error() is None:
                    snap = self.engine.snapshot()
                    with self.server.atomic():
                        self._draw(snap)
                    self._push_cloud()
                    if now - last_plot >= 1.0 / PLOT_HZ:
                        last_plot = now
                        self._plot(snap)
                if now - last_status >= 0.25 and snap is not None:
                    last_status = now
                    self.status.content = self._status(snap)
                    failed = self.engine.poll_error() is not None
                    if self.restart_button.visible != failed:
                        self.restart_button.visible = failed
            except Exception as err:  # keep the page alive; report in page and terminal
                self.loop_errors += 1
                print(f"telehaptics serve: graphics loop error: {err!r}", flush=True)
                self.status.content = f"**error:** `{err!r}`"
            frames += 1
            if now - window_start >= 1.0:
                self.graphics_hz = frames / (now - window_start)
                frames, window_start = 0, now
            time.sleep(max(0.0, period - (time.monotonic() - now)))

    def _plot(self, snap: EngineSnapshot) -> None:
        self._history.append(
            (
                snap.t_s,
                snap.normal_force_n,
                snap.friction_n,
                float(np.linalg.norm(snap.feedback_force_n)),
                snap.ramp,
                float(np.linalg.norm(snap.contact_force_world_n)),
                float(np.linalg.norm(snap.estimated_force_world_n)),
                float(np.nan_to_num(1e-3 * snap.stiffness_n_per_m)),
            )
        )
        columns = np.array(self._history).T
        if columns.shape[1] >= 2:
            self.plot.data = tuple(columns)

    def state(self) -> dict[str, Any]:
        """The engine's latest state and what the page draws, as plain data (tests, bench)."""
        snap = self.engine.snapshot()
        return {
            "robot": self.config.robot.name,
            "nq": snap.nq,
            "tool_world_m": snap.tool_world_m.tolist(),
            "slave_target_world_m": snap.slave_target_world_m.tolist(),
            "handle_world_m": snap.handle_world_m.tolist(),
            "scale": snap.scale,
            "held": snap.held,
            "graphics_hz": self.graphics_hz,
            "anchor_world_m": self.anchor.tolist(),
            "gizmo_world_m": list(self.target.position),
            "drawn_handle_world_m": list(self.handle.position),
        }

    def stop(self) -> None:
        """Stops the loop, the server and the engine."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        with contextlib.redirect_stdout(sys.stderr):
            self.server.stop()
        self.engine.stop()
