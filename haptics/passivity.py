"""Time-domain passivity observer and controller on the master port (Ryu, Kwon and Hannaford).

Sign convention: the device applies `force_n` to the operator's hand, which moves with
`velocity_m_s`. The power the operator puts into the rendered environment is -f . v; the
observer integrates it. A passive environment never has a negative balance; when the balance
goes negative the environment has generated energy, and the controller adds a damper
f -> f - alpha v with alpha = -E / (|v|^2 dt), which dissipates exactly that excess.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from haptics.jit import Vec3, kernel
from scene.frozen import fast_init

# Below this hand speed the damper cannot act (alpha would blow up).
MIN_SPEED_M_S = 1e-6


@fast_init
@dataclass(frozen=True)
class PassivityState:
    """Attributes:
    energy_j: the observer's balance, energy absorbed by the environment so far (J).
    dissipated_j: energy the controller's damper has removed so far (J).
    active_ticks: ticks on which the controller acted.
    """

    energy_j: float = 0.0
    dissipated_j: float = 0.0
    active_ticks: int = 0


def passivity_step(
    state: PassivityState,
    force_n: npt.NDArray[np.float64],
    velocity_m_s: npt.NDArray[np.float64],
    dt_s: float,
    control: bool,
    min_speed_m_s: float = MIN_SPEED_M_S,
) -> tuple[PassivityState, npt.NDArray[np.float64], float]:
    """Observes the port energy for one tick and, if `control`, damps a negative balance.

    Args:
        state: the observer's state.
        force_n: (3,) force the device is about to apply to the hand.
        velocity_m_s: (3,) the hand's velocity this tick.
        dt_s: the tick length.
        control: whether the controller may modify the force (else only observe).
        min_speed_m_s: below this speed the damper cannot act (alpha would blow up).

    Returns:
        (new state, (3,) force to apply, alpha in N s/m).
    """
    fx, fy, fz = force_n.tolist()
    vx, vy, vz = velocity_m_s.tolist()
    damped_n, alpha, balance = passivity_port(
        (fx, fy, fz),
        (vx, vy, vz),
        float(dt_s),
        bool(control),
        (state.energy_j, state.dissipated_j, state.active_ticks),
        float(min_speed_m_s),
    )
    new = PassivityState(*balance)
    if new.active_ticks == state.active_ticks:  # the damper did not act: the force as it came
        return new, force_n, alpha
    return new, np.array(damped_n), alpha


# PassivityState as floats for the kernels: (energy_j, dissipated_j, active_ticks).
Balance = tuple[float, float, int]


@kernel
def passivity_port(
    force_n: Vec3,
    velocity_m_s: Vec3,
    dt_s: float,
    control: bool,
    balance: Balance,
    min_speed_m_s: float,
) -> tuple[Vec3, float, Balance]:
    """`passivity_step` on floats: (force to apply, alpha, new balance); the one observer and
    controller, which the renderer's chain runs too."""
    fx, fy, fz = force_n
    vx, vy, vz = velocity_m_s
    energy_j, dissipated_j, active_ticks = balance
    power_in = -(fx * vx + fy * vy + fz * vz)
    energy = energy_j + power_in * dt_s
    speed2 = vx * vx + vy * vy + vz * vz
    if not control or energy >= 0.0 or speed2 < min_speed_m_s * min_speed_m_s:
        return force_n, 0.0, (energy, dissipated_j, active_ticks)
    alpha = -energy / (speed2 * dt_s)
    dissipated = alpha * speed2 * dt_s  # = -energy: the balance returns to zero
    damped = (fx - alpha * vx, fy - alpha * vy, fz - alpha * vz)
    return damped, alpha, (0.0, dissipated_j + dissipated, active_ticks + 1)
