"""`Session.step(dt)`: the whole loop body, the same in every mode (bench, tests, replay, UI)."""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, cast

import numpy as np
import numpy.typing as npt

from haptics.dynamics import SlaveDynamics, slave_dynamics
from haptics.estimation.sensorless import DriveSimulation
from haptics.flexible_joint import FlexibleDrive
from haptics.renderer import HapticRenderer, RendererParams, RenderInput, RenderOutput
from scene.config import CONTACT_SURFACES
from scene.contact import ContactRecord
from scene.frozen import fast_init
from scene.materials import Material, UnknownMaterialError, get_material
from scene.robots import RobotModel, load_robot, tool_pose
from scene.world import PhysicsWorld, ToolTerms
from teleop.config import Config
from teleop.control.faults import FADE_S, FaultState, fade_tick, hold_tick, on_gap
from teleop.control.hybrid import (
    HybridState,
    check_hybrid,
    ik_step,
    joint_position_control,
    outer_step,
)
from teleop.control.impedance import (
    ControlOutput,
    ImpedanceGains,
    cartesian_impedance,
    eq6_bracket,
)
from teleop.control.safety import cap_contact_depth, enforce_joint_limits, joint_limits
from teleop.events import (
    AddObstacle,
    Clutch,
    Event,
    Hold,
    MoveObject,
    SetFriction,
    SetMaterial,
    Stall,
)
from teleop.master.device import (
    DeviceState,
    MasterState,
    apply_feedback,
    device_step,
    read_master,
)
from teleop.master.filters import motion_filter
from teleop.master.mapping import FixedMapping, map_step, mapping_init
from teleop.master.sources import MasterSource, press_slide_path
from teleop.network.link import (
    LinkState,
    NetworkSnapshot,
    check_session_scheme,
    link_active,
    link_snapshot,
    master_tick,
    send_feedback,
    slave_tick,
)

if TYPE_CHECKING:
    from haptics.estimation.recognition import SurfaceGuess, SurfaceRecognizer
    from scene.haptic_surface import HapticSurface
    from teleop.control.force_laws import ContactEstimator

__all__ = ["FADE_S", "LIMIT_NAMES", "STAGE_NAMES", "Session", "StepSnapshot"]

STAGE_NAMES: tuple[str, ...] = (
    "read_master",
    "filter",
    "map",
    "control",
    "physics",
    "contact",
    "render",
    "publish",
)


_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False
# What the safety limits count, in `StepSnapshot.limit_hits` order: ticks x joints in a joint
# margin, over a speed limit, clamped at an effort limit; ticks the target was clipped to the
# workspace box; ticks the contact-force cap moved the target.
LIMIT_NAMES: tuple[str, ...] = ("joint_position", "joint_velocity", "torque", "box", "force_cap")


@fast_init
@dataclass(frozen=True)
class StepSnapshot:
    """What one tick produced; immutable, safe to hand to another thread.

    Joint and tool quantities are those the controller saw at the start of the tick; `contact`
    is read after the physics step. Master quantities are in the master frame (world-aligned,
    origin at the workspace centre).
    """

    step: int
    t_s: float
    # what the source gave (may be non-finite: it is then refused)
    raw_target_m: npt.NDArray[np.float64]
    master_target_m: npt.NDArray[np.float64]  # the last valid operator target
    handle_m: npt.NDArray[np.float64]  # the device handle (= target for a kinematic master)
    filtered_target_m: npt.NDArray[np.float64]
    slave_target_world_m: npt.NDArray[np.float64]
    q_rad: npt.NDArray[np.float64]
    qd_rad_s: npt.NDArray[np.float64]
    tau_nm: npt.NDArray[np.float64]
    tool_world_m: npt.NDArray[np.float64]
    tool_velocity_world_m_s: npt.NDArray[np.float64]
    contact: ContactRecord
    render: RenderOutput
    master_velocity_m_s: npt.NDArray[np.float64]
    feedback_force_n: npt.NDArray[np.float64]
    feedback_clamped: bool
    clutched: bool
    held: bool
    rejected_targets: int
    torque_saturations: int
    events: tuple[Event, ...] = ()
    # With haptics.sensorless: the estimated external force on the tool (001 eq 1-8); with the
    # hybrid force controller: its predicted normal (into the surface) and amendment e.
    estimated_force_world_n: npt.NDArray[np.float64] = field(default_factory=lambda: _ZERO3)
    predicted_normal: npt.NDArray[np.float64] = field(default_factory=lambda: _ZERO3)
    amendment_m: float = 0.0
    # With the "mpc" or "gape" force law: the EKF's contact stiffness and its SD (000; nan
    # before the first contact).
    stiffness_n_per_m: float = float("nan")
    stiffness_std_n_per_m: float = float("nan")
    # With teleop.recognition: the live classifier's latest guess of the material touched (002).
    surface_guess: SurfaceGuess | None = None
    # Faults (stalls) and safety limits: whether the slave holds after a fault, how many there
    # were, how far the master still is from where the fault held it, the limits' counters.
    faulted: bool = False
    faults: int = 0
    resume_distance_m: float = 0.0
    # the pose to return to
    fault_master_m: npt.NDArray[np.float64] = field(default_factory=lambda: _ZERO3)
    # The latest fault's tier ("late_tick", "hold", "reanchor"; "" before any) and the faults
    # counted per tier, in that order (teleop/control/faults.py).
    fault_tier: str = ""
    faults_by_tier: tuple[int, int, int] = (0, 0, 0)
    limit_hits: tuple[int, ...] = (0, 0, 0, 0, 0)
    # With teleop.network or a bilateral scheme other than "pf" (issue 22): both ports' energy
    # ledgers, the slave's drift, the force the handle felt, the channels' counters.
    network: NetworkSnapshot | None = None


def _raw_array(raw: object) -> npt.NDArray[np.float64]:
    """The source's raw target as floats for the record (NaN where it was not even numeric)."""
    try:
        return np.array(raw, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return np.full(3, np.nan)


def _vec3(a: npt.NDArray[np.float64]) -> tuple[float, float, float]:
    """A 3-vector as floats (the link's pure functions take tuples)."""
    x, y, z = a.tolist()
    return (float(x), float(y), float(z))


def _frozen(a: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    a.setflags(write=False)  # half the cost of `a.flags.writeable = False` (no flags object)
    return a


class Session:
    """One teleoperation session: owns the physics world and runs the loop body.

    Args:
        config: the whole configuration (each stage reads only its own section).
        source: the operator's input; default the standard scripted press-and-slide path.
        robot: an already loaded robot (saves reloading it); default loads `config.robot`.
        rescan: with `scene.contact_surface = "scan"`: "sync" rescans when the scene changes
            (headless, deterministic); "manual" leaves it to the owner (the engine's worker).
    """

    def __init__(
        self,
        config: Config,
        source: MasterSource | None = None,
        robot: RobotModel | None = None,
        rescan: str = "sync",
    ) -> None:
        self.config = config
        self.robot = robot if robot is not None else load_robot(config.robot)
        self.dt_s = config.scene.dt_s
        teleop = config.teleop
        # Everything that can refuse the configuration runs before the pybullet client exists.
        self._gains = ImpedanceGains.from_config(teleop.controller)
        self._k_translation = self._gains.stiffness[:3].copy()  # the force cap's stiffness
        self._hybrid: HybridState | None = None
        # The stiffness EKF and the MPC's solver, for the "mpc" and "gape" force laws.
        self.contact_estimator: ContactEstimator | None = None
        sensorless = config.haptics.sensorless
        self._safety = teleop.safety
        r = self.robot
        self._joint_limits = joint_limits(
            r.q_lower_rad,
            r.q_upper_rad,
            r.v_max_rad_s,
            r.tau_max_nm,
            teleop.safety.joint_margin_rad,
        )
        if teleop.controller.mode == "hybrid_force":
            hybrid = teleop.controller.hybrid
            check_hybrid(hybrid, self.dt_s)
            if hybrid.desired_force_n > self._safety.max_contact_force_n:
                raise ValueError(
                    f"teleop.controller.hybrid: desired_force_n={hybrid.desired_force_n} is over "
                    f"teleop.safety.max_contact_force_n={self._safety.max_contact_force_n}"
                )
            if hybrid.force_source == "estimated" and not sensorless.enabled:
                raise ValueError(
                    "teleop.controller.hybrid: force_source='estimated' needs "
                    "haptics.sensorless.enabled = true (or force_source = 'sensor')"
                )
            self._hybrid = HybridState(q_d=self.robot.home_q_rad.copy())
            self._period_ticks = round(hybrid.period_s / self.dt_s)
            self._ik_data = self.robot.model.createData()
            if hybrid.force_law != "impedance":
                from haptics.estimation.stiffness_ekf import EkfConfig
                from teleop.control.force_laws import ContactEstimator, MpcConfig

                self.contact_estimator = ContactEstimator(
                    self.robot, MpcConfig(), EkfConfig(k_walk=0.01), hybrid.joint_bandwidth_hz
                )
        self._tau_prev: npt.NDArray[np.float64] | None = None
        # The master-slave link (issue 22): None wires them directly, as before the network.
        self._network, self._bilateral = teleop.network, teleop.bilateral
        self._link: LinkState | None = None
        if link_active(self._network, self._bilateral):
            check_session_scheme(self._bilateral)
            self._link = LinkState()
        self.recognizer: SurfaceRecognizer | None = None
        if teleop.recognition.model_path:
            # Imported here: sessions without recognition never load catboost.
            from haptics.estimation.recognition import SurfaceRecognizer
            from haptics.estimation.surface_model import load_model

            self.recognizer = SurfaceRecognizer(
                load_model(teleop.recognition.model_path), self.dt_s, teleop.recognition.period_s
            )
        self.drive = (
            DriveSimulation(sensorless, self.robot.tau_max_nm, self.dt_s)
            if sensorless.enabled
            else None
        )
        self._estimated = _ZERO3
        flexible = teleop.flexible_joint
        self._flexible = (
            FlexibleDrive(flexible, r.model, r.home_q_rad, np.zeros(r.nq), self.dt_s)
            if flexible.enabled
            else None
        )
        (_, self._filter_step), self._filter = motion_filter(teleop.filter, self.dt_s)
        self.source = source or press_slide_path(teleop.script, config.scene.clearance_m)
        self._data = self.robot.model.createData()
        self._master = MasterState(target_m=np.zeros(3))
        self._device = DeviceState()
        self._previous_target_m: npt.NDArray[np.float64] | None = None
        self._mapping_state = mapping_init()
        # The mapping anchors the master origin at the tool's home pose.
        T_world_home = tool_pose(self.robot, self.robot.home_q_rad)
        self.mapping = FixedMapping(
            anchor_world_m=T_world_home.translation.copy(),
            R_world_tool=T_world_home.rotation.copy(),
        )
        if config.scene.contact_surface not in CONTACT_SURFACES:
            raise ValueError(
                f"scene: contact_surface={config.scene.contact_surface!r}; use one of "
                f"{', '.join(CONTACT_SURFACES)}"
            )
        self.world = PhysicsWorld(self.robot, config.scene, config.haptics.virtual_object)
        # 003 eq 14-15: with haptics.virtual_object, last tick's rendered soft contact force on
        # the tool, applied to the slave this tick as J^T f.
        self._virtual_force_n: npt.NDArray[np.float64] | None = None
        self.surface: HapticSurface | None = None
        try:
            if config.scene.contact_surface != "simulation":
                # Imported here: open3d takes 0.6 s to import, and simulation sessions (the
                # default, the bench) never need it.
                from scene.haptic_surface import HapticSurface

                self.surface = HapticSurface(
                    self.world, config.scene, self.robot.tool_radius_m, rescan
                )
            self.renderer = HapticRenderer(
                RendererParams.build(
                    config.haptics,
                    self.world.materials(),
                    self.robot.tool_radius_m,
                    self.dt_s,
                    config.scene.soft_contact_depth_m,
                )
            )
        except Exception:
            self.world.close()
            raise
        self._sensed: ContactRecord | None = None
        self._pending: deque[Event] = deque()
        self._applied: tuple[Event, ...] = ()  # applied by apply_events, reported by step
        self._clutch = False
        self._held = False
        # The tiered fault policy (teleop/control/faults.py): a late tick dips the feedback, a
        # longer gap holds like `Hold` until the master is back near where the fault caught it
        # (or re-anchors after reanchor_after_s); its gain is the feedback's fade.
        self._faults = FaultState()
        self.faults = 0
        self._last_master_m: npt.NDArray[np.float64] | None = None
        self._resume_distance_m = 0.0
        self.limit_hits = [0] * len(LIMIT_NAMES)
        self.step_index = 0
        self.scene_version = 0  # scene changes applied (obstacles, materials)
        self.torque_saturations = 0
        # Per-stage cost of the last tick, in ns; the runners copy it out after each step.
        self.stage_ns = np.zeros(len(STAGE_NAMES), dtype=np.int64)
        self._warm_kernels()

    def _warm_kernels(self) -> None:
        """Runs the tick's compiled kernels once at home (numba compiles them, or loads its
        cache, on a first call), so that no tick ever waits for a compile."""
        r = self.robot
        q, qd = r.home_q_rad.copy(), np.zeros(r.nq)
        dyn = slave_dynamics(r, self._data, q, qd)
        control = cartesian_impedance(
            r, dyn, dyn.p_world_tool, self.mapping.R_world_tool, self._gains, self.dt_s
        )
        enforce_joint_limits(control.tau_nm, q, qd, self._joint_limits, self._safety)
        eq6_bracket(r, self._data, dyn, control, control.tau_nm, self.dt_s)

    @property
    def t_s(self) -> float:
        """Simulated time at the start of the next tick (step count times the fixed step)."""
        return self.step_index * self.dt_s

    def command(self, event: Event) -> None:
        """Records intent (clutch, material change, obstacle); the next tick applies it."""
        self._pending.append(event)

    def apply_events(self) -> None:
        """Applies queued events now (before `step`), so that a bad one raises here, naming it,
        and is dropped, while the tick itself still runs (the engine relies on this)."""
        try:
            self._applied += self._apply_events()
        except ValueError:
            self._pending.clear()
            raise

    def _apply_events(self) -> tuple[Event, ...]:
        """Applies queued events at the start of a tick; a bad one raises, naming it."""
        if not self._pending:
            return ()
        applied = []
        scene_changed = False
        while self._pending:
            event = self._pending.popleft()
            if isinstance(event, Clutch):
                self._clutch = event.engaged
            elif isinstance(event, Hold):
                self._held = event.engaged
            elif isinstance(event, SetMaterial):
                material = get_material(event.material, self.config.scene.material_set)
                self.world.set_material(event.object, material)
                scene_changed = True
            elif isinstance(event, SetFriction):
                if not (math.isfinite(event.mu) and event.mu >= 0):
                    raise ValueError(f"friction: mu must be >= 0, got {event.mu}")
                current = self.world.materials().get(event.object)
                if current is None:
                    raise ValueError(f"friction: no object named {event.object!r}")
                self.world.set_material(
                    event.object, replace(current, friction_coefficient=float(event.mu))
                )
                scene_changed = True
            elif isinstance(event, AddObstacle):
                material = get_material(event.material, self.config.scene.material_set)
                half = cast("tuple[float, float, float]", tuple(0.5 * s for s in event.size_m))
                self.world.add_box(event.name, event.center_m, half, material)
                scene_changed = True
            elif isinstance(event, MoveObject):
                self.world.move_box(event.object, event.center_m)
                scene_changed = True
            elif isinstance(event, Stall):
                self._faults = on_gap(
                    self._faults, event.gap_s, self._last_master_m, self._safety.hold_gap_s
                )
                self.faults += 1
            else:
                raise ValueError(f"session: unknown event {event!r}")
            applied.append(event)
        if scene_changed:
            self.scene_version += 1
            self.renderer.update_materials(self.world.materials())
            if self.surface is not None:
                self.surface.scene_changed()
        return tuple(applied)

    def step(self, dt_s: float) -> StepSnapshot:
        """Runs one tick of the loop body.

        Args:
            dt_s: the tick's length; it must equal the scene's fixed step (simulated time never
                follows the wall clock).

        Returns:
            The tick's snapshot.
        """
        if dt_s != self.dt_s and not math.isclose(dt_s, self.dt_s, rel_tol=1e-9):
            raise ValueError(f"session: dt_s={dt_s} but the physics step is fixed at {self.dt_s}")
        clock = time.perf_counter_ns
        stage = self.stage_ns
        t_s = self.t_s
        dt = self.dt_s
        t0 = clock()
        events, self._applied = self._applied + self._apply_events(), ()
        # 1. read the master: the operator's target (non-finite ones refused, the last valid one
        #    held), then the device handle pulled toward it and pushed by last tick's feedback
        raw = self.source.target_m(t_s)
        master = read_master(self._master, raw)
        previous = self._previous_target_m
        # A kinematic handle takes the target's velocity too, but only the device integrates it.
        target_velocity = _ZERO3 if previous is None else (master.target_m - previous) * (1.0 / dt)
        self._previous_target_m = master.target_m
        link = self._link
        felt = master.feedback_force_n
        if link is not None:
            # The master side: the feedback that came back over the channel (through the
            # master port's passivity controller) pushes the handle.
            link, felt_v = master_tick(
                link, self._network, self._bilateral, t_s, _vec3(self._device.velocity_m_s), dt
            )
            felt = np.array(felt_v)
        self._device = device_step(
            self._device,
            self.config.teleop.master,
            master.target_m,
            target_velocity,
            felt,
            dt,
        )
        handle = self._device.position_m
        master_side = handle
        if link is not None:
            # The slave side: the set-point from the handle positions that arrived.
            link = slave_tick(
                link,
                self._network,
                self._bilateral,
                t_s,
                _vec3(handle),
                _vec3(self._device.velocity_m_s),
                dt,
            )
            master_side = np.array(link.slave.set_point_m)
        t1 = clock()
        # 2. filter master motion
        self._filter, filtered = self._filter_step(
            self._filter, master_side, self.config.teleop.filter, dt
        )
        t2 = clock()
        # 3. map master -> slave target (scale, clutch, offset, box, speed limits)
        filtered = np.asarray(filtered, dtype=float)
        faulted = self._faults.holding
        if faulted:
            self._fault_step(filtered)
            faulted = self._faults.holding
        self._mapping_state, target = map_step(
            self._mapping_state,
            self.mapping,
            self.config.teleop.mapping,
            filtered,
            self._clutch or self._held or faulted,
            dt,
        )
        self._last_master_m = filtered
        hits = self.limit_hits
        if self._mapping_state.clipped:
            hits[3] += 1
        t3 = clock()
        # 4. slave controller -> joint torques (the dynamics terms are shared with the renderer)
        q, qd = self.world.joint_state()
        dyn = slave_dynamics(self.robot, self._data, q, qd)
        if self._hybrid is None:
            sensed = self._sensed
            if sensed is not None and sensed.in_contact:
                # The force cap: the target no deeper than max_contact_force / k_n.
                target, capped = cap_contact_depth(
                    target,
                    dyn.p_world_tool,
                    sensed.normal_world,
                    self._k_translation,
                    self._safety.max_contact_force_n,
                )
                hits[4] += capped
            control = cartesian_impedance(
                self.robot, dyn, target, self.mapping.R_world_tool, self._gains, dt
            )
        else:
            control = self._hybrid_control(dyn, target)
        limited = enforce_joint_limits(control.tau_nm, q, qd, self._joint_limits, self._safety)
        tau = limited.tau_nm
        hits[0] += limited.position_hits
        hits[1] += limited.velocity_hits
        hits[2] += limited.torque_hits + control.saturated_joints
        if self._hybrid is not None:
            self._tau_prev = tau  # the EKF sees the torque the arm got
        tau_link = tau if self.drive is None else self.drive.link_torque(tau, dyn)
        if self._flexible is not None:  # 003 eq 16's flexible joints: the motors drive springs
            tau_link = self._flexible.link_torque(tau_link, q, qd)
        if self._virtual_force_n is not None:
            tau_link = tau_link + dyn.J[:3].T @ self._virtual_force_n
        self.world.apply_torques(tau_link)
        t4 = clock()
        # 5. physics step
        # The contact laws' 6-D terms (the contact point's velocity has the tool's spin in it)
        # from this tick's dynamics: no second pinocchio pass in the world.
        self.world.step(
            lambda: ToolTerms(dyn.A, dyn.v_world_tool, dyn.MinvJT.T @ (tau_link - dyn.nle))
        )
        t5 = clock()
        # 6. contact (pybullet's: points, normal, penetration, forces), or the tool proxy on a
        #    surface index with pybullet's forces as the slave's sensing
        contact = self.world.contact()
        self._sensed = contact
        if self.drive is not None:
            # The tick's currents and its end velocity: the sensorless estimate (001).
            self._estimated = self.drive.estimate(self.world.joint_state()[1]).force_world_n
        if self.surface is not None:
            # The tool's centre after the step, to first order (the step moved it by v dt).
            goal = dyn.p_world_tool + dt * dyn.v_world_tool[:3]
            contact = self.surface.contact(contact, goal)
        t6 = clock()
        # 7. contact force model, friction and feedback shaping
        # The renderer's passivity port: the handle's velocity, or over a network the slave
        # side's set-point velocity (all it knows of the master).
        master_velocity = (
            self._device.velocity_m_s if link is None else np.array(link.slave.set_velocity_m_s)
        )
        render = self.renderer.step(
            RenderInput(
                dyn,
                # 003 eq 6's bracket only feeds the rigid model, in contact; free ticks pass the
                # law's own (the renderer then only checks it is finite): ~11 us saved a tick.
                eq6_bracket(self.robot, self._data, dyn, control, tau, dt)
                if contact.in_contact
                else control.tau_task_nm,
                contact,
                master_velocity,
                t_s,
            )
        )
        if self.config.haptics.virtual_object:
            soft = render.model in ("hertz", "kelvin_voigt")
            self._virtual_force_n = render.contact_force_n if soft else None
        fb = render.feedback_force_n
        faults = self._faults
        if self._held or faults.holding or faults.dipping or faults.gain < 1.0:
            faults = self._faults = fade_tick(faults, self._held, dt)
            fb = fb * faults.gain
        t7 = clock()
        # 8. apply to the master (the device feels it next tick), publish the snapshot
        self._master = apply_feedback(master, fb)
        network = None
        if link is not None:
            link = self._link = send_feedback(link, self._network, t_s, _vec3(fb), self._bilateral)
            network = link_snapshot(link, _vec3(felt))
        guess = None if self.recognizer is None else self._recognize(dyn, contact)
        self.torque_saturations += control.saturated_joints
        snapshot = StepSnapshot(
            step=self.step_index,
            t_s=t_s,
            raw_target_m=_frozen(_raw_array(raw)),
            master_target_m=_frozen(master.target_m.copy()),
            handle_m=_frozen(handle.copy()),
            filtered_target_m=_frozen(np.array(filtered, dtype=float)),
            slave_target_world_m=_frozen(target.copy()),
            q_rad=_frozen(q),
            qd_rad_s=_frozen(qd),
            tau_nm=_frozen(tau),
            tool_world_m=_frozen(dyn.p_world_tool),
            tool_velocity_world_m_s=_frozen(dyn.v_world_tool[:3]),
            contact=contact,
            render=render,
            master_velocity_m_s=_frozen(master_velocity.copy()),
            feedback_force_n=_frozen(np.array(fb, dtype=float)),
            feedback_clamped=render.clamped,
            clutched=self._clutch,
            held=self._held,
            rejected_targets=master.rejected_targets,
            torque_saturations=self.torque_saturations,
            events=events,
            # Without the drives it is the read-only zero vector: no copy to make.
            estimated_force_world_n=(
                _ZERO3 if self.drive is None else _frozen(np.array(self._estimated, dtype=float))
            ),
            predicted_normal=_ZERO3 if self._hybrid is None else _frozen(self._hybrid.s_n.copy()),
            amendment_m=0.0 if self._hybrid is None else self._hybrid.e_m,
            surface_guess=guess,
            faulted=faults.holding,
            faults=self.faults,
            resume_distance_m=self._resume_distance_m,
            fault_master_m=(_ZERO3 if faults.anchor_m is None else _frozen(faults.anchor_m.copy())),
            fault_tier=faults.tier,
            faults_by_tier=(faults.late_ticks, faults.holds, faults.reanchors),
            limit_hits=tuple(hits),
            network=network,
            **self._stiffness(),
        )
        self.step_index += 1
        t8 = clock()
        stage[0], stage[1], stage[2], stage[3] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
        stage[4], stage[5], stage[6], stage[7] = t5 - t4, t6 - t5, t7 - t6, t8 - t7
        return snapshot

    def model_material(self, body: str) -> Material:
        """The material the controllers' models read for the object `body`: the catalogue's
        entry of its name (000's predefined Table 2), not the one the simulation runs.

        A run of seed 000 draws each slab's modulus (`scene.slab_modulus_factors`): the drawn
        value is the simulation's truth, which CFE's Hertz model and the MPC's must not be
        handed (the EKF estimates the stiffness; the models know only the predefined material).
        A ramp's blend of two materials carries its target's name, so the models read the
        target's entry; a name with no entry in the material set is read as it is.

        Raises:
            KeyError: no object is named `body`.
        """
        truth = self.world.objects[body].material  # once a period: no dict of every object
        try:
            return get_material(truth.name, self.config.scene.material_set)
        except UnknownMaterialError:
            return truth

    def _fault_step(self, master_m: npt.NDArray[np.float64]) -> None:
        """While a hold-tier fault holds: the mapping clutched at the pre-fault master pose;
        released once the feedback has faded out and the master is back near that pose, or
        re-anchored on the time-out (the mapping's clutch release keeps the slave where it held).
        """
        faults = self._faults
        anchor = master_m if faults.anchor_m is None else faults.anchor_m
        state = self._mapping_state
        if state.target_m is not None and not state.clutched:
            # Clutched at the pre-fault master: the held target is where that master put it.
            self._mapping_state = replace(state, clutched=True, master_at_clutch_m=anchor)
        safety = self._safety
        self._faults, self._resume_distance_m = hold_tick(
            faults, master_m, safety.resume_distance_m, safety.reanchor_after_s, self.dt_s
        )

    def _recognize(self, dyn: SlaveDynamics, contact: ContactRecord) -> SurfaceGuess:
        """Feeds the tick's contact to the live classifier (its slip: the tool's velocity
        along the surface)."""
        assert self.recognizer is not None
        v = dyn.v_world_tool[:3]
        n = contact.normal_world
        slip = float(np.linalg.norm(v - (v @ n) * n)) if contact.in_contact else 0.0
        friction = float(np.linalg.norm(contact.friction_force_world_n))
        return self.recognizer.observe(self.step_index, contact.normal_force_n, friction, slip)

    def _stiffness(self) -> dict[str, float]:
        """The EKF's stiffness estimate for the snapshot (nan without one)."""
        estimator = self.contact_estimator
        if estimator is None or estimator.state is None:
            return {}
        return {
            "stiffness_n_per_m": estimator.state.stiffness_n_per_m,
            "stiffness_std_n_per_m": estimator.state.stiffness_std_n_per_m,
        }

    def _hybrid_control(
        self, dyn: SlaveDynamics, reference_m: npt.NDArray[np.float64]
    ) -> ControlOutput:
        """001's controller: the outer loop every period, the joint position loop every tick.

        The force it controls is the sensorless estimate, or the simulation's contact force
        (`force_source = "sensor"`), both from the previous tick, as a real controller has them.
        """
        h = self._hybrid
        assert h is not None
        cfg = self.config.teleop.controller.hybrid
        estimator = self.contact_estimator
        if estimator is not None:
            estimator.update(dyn, self._tau_prev, self._sensed, self.dt_s, h.s_n)
        if h.tick % self._period_ticks == 0:
            sensed = self._sensed.force_world_n if self._sensed is not None else _ZERO3
            on_robot = self._estimated if cfg.force_source == "estimated" else sensed
            law_input = None
            if estimator is not None:
                body = self._sensed.body if self._sensed is not None else ""
                material = self.model_material(body) if body else None
                law_input = estimator.law_input(
                    dyn, self._sensed, h.s_n, material, cfg.desired_force_n
                )
            h = outer_step(
                h,
                cfg,
                reference_m,
                dyn,
                -np.asarray(on_robot),
                self.robot.tool_radius_m,
                law_input,
                None if estimator is None else estimator.mpc,
            )
            assert h.x_d_m is not None and h.R_d is not None  # outer_step sets both demands
            q_d = ik_step(
                self.robot,
                self._ik_data,
                h.q_d if h.q_d is not None else dyn.q,
                h.x_d_m,
                h.R_d,
                cfg.ik_damping,
            )
            h = replace(h, q_d=q_d)
        self._hybrid = replace(h, tick=h.tick + 1)
        assert h.q_d is not None
        control = joint_position_control(self.robot, dyn, h.q_d, cfg)
        self._tau_prev = control.tau_nm
        return control

    def close(self) -> None:
        """Releases the physics world."""
        self.world.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
