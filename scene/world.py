"""The pybullet world: a fixed-step DIRECT client with floor, table, rigid block and robot.

Contact handling: the tool sphere against the scene's objects obeys `scene.contact_laws`, the
law of each object's material (rigid with its restitution, Hertz with Hunt-Crossley damping,
Kelvin-Voigt), the same functions the renderer uses. pybullet's own response between the tool
and the objects is switched off (its restitution does nothing on this multibody contact: a tool
dropped at 0.1 m/s onto a block with e = 0.4 stopped dead); its collision detection gives depth,
normal and point; before each step the law's force, solved by backward Euler on the contact's
normal coordinate with the slave's mass along the normal (stable at metal Hertz stiffness), and
Coulomb friction (implicit in the slip, against the slip at the step's end) act on the tool link
at the contact point. Both are solved together at the contact point (its velocity has the tool's
spin in it; the arm's inverse mass there couples normal and slip), as pybullet's solver did:
friction taken against the slip before the normal force resisted a slip that force cancels,
which kept paper 001's tool sliding sideways at mu F_n (`solve_contact`). The robot's other
links and the floor keep pybullet's rigid contact. `contact()` reports the law's force.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple, cast

import numpy as np
import numpy.typing as npt
import pinocchio as pin
import pybullet as p

from scene import _contact_kernel as _kernel
from scene.config import SceneConfig
from scene.contact import ContactRecord, contact_from_points
from scene.contact_laws import (
    ContactLaw,
    friction_in_plane_n,
    implicit_normal_force_n,
    law_for,
)
from scene.frozen import fast_init
from scene.materials import Material, get_material
from scene.robots import RobotModel, tool_pose

PRESETS = ("block", "slabs", "incline", "curved")
SHAPES = ("box", "cylinder")
IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)
# How far from an object the tool's contact is looked for before a step (a tool at 2 m/s moves
# 2 mm in a 1 ms step).
CONTACT_MARGIN_M = 0.005
# The physics' friction regularisation: slip below 1 mm/s is viscous (as paper 002's simulation).
SLIP_SIGMA_M_S = 1e-3
# Gauss-Seidel sweeps between a contact's normal force and its friction (`solve_contact`).
CONTACT_SWEEPS = 20
# contact() keeps its closest points for the next step's laws (same state; False: query twice).
REUSE_CLOSEST = True
# Objects whose bounding box is more than the query's distance plus a slack from the tool's box
# along some axis are not asked for closest points (a box contains its shape, so the shapes are
# farther still: pybullet would return none). ~9 us a skipped object; False asks every object.
# The slack covers the tool's box being one step old (pybullet refreshes link boxes at the start
# of a step, not after its motion): 1 mm plus 10 m/s (over any arm's tool speed) times the step.
AABB_PREFILTER = True
_AABB_SLACK_M = 1e-3
_AABB_SLACK_SPEED_M_S = 10.0
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@fast_init
@dataclass(frozen=True)
class ToolTerms:
    """The slave's terms at the tool point for the coming step, world frame (from a caller that
    has them already; else the world computes them with its own pinocchio data).

    The law acts at the contact point on the sphere's surface, whose velocity has the tool's
    spin in it, so the world needs the 6-D terms (linear over angular, at the sphere's centre);
    3-D ones (linear only) make the world compute the 6-D terms itself.

    Attributes:
        inverse_mass: (6, 6) J M^-1 J^T (or (3, 3) J_v M^-1 J_v^T).
        velocity_m_s: (6,) J qd, linear over angular (or (3,)).
        free_accel_m_s2: (6,) J M^-1 (tau - nle), the tool's acceleration without contact
            (Jdot qd excluded: the world adds it; or (3,)).
    """

    inverse_mass: npt.NDArray[np.float64]
    velocity_m_s: npt.NDArray[np.float64]
    free_accel_m_s2: npt.NDArray[np.float64]


@fast_init
@dataclass(frozen=True)
class LawContact:
    """The force a contact law put on the tool during the last step (world frame).

    Attributes:
        name: the object's name. point_world_m: (3,) the contact point on the object.
        normal_world: (3,) unit normal from the object into the tool.
        normal_force_n: F_n >= 0. friction_world_n: (3,) the friction force on the tool.
        depth_m: the penetration at the step's start (< 0: a gap).
    """

    name: str
    point_world_m: npt.NDArray[np.float64]
    normal_world: npt.NDArray[np.float64]
    normal_force_n: float
    friction_world_n: npt.NDArray[np.float64]
    depth_m: float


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
    offsets = _slab_variation(scene, bz)[1]
    return [
        ObjectSpec(
            f"slab_{i}_{name}",
            (cx, cy - by + (i + 0.5) * width, cz + 0.5 * dz),
            (bx, 0.5 * width, bz + 0.5 * dz),
            name,
        )
        for i, (name, dz) in enumerate(zip(scene.slab_materials, offsets, strict=True))
    ]


def _slab_variation(scene: SceneConfig, half_height_m: float) -> tuple[list[float], list[float]]:
    """The slabs' modulus factors and top offsets, checked (empty keys: 1 and 0 for each)."""
    n = len(scene.slab_materials)
    factors = list(scene.slab_modulus_factors) or [1.0] * n
    offsets = list(scene.slab_top_offsets_m) or [0.0] * n
    for key, values in (("slab_modulus_factors", factors), ("slab_top_offsets_m", offsets)):
        if len(values) != n:
            raise ValueError(
                f"scene: {key} has {len(values)} values for {n} slab_materials (give one each, "
                "or none)"
            )
    if min(factors) <= 0.0:
        raise ValueError(f"scene: slab_modulus_factors must be > 0, got {tuple(factors)}")
    if min(offsets) <= -2.0 * half_height_m:
        raise ValueError(
            f"scene: slab_top_offsets_m {tuple(offsets)} would sink a slab's top below the "
            f"table (the slabs are {2.0 * half_height_m:.3f} m high)"
        )
    return factors, offsets


class PhysicsWorld:
    """Owns one pybullet DIRECT client holding the scene and the robot under torque control.

    Args:
        robot: the loaded robot; its URDF is loaded into pybullet with the file's inertia.
        scene: the scene section (fixed step, gravity, geometry, friction).
        virtual_soft: apply no law to soft objects (their depth and normal are still reported,
            with zero force): the caller applies a rendered force instead (003 eq 14-15).
    """

    def __init__(self, robot: RobotModel, scene: SceneConfig, virtual_soft: bool = False) -> None:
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
        if scene.preset == "slabs":  # each slab's drawn modulus (the preset checked the keys)
            factors = _slab_variation(scene, self.layout.block_half_extents_m[2])[0]
            self._boxes = [
                (spec, m if f == 1.0 else replace(m, youngs_modulus_pa=f * m.youngs_modulus_pa))
                for (spec, m), f in zip(self._boxes, factors, strict=True)
            ]
        self.objects: dict[str, SceneObject] = {}
        self.laws: dict[str, ContactLaw] = {}
        self.virtual_soft = virtual_soft
        self.robot_body = -1
        self._tau_nm = np.zeros(robot.nq)
        self._pin_data = robot.model.createData()
        self.law_contacts: tuple[LawContact, ...] = ()
        self._law_vectors: dict[str, tuple[ContactLaw, npt.NDArray[np.float64]]] = {}
        # (q, qd) since the last step or reset (`joint_state`); zero joint accelerations.
        self._state: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None
        self._zero_qdd = np.zeros(robot.nq)
        # `contact()`'s closest points at the state after the last step, which is the state
        # the next step's laws query: the step reuses them instead of asking pybullet again.
        # Anything that moves or replaces a body between the two drops them.
        self._near: list[tuple[str, tuple[Any, ...]]] | None = None
        self.closest_queries = 0  # getClosestPoints sweeps over the objects (a counter for tests)
        self.closest_pair_queries = 0  # getClosestPoints calls (objects asked)
        # Each object's world bounding box (static objects: read once per placement).
        self._aabbs: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        _warm_kernel(scene.dt_s)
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
        for obj in self.objects.values():
            self._release_tool(obj.body)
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
        self._near = None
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
        self.laws.pop(name, None)
        self._aabbs.pop(name, None)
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
        self._near = None
        self._aabbs.pop(name, None)
        self.objects[name] = replace(obj, center_m=center)

    def remove_box(self, name: str) -> None:
        """Removes a box from the world (between steps)."""
        obj = self._object(name)
        p.removeBody(obj.body, physicsClientId=self.client)
        self._near = None
        del self.body_names[obj.body]
        del self.objects[name]
        del self.laws[name]
        self._aabbs.pop(name, None)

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
        """Friction from the material (for the robot's other links), the tool's contact law."""
        c = self.client
        p.changeDynamics(body, -1, lateralFriction=material.friction_coefficient, physicsClientId=c)
        name = self.body_names[body]
        self.laws[name] = law_for(
            material, self.robot.tool_radius_m, self.scene.soft_contact_depth_m
        )
        if self.robot_body >= 0:
            self._release_tool(body)

    def _release_tool(self, body: int) -> None:
        """Switches pybullet's response between the tool and `body` off: the law replaces it."""
        p.setCollisionFilterPair(
            self.robot_body, body, self.tool_link, -1, 0, physicsClientId=self.client
        )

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
        self._state = None
        self._near = None

    def joint_state(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Returns (q_rad, qd_rad_s), each (nq,), fresh arrays (read from pybullet once per
        state: the tick and the contact laws both ask between two steps)."""
        if self._state is None:
            states = p.getJointStates(
                self.robot_body, self.joint_indices, physicsClientId=self.client
            )
            self._state = (np.array([s[0] for s in states]), np.array([s[1] for s in states]))
        return self._state[0].copy(), self._state[1].copy()

    def apply_torques(self, tau_nm: npt.NDArray[np.float64]) -> None:
        """Commands joint torques for the next step."""
        self._tau_nm = np.asarray(tau_nm, dtype=float)
        p.setJointMotorControlArray(
            self.robot_body,
            self.joint_indices,
            p.TORQUE_CONTROL,
            forces=tau_nm.tolist(),
            physicsClientId=self.client,
        )

    def step(self, tool: Callable[[], ToolTerms] | None = None) -> None:
        """Advances the simulation by one fixed step of `scene.dt_s` (the contact laws' forces
        on the tool first; `tool` makes the slave's terms for them at the current state and
        torque, called only near contact; default: the world's own `tool_terms`)."""
        self.law_contacts = self._apply_contact_laws(tool)
        p.stepSimulation(physicsClientId=self.client)
        self._state = None
        self._near = None

    def _law_vector(self, name: str, law: ContactLaw) -> npt.NDArray[np.float64]:
        """The kernel's constants of `law` (kept per object; a replaced law is read again)."""
        kept = self._law_vectors.get(name)
        if kept is None or kept[0] is not law:
            kept = (law, _kernel.law_vector(law))
            self._law_vectors[name] = kept
        return kept[1]

    def _closest(self, max_distance_m: float) -> list[tuple[str, tuple[Any, ...]]]:
        """(object name, deepest closest point) of each object within `max_distance_m`."""
        self.closest_queries += 1
        out = []
        c, robot, tool = self.client, self.robot_body, self.tool_link
        tool_box = p.getAABB(robot, tool, physicsClientId=c) if AABB_PREFILTER else None
        reach = max_distance_m + _AABB_SLACK_M + _AABB_SLACK_SPEED_M_S * self.scene.dt_s
        for name, obj in self.objects.items():
            if tool_box is not None and _boxes_apart(tool_box, self._aabb(name, obj), reach):
                continue
            self.closest_pair_queries += 1
            pts = p.getClosestPoints(
                robot, obj.body, max_distance_m, linkIndexA=tool, physicsClientId=c
            )
            if pts:
                out.append((name, min(pts, key=lambda pt: pt[8])))
        return out

    def _aabb(self, name: str, obj: SceneObject) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The object's world bounding box, kept until it is moved, replaced or removed."""
        box = self._aabbs.get(name)
        if box is None:
            box = self._aabbs[name] = p.getAABB(obj.body, physicsClientId=self.client)
        return box

    def tool_terms(self) -> ToolTerms:
        """The slave's 6-D terms at the tool's centre for the current state and the commanded
        torque."""
        model, data, fid = self.robot.model, self._pin_data, self.robot.tool_frame_id
        q, qd = self.joint_state()
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        nle = pin.nonLinearEffects(model, data, q, qd)
        J = pin.computeFrameJacobian(model, data, q, fid, _LWA)
        MinvJT = np.linalg.solve(M, J.T)
        return ToolTerms(J @ MinvJT, J @ qd, MinvJT.T @ (self._tau_nm - nle))

    def _apply_contact_laws(self, make: Callable[[], ToolTerms] | None) -> tuple[LawContact, ...]:
        """The laws' forces for the coming step, applied to the tool link (see the module)."""
        near = self._closest(CONTACT_MARGIN_M) if self._near is None else self._near
        if not near:
            return ()
        tool = self.tool_terms() if make is None else make()
        if tool.velocity_m_s.shape[0] != 6:
            tool = self.tool_terms()  # the contact point needs the spin's terms too
        model, data, fid = self.robot.model, self._pin_data, self.robot.tool_frame_id
        q, qd = self.joint_state()
        dt = self.scene.dt_s
        pin.forwardKinematics(model, data, q, qd, self._zero_qdd)
        centre = pin.updateFramePlacement(model, data, fid).translation
        lin = pin.getFrameClassicalAcceleration(model, data, fid, _LWA)
        bias6 = lin.vector  # [linear; angular], as the twist (read once below: no copy)
        # Fresh float64 C arrays: the kernel's one compiled signature (a read-only or strided
        # array would make numba compile another one inside a tick).
        A6, v6 = np.array(tool.inverse_mass, dtype=float), np.array(tool.velocity_m_s, dtype=float)
        # The tool's velocity at the step's end without contact forces; each law's force is
        # added before the next object's (two objects touched at once share the stop).
        v6_free = v6 + dt * (tool.free_accel_m_s2 + bias6)
        out = []
        for name, pt in near:
            law = self.laws[name]
            if self.virtual_soft and law.model != "rigid":
                continue
            n = np.asarray(pt[7], dtype=float)  # on B (the object), pointing into the tool
            depth = -float(pt[8])
            mu = self.objects[name].material.friction_coefficient * self.scene.tool_friction
            r = np.asarray(pt[5], dtype=float) - centre  # on the tool's surface
            fn, friction, force, v6_next = _kernel.tool_contact(
                self._law_vector(name, law),
                mu,
                n,
                depth,
                r,
                A6,
                v6,
                v6_free,
                dt,
                CONTACT_SWEEPS,
                SLIP_SIGMA_M_S,
            )
            if fn <= 0.0:
                continue
            p.applyExternalForce(
                self.robot_body,
                self.tool_link,
                force.tolist(),
                list(pt[5]),  # on the tool's surface
                p.WORLD_FRAME,
                physicsClientId=self.client,
            )
            v6_free = v6_next
            out.append(LawContact(name, np.asarray(pt[6], dtype=float), n, fn, friction, depth))
        return tuple(out)

    def contact(self) -> ContactRecord:
        """Returns the tool's contact after the last step: the laws' force on the tool during
        it (the floor's from pybullet) and the depth and normal at its end."""
        points = p.getContactPoints(physicsClientId=self.client)
        floor = contact_from_points(points, self.robot_body, self.tool_link, self.body_names)
        laws = self.law_contacts
        # Queried with the laws' margin (the touching points are the same as with a zero one)
        # and kept for the next step, which asks at this same state.
        near = self._closest(CONTACT_MARGIN_M) if self._near is None else self._near
        self._near = near if REUSE_CLOSEST else None
        touching = [(name, pt) for name, pt in near if float(pt[8]) <= 0.0]
        if not laws and not touching:
            return floor
        return _record(laws, touching)

    def close(self) -> None:
        """Disconnects the pybullet client (idempotent)."""
        if self.client >= 0:
            p.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> PhysicsWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _boxes_apart(
    a: tuple[Sequence[float], Sequence[float]],
    b: tuple[Sequence[float], Sequence[float]],
    gap_m: float,
) -> bool:
    """Whether two (min, max) boxes are more than `gap_m` apart along some axis."""
    (a_lo, a_hi), (b_lo, b_hi) = a, b
    # Written out (no generator): it runs for every object on every sweep.
    return (
        b_lo[0] - a_hi[0] > gap_m
        or a_lo[0] - b_hi[0] > gap_m
        or b_lo[1] - a_hi[1] > gap_m
        or a_lo[1] - b_hi[1] > gap_m
        or b_lo[2] - a_hi[2] > gap_m
        or a_lo[2] - b_hi[2] > gap_m
    )


def _warm_kernel(dt_s: float) -> None:
    """Calls the contact kernel once (numba compiles it, or loads its cache, on a first call),
    so that no step waits for a compile."""
    law = np.array([1.0, 0.5, 1e6, 1e6, 0.1, 10.0, 1e4])
    z3, z6 = np.zeros(3), np.zeros(6)
    _kernel.tool_contact(
        law, 0.5, np.array([0.0, 0.0, 1.0]), 1e-4, z3, np.eye(6), z6, z6, dt_s, 1, 1e-3
    )


def _record(
    laws: tuple[LawContact, ...], touching: list[tuple[str, tuple[Any, ...]]]
) -> ContactRecord:
    """The contact record of the laws' contact, or else of the deepest touching point.

    Its arrays are made here and frozen: no caller's array is (the laws' ones are summed into
    new arrays), so a caller may reuse its buffers, and freezing is cheaper than copying.
    """
    if laws:
        body = max(laws, key=lambda lc: lc.normal_force_n).name
        # One pass, summed in the laws' order from zero as sum() did (the same floats).
        total: float = 0
        normal, point, friction = np.zeros(3), np.zeros(3), np.zeros(3)
        for lc in laws:
            total += lc.normal_force_n
            normal = normal + lc.normal_force_n * lc.normal_world
            point = point + lc.normal_force_n * lc.point_world_m
            friction = friction + lc.friction_world_n
        point = point / total
        # np.linalg.norm's own sqrt(x . x) for a vector, without its ~2 us of dispatch.
        magnitude = math.sqrt(float(normal.dot(normal)))
        normal = normal / magnitude
    else:
        body, pt = min(touching, key=lambda item: float(item[1][8]))
        point, normal = np.array(pt[6], dtype=float), np.array(pt[7], dtype=float)
        magnitude, friction = 0.0, np.zeros(3)
    for a in (point, normal, friction):
        a.setflags(write=False)  # cheaper than `a.flags.writeable = False`
    depth = max((-float(row[8]) for _, row in touching), default=0.0)
    return ContactRecord(
        in_contact=True,
        n_points=max(1, len(touching)),
        body=body,
        point_world_m=point,
        normal_world=normal,
        normal_force_n=magnitude,
        friction_force_world_n=friction,
        penetration_m=max(depth, 0.0),
    )


def solve_contact(
    law: ContactLaw,
    mu: float,
    normal_world: npt.NDArray[np.float64],
    depth_m: float,
    v_m_s: npt.NDArray[np.float64],
    v_free_m_s: npt.NDArray[np.float64],
    inverse_mass: npt.NDArray[np.float64],
    dt_s: float,
) -> tuple[float, npt.NDArray[np.float64]]:
    """The law's normal force and the Coulomb friction of one contact over the next step.

    The tool point's inverse mass couples the directions (a push along the normal also moves the
    tool sideways), so the two are solved together by Gauss-Seidel sweeps (projected, as Bullet's
    own solver): the normal force from the rate that includes the friction's share, the friction
    from the slip that includes the normal force's. The sweeps contract:
    |n A t|^2 < (n A n)(t A t).
    Friction against the slip *without* the normal force's share resisted a slip the normal force
    itself cancels: saturated at mu F_n on a tool standing still (seed001-curved: 18 N sideways).

    Args:
        law: the object's law. mu: the friction coefficient.
        normal_world: (3,) unit normal from the object into the tool.
        depth_m: the penetration at the step's start (< 0: a gap).
        v_m_s: (3,) the tool point's velocity now. v_free_m_s: (3,) at the step's end, no contact.
        inverse_mass: (3, 3) the tool point's inverse mass. dt_s: the step.

    Returns:
        (F_n >= 0, (3,) the friction force on the tool, normal to `normal_world`).
    """
    n = normal_world
    basis = np.vstack([n, _tangent_basis(n)])  # rows: n, t1, t2
    K = basis @ inverse_mass @ basis.T
    kn, kn1, kn2 = float(K[0, 0]), float(K[0, 1]), float(K[0, 2])
    k11, k12, k22 = float(K[1, 1]), 0.5 * float(K[1, 2] + K[2, 1]), float(K[2, 2])
    free = basis @ v_free_m_s
    free_n, free_1, free_2 = float(free[0]), float(free[1]), float(free[2])
    mass_n = 1.0 / kn
    rate = -float(v_m_s @ n)
    fn, f1, f2 = 0.0, 0.0, 0.0
    for _ in range(CONTACT_SWEEPS):
        # the normal's rate with the friction's share, the slip with the normal force's
        free_rate = -(free_n + dt_s * (kn1 * f1 + kn2 * f2))
        fn_new = implicit_normal_force_n(law, depth_m, rate, free_rate, mass_n, dt_s)
        g1 = g2 = 0.0
        if fn_new > 0.0 and mu > 0.0:
            limit = mu * fn_new
            g1, g2 = friction_in_plane_n(
                limit,
                free_1 + dt_s * kn1 * fn_new,
                free_2 + dt_s * kn2 * fn_new,
                dt_s * k11,
                dt_s * k12,
                dt_s * k22,
                SLIP_SIGMA_M_S / limit,
            )
        change = abs(fn_new - fn) + abs(g1 - f1) + abs(g2 - f2)
        fn, f1, f2 = fn_new, g1, g2
        if change <= 1e-6 * (1.0 + fn):  # N: far below the loop's resolution
            break
    friction = f1 * basis[1] + f2 * basis[2]
    return fn, friction


def tool_contact(
    law: ContactLaw,
    mu: float,
    normal_world: npt.NDArray[np.float64],
    depth_m: float,
    r_m: npt.NDArray[np.float64],
    inverse_mass6: npt.NDArray[np.float64],
    v6_m_s: npt.NDArray[np.float64],
    v6_free_m_s: npt.NDArray[np.float64],
    dt_s: float,
) -> tuple[float, npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """One contact of the world's step, in numpy: the reference `scene._contact_kernel`'s
    `tool_contact` (what the step runs) gives bit for bit.

    Args:
        law: the object's law. mu: the friction coefficient.
        normal_world: (3,) unit normal from the object into the tool.
        depth_m: the penetration at the step's start (< 0: a gap).
        r_m: (3,) the contact point on the tool's surface from the tool's centre.
        inverse_mass6: (6, 6) the tool's J M^-1 J^T. v6_m_s: (6,) its twist now.
        v6_free_m_s: (6,) its twist at the step's end without (this) contact force.
        dt_s: the step.

    Returns:
        (F_n, (3,) friction, (3,) force on the tool, (6,) the free end twist with the force in
        it; the input one when F_n <= 0).
    """
    A6, v6, v6_free, r, n = inverse_mass6, v6_m_s, v6_free_m_s, r_m, normal_world
    # The contact point's terms: v_c = v + w x r = S [v; w], S = [I, -[r]x].
    S = np.hstack([np.eye(3), -_skew(r)])
    w = v6[3:]
    A_c = S @ A6 @ S.T
    v_c = S @ v6
    # The point's own centripetal acceleration w x (w x r) is not in S's bias.
    v_c_free = S @ v6_free + dt_s * np.cross(w, np.cross(w, r))
    fn, friction = solve_contact(law, mu, n, depth_m, v_c, v_c_free, A_c, dt_s)
    force = fn * n + friction
    if fn <= 0.0:
        return fn, friction, force, v6_free
    return fn, friction, force, v6_free + dt_s * (A6 @ (S.T @ force))


def _skew(r: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """[r]x, the matrix of r x (.)."""
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def _tangent_basis(n: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(2, 3): two orthonormal directions normal to the unit `n`."""
    seed = np.array([1.0, 0.0, 0.0]) if abs(float(n[0])) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = seed - float(seed @ n) * n
    t1 /= math.sqrt(float(t1 @ t1))
    return np.vstack([t1, np.cross(n, t1)])
