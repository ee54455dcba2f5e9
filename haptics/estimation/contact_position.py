"""Paper 000's contact position from the robot's own sensing (encoders and the F/T sensor).

000 names the contact position an output of its EKF (sec 1, Fig 2's "parameter estimation
obtains the contact position and contact stiffness"), but its state X = [q, qd, K] (eq 5-7) has
no slot for the surface: the position it uses is the tool's, x = J(q) q (eq 10) from the joint
positions the filter estimates (eq 7's H_q = [I, 0, 0], eq 8's posterior mean), i.e. where the
tool is while it presses. The spring of eq 3 / 9 needs more: where the undeformed surface is, so
that the depth is d = (x_c - x) . n. That is read here from the same sensors, not from the
simulator: the surface is where the tool's centre (eq 10 on the measured joints) was when the
measured force set in (linearly interpolated to zero force between the last reading below the
sensor's floor and the first above), the outward normal is the first force's direction. The
surface as one more EKF state would not do: a linear spring tracking a Hertz law (eq 11,
F ~ d^3/2) takes its local slope, 1.5 F / d, and so puts the surface a third of the depth too
deep (d - F / (1.5 F / d) = d / 3); at a constant hold the two are not separable at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from haptics.estimation.stiffness_ekf import ContactGeometry, EkfState
from scene.robots import RobotModel

# The force the F/T sensor must read before the contact counts as begun (its noise floor): below
# it a reading is taken as no contact.
ONSET_FORCE_N = 0.05


@dataclass(frozen=True)
class OnsetTracker:
    """The last reading before the contact: the tool's centre (3,) and the sensed force (3,)."""

    tool_m: npt.NDArray[np.float64] | None = None
    force_n: npt.NDArray[np.float64] | None = None


def tool_centre_m(
    robot: RobotModel, data: pin.Data, q: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """000 eq 10, x = J(q) q: the tool sphere's centre (3,) in the world at joint positions q."""
    pin.framesForwardKinematics(robot.model, data, q)
    return np.array(data.oMf[robot.tool_frame_id].translation, dtype=float)


def onset_height_m(before_m: float, before_n: float, after_m: float, after_n: float) -> float:
    """Where along the normal the force is zero, on the line through the last reading below the
    onset (height, normal force) and the first above it (the surface, for the tool's centre)."""
    if after_n <= before_n:
        return after_m
    return before_m + (after_m - before_m) * (0.0 - before_n) / (after_n - before_n)


def track_onset(
    tracker: OnsetTracker,
    tool_m: npt.NDArray[np.float64],
    force_world_n: npt.NDArray[np.float64],
    threshold_n: float = ONSET_FORCE_N,
    normal: npt.NDArray[np.float64] | None = None,
) -> tuple[OnsetTracker, ContactGeometry | None]:
    """One reading before the contact: the tracker for the next tick, and the contact's geometry
    once the sensed force passes `threshold_n` (None before).

    The geometry's normal is `normal` (unit, out of the surface) where given, else the first
    force's direction (on the tool: out of the surface); its point the tool's centre where the
    force set in (`onset_height_m` along that normal), the convention of `ContactGeometry`
    (d = (point - x) . n, x the tool's centre).
    """
    force = np.asarray(force_world_n, dtype=float)
    tool = np.asarray(tool_m, dtype=float)
    magnitude = float(np.linalg.norm(force))
    if magnitude <= threshold_n:
        return OnsetTracker(tool.copy(), force.copy()), None
    n = force / magnitude if normal is None else np.asarray(normal, dtype=float)
    after_m = float(tool @ n)
    after_n = float(force @ n) if normal is not None else magnitude
    height_m = after_m
    if tracker.tool_m is not None and tracker.force_n is not None:
        before_n = max(0.0, float(tracker.force_n @ n))
        height_m = onset_height_m(float(tracker.tool_m @ n), before_n, after_m, after_n)
    return OnsetTracker(), ContactGeometry(n, tool + (height_m - after_m) * n)


def contact_position_m(
    robot: RobotModel, data: pin.Data, state: EkfState, geometry: ContactGeometry
) -> npt.NDArray[np.float64]:
    """000's contact position: the tool sphere's point on the pressed surface, x = J(q) q (eq 10)
    at the EKF's joint estimate mu_q (eq 6-8), less the tool's radius along the normal."""
    q = state.mu[: robot.nq]
    return tool_centre_m(robot, data, q) - robot.tool_radius_m * geometry.normal
