"""The two slave robots: one `RobotModel` each, loaded from one URDF into pinocchio and pybullet."""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from scene._urdf_panda import panda_urdf_path
from scene._urdf_tx60l import TOOL_RADIUS_M as TOOL_RADIUS_M  # re-exported
from scene._urdf_tx60l import URDF_PATH as TX60L_URDF_PATH
from scene.config import RobotConfig
from scene.errors import RobotFileError, UnknownRobotError

TOOL_FRAME = "tool_sphere"


@dataclass(frozen=True)
class RobotSpec:
    """What the registry knows about a robot before loading it."""

    name: str
    title: str
    urdf_path: Callable[[], Path]
    flange_frame: str
    home_q: tuple[float, ...]
    # Null-space motion exists only for redundant arms (Panda: 7 joints for a 6-D task).


@dataclass(frozen=True)
class RobotModel:
    """A loaded robot: its pinocchio model, tool frame and limits (arrays are read-only).

    Attributes:
        nq: number of actuated joints (7 for the Panda, 6 for the TX60L).
        q_lower_rad, q_upper_rad, v_max_rad_s, tau_max_nm: (nq,) limits from the URDF.
        home_q_rad: (nq,) the pose where sessions start, tool pointing down.
        tool_frame_id: pinocchio frame id of the sphere centre (`tool_sphere`).
    """

    name: str
    title: str
    urdf_path: Path
    model: pin.Model
    joint_names: tuple[str, ...]
    tool_frame: str
    tool_frame_id: int
    flange_frame: str
    tool_radius_m: float
    q_lower_rad: npt.NDArray[np.float64]
    q_upper_rad: npt.NDArray[np.float64]
    v_max_rad_s: npt.NDArray[np.float64]
    tau_max_nm: npt.NDArray[np.float64]
    home_q_rad: npt.NDArray[np.float64]

    # Cached (in the instance dict, which a frozen dataclass allows): the tick asks for both a
    # few times, and each read through pinocchio's binding cost ~0.3 us.
    @functools.cached_property
    def nq(self) -> int:
        """Number of actuated joints."""
        return self.model.nq

    @functools.cached_property
    def redundant(self) -> bool:
        """True when the arm has more joints than the 6-D tool task."""
        return self.model.nv > 6


def tool_pose(robot: RobotModel, q_rad: npt.NDArray[np.float64]) -> pin.SE3:
    """T_world_tool: the tool-sphere frame at configuration `q_rad` (the base is the world)."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q_rad)
    return data.oMf[robot.tool_frame_id].copy()


def _readonly(values: npt.ArrayLike) -> npt.NDArray[np.float64]:
    out = np.array(values, dtype=float)
    out.flags.writeable = False
    return out


_SPECS: dict[str, RobotSpec] = {
    "panda": RobotSpec(
        name="panda",
        title="Franka Emika Panda (7-DoF, Gaz et al. 2019 inertials)",
        urdf_path=panda_urdf_path,
        flange_frame="panda_link8",
        home_q=(0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
    ),
    "tx60l": RobotSpec(
        name="tx60l",
        title="Staubli TX60L (6-DoF, primitive geometry)",
        urdf_path=lambda: TX60L_URDF_PATH,
        flange_frame="flange",
        # Elbow up, tool pointing down: 0.3 + 1.6 + 1.2416 = pi about y. J2 needs ~25 N m of
        # its 47 N m here, well away from the horizontal-arm pose that would exceed it.
        home_q=(0.0, 0.3, 1.6, 0.0, 1.2415926535897932, 0.0),
    ),
}
ROBOT_NAMES: tuple[str, ...] = tuple(_SPECS)


def robot_spec(name: str) -> RobotSpec:
    """Returns the registry entry for `name`, or raises `UnknownRobotError` naming it."""
    try:
        return _SPECS[name]
    except KeyError:
        raise UnknownRobotError(
            f"unknown robot {name!r}; available robots: {', '.join(ROBOT_NAMES)}"
        ) from None


def _check_urdf(path: Path) -> None:
    """Raises `RobotFileError` naming the file when it is missing or not XML."""
    if not path.is_file():
        raise RobotFileError(f"robot URDF not found: {path}")
    try:
        ET.parse(path)
    except ET.ParseError as err:
        raise RobotFileError(f"robot URDF {path} is not valid XML: {err}") from err


def load_robot(config: RobotConfig) -> RobotModel:
    """Loads the robot named in `config` into pinocchio.

    Args:
        config: the robot section; `urdf_path`, when set, replaces the built-in URDF.

    Returns:
        The loaded model with limits and the tool frame resolved.

    Raises:
        UnknownRobotError: the name is not in the registry.
        RobotFileError: the URDF is missing, malformed, or lacks the tool frame.
    """
    spec = robot_spec(config.name)
    path = Path(config.urdf_path) if config.urdf_path else spec.urdf_path()
    _check_urdf(path)
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as err:
        raise RobotFileError(f"pinocchio could not build a model from {path}: {err}") from err
    if not model.existFrame(TOOL_FRAME):
        raise RobotFileError(f"robot URDF {path} has no link named {TOOL_FRAME!r} (the tool)")
    if model.nq != len(spec.home_q):
        raise RobotFileError(
            f"robot URDF {path} has {model.nq} joints; {spec.name} expects {len(spec.home_q)}"
        )
    return RobotModel(
        name=spec.name,
        title=spec.title,
        urdf_path=path,
        model=model,
        joint_names=tuple(model.names[1:]),
        tool_frame=TOOL_FRAME,
        tool_frame_id=model.getFrameId(TOOL_FRAME),
        flange_frame=spec.flange_frame,
        tool_radius_m=TOOL_RADIUS_M,
        q_lower_rad=_readonly(model.lowerPositionLimit),
        q_upper_rad=_readonly(model.upperPositionLimit),
        v_max_rad_s=_readonly(model.velocityLimit),
        tau_max_nm=_readonly(model.effortLimit),
        home_q_rad=_readonly(spec.home_q),
    )
