"""`Session.step(dt)`: the whole loop body, the same in every mode (bench, tests, replay, UI)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from haptics.dynamics import slave_dynamics
from haptics.renderer import HapticRenderer, RendererParams, RenderInput, RenderOutput
from scene.contact import ContactRecord
from scene.materials import get_material
from scene.robots import RobotModel, load_robot, tool_pose
from scene.world import PhysicsWorld
from teleop.config import Config
from teleop.control import ImpedanceGains, cartesian_impedance
from teleop.filters import sliding_average_init, sliding_average_step
from teleop.mapping import FixedMapping, map_to_slave
from teleop.master import MasterSource, MasterState, apply_feedback, press_slide_path, read_master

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


@dataclass(frozen=True)
class StepSnapshot:
    """What one tick produced; immutable, safe to hand to another thread.

    Joint and tool quantities are those the controller saw at the start of the tick; `contact`
    is read after the physics step.
    """

    step: int
    t_s: float
    master_target_m: np.ndarray
    filtered_target_m: np.ndarray
    slave_target_world_m: np.ndarray
    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    tau_nm: np.ndarray
    tool_world_m: np.ndarray
    tool_velocity_world_m_s: np.ndarray
    contact: ContactRecord
    render: RenderOutput
    master_velocity_m_s: np.ndarray
    feedback_force_n: np.ndarray
    feedback_clamped: bool
    rejected_targets: int
    torque_saturations: int


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class Session:
    """One teleoperation session: owns the physics world and runs the loop body.

    Args:
        config: the whole configuration (each stage reads only its own section).
        source: the operator's input; default the standard scripted press-and-slide path.
        robot: an already loaded robot (saves reloading it); default loads `config.robot`.
    """

    def __init__(
        self,
        config: Config,
        source: MasterSource | None = None,
        robot: RobotModel | None = None,
    ) -> None:
        self.config = config
        self.robot = robot if robot is not None else load_robot(config.robot)
        self.dt_s = config.scene.dt_s
        # Everything that can refuse the configuration runs before the pybullet client exists.
        self._gains = ImpedanceGains.from_config(config.teleop.controller)
        self._filter = sliding_average_init(config.teleop.filter.window)
        material = get_material(config.scene.block_material, config.scene.material_set)
        self.renderer = HapticRenderer(
            RendererParams.build(
                config.haptics,
                material,
                self.robot.tool_radius_m,
                self.dt_s,
                config.scene.soft_contact_depth_m,
            )
        )
        self._previous_master_m: np.ndarray | None = None
        self.source = source or press_slide_path(config.teleop.script, config.scene.clearance_m)
        self._data = self.robot.model.createData()
        self._master = MasterState(target_m=np.zeros(3))
        # The mapping anchors the master origin at the tool's home pose.
        T_world_home = tool_pose(self.robot, self.robot.home_q_rad)
        self.mapping = FixedMapping(
            anchor_world_m=T_world_home.translation.copy(),
            R_world_tool=T_world_home.rotation.copy(),
            scale=config.teleop.mapping.scale,
        )
        self.world = PhysicsWorld(self.robot, config.scene)
        self.step_index = 0
        self.torque_saturations = 0
        # Per-stage cost of the last tick, in ns; the runners copy it out after each step.
        self.stage_ns = np.zeros(len(STAGE_NAMES), dtype=np.int64)

    @property
    def t_s(self) -> float:
        """Simulated time at the start of the next tick (step count times the fixed step)."""
        return self.step_index * self.dt_s

    def step(self, dt_s: float) -> StepSnapshot:
        """Runs one tick of the loop body.

        Args:
            dt_s: the tick's length; it must equal the scene's fixed step (simulated time never
                follows the wall clock).

        Returns:
            The tick's snapshot.
        """
        if not math.isclose(dt_s, self.dt_s, rel_tol=1e-9):
            raise ValueError(f"session: dt_s={dt_s} but the physics step is fixed at {self.dt_s}")
        clock = time.perf_counter_ns
        stage = self.stage_ns
        t_s = self.t_s
        t0 = clock()
        # 1. read the master (non-finite targets are refused and the last valid one held)
        master = read_master(self._master, self.source.target_m(t_s))
        t1 = clock()
        # 2. filter master motion
        self._filter, filtered = sliding_average_step(self._filter, master.target_m)
        t2 = clock()
        # 3. map master -> slave target
        target = map_to_slave(self.mapping, filtered)
        t3 = clock()
        # 4. slave controller -> joint torques (the dynamics terms are shared with the renderer)
        q, qd = self.world.joint_state()
        dyn = slave_dynamics(self.robot, self._data, q, qd)
        control = cartesian_impedance(
            self.robot, dyn, target, self.mapping.R_world_tool, self._gains, self.dt_s
        )
        self.world.apply_torques(control.tau_nm)
        t4 = clock()
        # 5. physics step
        self.world.step()
        t5 = clock()
        # 6. contact force (pybullet's rigid contact, normal and friction)
        contact = self.world.contact()
        t6 = clock()
        # 7. contact force model, friction and feedback shaping
        previous = self._previous_master_m if self._previous_master_m is not None else filtered
        master_velocity = (filtered - previous) / self.dt_s
        self._previous_master_m = filtered
        render = self.renderer.step(
            RenderInput(dyn, control.tau_task_nm, contact, master_velocity, t_s)
        )
        fb = render.feedback_force_n
        t7 = clock()
        # 8. apply to the master, publish the snapshot
        self._master = apply_feedback(master, fb)
        self.torque_saturations += control.saturated_joints
        snapshot = StepSnapshot(
            step=self.step_index,
            t_s=t_s,
            master_target_m=_frozen(master.target_m.copy()),
            filtered_target_m=_frozen(filtered),
            slave_target_world_m=_frozen(target),
            q_rad=_frozen(q),
            qd_rad_s=_frozen(qd),
            tau_nm=_frozen(control.tau_nm),
            tool_world_m=_frozen(dyn.p_world_tool),
            tool_velocity_world_m_s=_frozen(dyn.v_world_tool[:3]),
            contact=contact,
            render=render,
            master_velocity_m_s=_frozen(master_velocity),
            feedback_force_n=_frozen(np.array(fb, dtype=float)),
            feedback_clamped=render.clamped,
            rejected_targets=master.rejected_targets,
            torque_saturations=self.torque_saturations,
        )
        self.step_index += 1
        t8 = clock()
        stage[0], stage[1], stage[2], stage[3] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
        stage[4], stage[5], stage[6], stage[7] = t5 - t4, t6 - t5, t7 - t6, t8 - t7
        return snapshot

    def close(self) -> None:
        """Releases the physics world."""
        self.world.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
