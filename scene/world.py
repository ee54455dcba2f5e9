"""The pybullet world: a fixed-step DIRECT client with floor, table, rigid block and robot.

Contact handling: pybullet resolves the rigid contact between the tool sphere and the scene (its
LCP keeps the sphere out of the block and applies Coulomb friction), and `contact()` reads the
resulting normal and friction forces back as a `ContactRecord`. The project's own contact models
(dynamics-based, Hertz, Kelvin-Voigt) compute the force that is *rendered* to the operator from
that record and the robot state; they never push on the simulation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple, cast

import numpy as np
import numpy.typing as npt
import pybullet as p

from scene.config import SceneConfig
from scene.contact import ContactRecord, contact_from_points
from scene.materials import Material, get_material, linearised_hertz_stiffness_n_per_m
from scene.robots import RobotModel, tool_pose

PRESETS = ("block", "slabs", "incline", "curved")
SHAPES = ("box", "cylinder")
IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class SceneObject:
    """A static object in the world: its pybullet body, material and placement (world frame).

    A box's `half_extents_m` are along its own axes; a cylinder's are (r, r, length / 2), its
    axis along its own z. `orientation_xyzw` turns the object's axes into the world's.
    """

    name: str
    body: int
    material: Material
    center_m: tuple[float, float, float]
    half_extents_m: tuple[float, float, float]
    shape: str = "box"
    orientation_xyzw: tuple[float, float, float, float] = IDENTITY_XYZW

    @property
    def top_z_m(self) -> float:
        """Height of the top face (of an axis-aligned box)."""
        return self.center_m[2] + self.half_extents_m[2]


class ObjectSpec(NamedTuple):
    """A preset's object before it is built: name, centre, half extents, material name, shape
    and orientation (see `SceneObject`)."""

    name: str
    center_m: tuple[float, float, float]
    half_extents_m: tuple[float, float, float]
    material: str
    shape: str = "box"
    orientation_xyzw: tuple[float, float, float, float] = IDENTITY_XYZW


@dataclass(frozen=True)
class WorldLayout:
    """Where the world's objects are, in the world frame (the robot base is the origin)."""

    block_center_m: tuple[float, float, float]
    block_half_extents_m: tuple[float, float, float]
    table_center_m: tuple[float, float, float]
    table_half_extents_m: tuple[float, float, float]

    @property
    def block_top_z_m(self) -> float:
        """Height of the block's top face."""
        return self.block_center_m[2] + self.block_half_extents_m[2]


def layout_for(robot: RobotModel, scene: SceneConfig) -> WorldLayout:
    """Places the block under the tool at the robot's home pose and the table under the block.

    Args:
        robot: the loaded robot (its home pose and tool frame fix where the block goes).
        scene: the scene section.

    Returns:
        The layout; the block's top is `scene.clearance_m` below the tool sphere.
    """
    tool = tool_pose(robot, robot.home_q_rad).translation
    bx, by, bz = (0.5 * s for s in scene.block_size_m)
    top_z = float(tool[2]) - robot.tool_radius_m - scene.clearance_m
    if top_z - 2.0 * bz <= 0.0:
        raise ValueError(
            f"scene: a {scene.block_size_m[2]} m block with clearance {scene.clearance_m} m does "
            f"not fit under the {robot.name}'s tool at {tool[2]:.3f} m"
        )
    block_center = (float(tool[0]), float(tool[1]), top_z - bz)
    table_top = top_z - 2.0 * bz
    tx = 0.5 * scene.table_depth_m
    table_center = (scene.table_near_edge_x_m + tx, block_center[1], 0.5 * table_top)
    return WorldLayout(
        block_center_m=block_center,
        block_half_extents_m=(bx, by, bz),
        table_center_m=table_center,
        table_half_extents_m=(tx, 0.5 * scene.table_width_m, 0.5 * table_top),
    )


def preset_boxes(layout: WorldLayout, scene: SceneConfig) -> list[ObjectSpec]:
    """The preset's objects on the table.

    "block" is one block; "slabs" fills the block's footprint with a row of slabs along +y in
    `slab_materials` order (seed 000: wood, silica gel, foam, sponge). The two surfaces of seed
    001 pass through the centre of the block's top face, so the tool meets them where it would
    meet the block: "incline", the block tilted by `incline_deg` about y (rising along +x), and
    "curved", a cylinder of `curved_radius_m` lying along y, its crest there.
    """
    bx, by, bz = layout.block_half_extents_m
    cx, cy, cz = layout.block_center_m
    if scene.preset == "block":
        return [
            ObjectSpec(
                "block", layout.block_center_m, layout.block_half_extents_m, scene.block_material
            )
        ]
    if scene.preset == "incline":
        a = math.radians(scene.incline_deg)
        top = cz + bz
        # The top face's centre is the block's; the box's centre sits bz below it, tilted.
        center = (cx + bz * math.sin(a), cy, top - bz * math.cos(a))
        q = (0.0, -math.sin(0.5 * a), 0.0, math.cos(0.5 * a))  # about -y: rises along +x
        return [ObjectSpec("incline", center, (bx, by, bz), scene.block_material, "box", q)]
    if scene.preset == "curved":
        r = scene.curved_radius_m
        s = math.sqrt(0.5)
        center = (cx, cy, cz + bz - r)
        return [
            ObjectSpec(
                "curved", center, (r, r, by), scene.block_material, "cylinder", (s, 0.0, 0.0, s)
            )
        ]  # the cylinder's z along world y
    n = len(scene.slab_materials)
    width = 2.0 * by / n
    return [
        ObjectSpec(
            f"slab_{i}_{name}", (cx, cy - by + (i + 0.5) * width, cz), (bx, 0.5 * width, bz), name
        )
        for i, name in enumerate(scene.slab_materials)
    ]


class PhysicsWorld:
    """Owns one pybullet DIRECT client holding the scene and the robot under torque control.

    Args:
        robot: the loaded robot; its URDF is loaded into pybullet with the file's inertia.
        scene: the scene section (fixed step, gravity, geometry, friction).
    """

    def __init__(self, robot: RobotModel, scene: SceneConfig) -> None:
        if scene.preset not in PRESETS:
            raise ValueError(f"scene: preset={scene.preset!r}; use one of {', '.join(PRESETS)}")
        self.robot = robot
        self.scene = scene
        self.layout = layout_for(robot, scene)
        # Resolve every material before a pybullet client exists: a bad name loses nothing.
        self._boxes = [
            (spec, get_material(spec.material, scene.material_set))
            for spec in preset_boxes(self.layout, scene)
        ]
        self.objects: dict[str, SceneObject] = {}
        self.client = p.connect(p.DIRECT)
        try:
            self._build()
        except Exception:
            p.disconnect(self.client)
            raise

    def _build(self) -> None:
        c, scene = self.client, self.scene
        p.setTimeStep(scene.dt_s, physicsClientId=c)
        p.setGravity(0.0, 0.0, -scene.gravity_m_per_s2, physicsClientId=c)
        p.setPhysicsEngineParameter(
            numSolverIterations=scene.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self.body_names: dict[int, str] = {}
        ground = p.createMultiBody(
            0.0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c
        )
        self.body_names[ground] = "ground"
        lay = self.layout
        wood = get_material("wood", scene.material_set)
        self.add_box("table", lay.table_center_m, lay.table_half_extents_m, wood)
        for spec, material in self._boxes:
            self.add_box(
                spec.name,
                spec.center_m,
                spec.half_extents_m,
                material,
                spec.shape,
                spec.orientation_xyzw,
            )
        self.robot_body = p.loadURDF(
            str(self.robot.urdf_path),
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=c,
        )
        self.body_names[self.robot_body] = self.robot.name
        self._map_robot()
        self.reset(self.robot.home_q_rad)

    def add_box(
        self,
        name: str,
        center_m: tuple[float, float, float],
        half_extents_m: tuple[float, float, float],
        material: Material,
        shape: str = "box",
        orientation_xyzw: tuple[float, float, float, float] = IDENTITY_XYZW,
    ) -> SceneObject:
        """Adds a static box or cylinder (between steps, e.g. an obstacle appearing)."""
        if name in self.objects or name in ("ground", self.robot.name):
            raise ValueError(f"scene: an object named {name!r} already exists")
        if len(half_extents_m) != 3 or min(half_extents_m) <= 0:
            raise ValueError(f"scene: box {name!r} needs 3 half extents > 0, got {half_extents_m}")
        if shape not in SHAPES:
            raise ValueError(f"scene: object {name!r} has shape {shape!r}; use one of {SHAPES}")
        return self._create_box(name, center_m, half_extents_m, material, shape, orientation_xyzw)

    def _create_box(
        self,
        name: str,
        center_m: tuple[float, float, float],
        half_extents_m: tuple[float, float, float],
        material: Material,
        shape: str = "box",
        orientation_xyzw: tuple[float, float, float, float] = IDENTITY_XYZW,
    ) -> SceneObject:
        c = self.client
        if shape == "cylinder":
            collision = p.createCollisionShape(
                p.GEOM_CYLINDER,
                radius=half_extents_m[0],
                height=2.0 * half_extents_m[2],
                physicsClientId=c,
            )
        else:
            collision = p.createCollisionShape(
                p.GEOM_BOX, halfExtents=half_extents_m, physicsClientId=c
            )
        body = p.createMultiBody(
            0.0,
            collision,
            basePosition=center_m,
            baseOrientation=orientation_xyzw,
            physicsClientId=c,
        )
        self.body_names[body] = name
        obj = SceneObject(
            name,
            body,
            material,
            cast("tuple[float, float, float]", tuple(center_m)),
            cast("tuple[float, float, float]", tuple(half_extents_m)),
            shape,
            cast("tuple[float, float, float, float]", tuple(orientation_xyzw)),
        )
        self.objects[name] = obj
        self._apply_material(body, material)
        return obj

    def set_material(self, name: str, material: Material) -> None:
        """Changes an object's material (friction and, for soft ones, contact compliance)."""
        obj = self._object(name)
        # pybullet cannot turn a compliant contact back into a rigid one, so the body is
        # rebuilt with the new material (static boxes: cheap, between steps).
        p.removeBody(obj.body, physicsClientId=self.client)
        del self.body_names[obj.body]
        self._create_box(
            name, obj.center_m, obj.half_extents_m, material, obj.shape, obj.orientation_xyzw
        )

    def move_box(self, name: str, center_m: Sequence[float]) -> None:
        """Moves a static box to a new centre (between steps)."""
        obj = self._object(name)
        center = tuple(float(c) for c in center_m)
        if len(center) != 3 or not all(math.isfinite(c) for c in center):
            raise ValueError(f"scene: move {name!r} needs a finite (x, y, z), got {center_m}")
        p.resetBasePositionAndOrientation(
            obj.body, center, obj.orientation_xyzw, physicsClientId=self.client
        )
        self.objects[name] = replace(obj, center_m=center)

    def remove_box(self, name: str) -> None:
        """Removes a box from the world (between steps)."""
        obj = self._object(name)
        p.removeBody(obj.body, physicsClientId=self.client)
        del self.body_names[obj.body]
        del self.objects[name]

    def _object(self, name: str) -> SceneObject:
        """The object named `name`, or an error that lists the objects."""
        try:
            return self.objects[name]
        except KeyError:
            raise ValueError(
                f"scene: no object named {name!r}; objects: {', '.join(self.objects)}"
            ) from None

    def materials(self) -> dict[str, Material]:
        """Object name -> material, for the renderer."""
        return {name: obj.material for name, obj in self.objects.items()}

    def _apply_material(self, body: int, material: Material) -> None:
        """Friction from the material; a soft one also gets a compliant contact (k, b)."""
        c = self.client
        p.changeDynamics(body, -1, lateralFriction=material.friction_coefficient, physicsClientId=c)
        if material.soft:
            k = linearised_hertz_stiffness_n_per_m(
                material.effective_modulus_pa,
                self.robot.tool_radius_m,
                self.scene.soft_contact_depth_m,
            )
            b = 2.0 * material.damping_ratio * (k * material.effective_mass_kg) ** 0.5
            p.changeDynamics(body, -1, contactStiffness=k, contactDamping=b, physicsClientId=c)

    def _map_robot(self) -> None:
        """Matches pybullet's joints to pinocchio's order and switches to torque control."""
        c, body = self.client, self.robot_body
        by_name: dict[str, int] = {}
        link_by_name: dict[str, int] = {}
        for j in range(p.getNumJoints(body, physicsClientId=c)):
            info = p.getJointInfo(body, j, physicsClientId=c)
            by_name[info[1].decode()] = j
            link_by_name[info[12].decode()] = j
            # Zero joint and link damping: pinocchio's model has none, and the two must agree.
            p.changeDynamics(
                body,
                j,
                linearDamping=0.0,
                angularDamping=0.0,
                jointDamping=0.0,
                physicsClientId=c,
            )
        p.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        self.joint_indices = tuple(by_name[name] for name in self.robot.joint_names)
        self.tool_link = link_by_name[self.robot.tool_frame]
        p.changeDynamics(
            body, self.tool_link, lateralFriction=self.scene.tool_friction, physicsClientId=c
        )
        # pybullet's default velocity motors would fight the torque command: switch them off.
        p.setJointMotorControlArray(
            body,
            self.joint_indices,
            p.VELOCITY_CONTROL,
            forces=[0.0] * len(self.joint_indices),
            physicsClientId=c,
        )

    def reset(
        self,
        q_rad: Sequence[float] | npt.NDArray[np.float64],
        qd_rad_s: Sequence[float] | npt.NDArray[np.float64] | None = None,
    ) -> None:
        """Teleports the robot to `q_rad` (and `qd_rad_s`, default zero)."""
        qd = np.zeros(len(self.joint_indices)) if qd_rad_s is None else qd_rad_s
        for j, qi, vi in zip(self.joint_indices, q_rad, qd, strict=True):
            p.resetJointState(self.robot_body, j, float(qi), float(vi), physicsClientId=self.client)

    def joint_state(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Returns (q_rad, qd_rad_s), each (nq,)."""
        states = p.getJointStates(self.robot_body, self.joint_indices, physicsClientId=self.client)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        return q, qd

    def apply_torques(self, tau_nm: npt.NDArray[np.float64]) -> None:
        """Commands joint torques for the next step."""
        p.setJointMotorControlArray(
            self.robot_body,
            self.joint_indices,
            p.TORQUE_CONTROL,
            forces=tau_nm.tolist(),
            physicsClientId=self.client,
        )

    def step(self) -> None:
        """Advances the simulation by one fixed step of `scene.dt_s`."""
        p.stepSimulation(physicsClientId=self.client)

    def contact(self) -> ContactRecord:
        """Returns the tool's contact after the last step."""
        points = p.getContactPoints(physicsClientId=self.client)
        return contact_from_points(points, self.robot_body, self.tool_link, self.body_names)

    def close(self) -> None:
        """Disconnects the pybullet client (idempotent)."""
        if self.client >= 0:
            p.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> PhysicsWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
