"""Contact-stiffness estimation with an EKF over semi-implicit robot dynamics (paper 000 eq 1-8).

State X = [q, qd, k] (000: K; here the stiffness along the contact normal, the one component a
single contact makes observable). The contact is a spring-damper along the outward normal n at
the contact point x_c: f_c = k d - delta sqrt(k) xd_n with d = (x_c - x) . n the penetration and
xd_n = n . x_dot, clamped at >= 0 (it pushes, never pulls). Dynamics, semi-implicit (eq 2-4):

    qd_+ = qd + h M^-1 (tau - C qd - g + J^T n f_c),   q_+ = q + h qd_+,   k_+ = k.

Its linearisation (eq 5) uses pinocchio's analytic ABA derivatives for the rigid-body part and
the contact's own terms for the rest; 000's printed eq 5 leaves out d(qdd)/d(qd) (the I blocks
where h Gamma_qd belongs), which the contact damping and the Coriolis terms make non-zero, so
it is kept here. Observations (eq 7): the joint positions and the external joint torque
J^T n f_c (a joint-torque sensor, or the sensorless estimate of paper 001). The update is the
standard EKF (000 eq 8 prints a garbled form of it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from scene.robots import RobotModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class ContactGeometry:
    """Where the contact is: the outward normal (3,) and a point of the surface (3,)."""

    normal: npt.NDArray[np.float64]
    point_m: npt.NDArray[np.float64]


@dataclass(frozen=True)
class EkfConfig:
    """The filter's noise model and prior.

    Args:
        delta: the damping coefficient of f_c (c = delta sqrt(k)), sqrt(kg).
        k0_n_per_m, k0_std_n_per_m: the prior on the stiffness.
        q_std_rad, qd_std_rad_s: process noise per tick on q and qd.
        k_walk: the stiffness's random walk per tick, relative to its estimate.
        obs_q_std_rad: encoder noise; obs_tau_std_nm: the external-torque measurement's.
        k_min_n_per_m, k_max_n_per_m: the estimate is kept between these. Past ~1e7 N/m
            (rigid contact) the semi-implicit prediction at 1 ms goes unstable (h^2 k / m > 1)
            and the filter diverges.
    """

    delta: float = 0.5
    k0_n_per_m: float = 1.0e4
    k0_std_n_per_m: float = 1.0e4
    q_std_rad: float = 1e-6
    qd_std_rad_s: float = 1e-3
    k_walk: float = 1e-3
    obs_q_std_rad: float = 1e-5
    obs_tau_std_nm: float = 0.05
    k_min_n_per_m: float = 10.0
    k_max_n_per_m: float = 1e7


def _contact_force(
    k: float, d: float, xd_n: float, delta: float
) -> tuple[float, float, float, float]:
    """(f_c, df/dd, df/dxd_n, df/dk) of the clamped spring-damper; all zero when not pressing."""
    root = math.sqrt(max(k, 0.0))
    f = k * d - delta * root * xd_n
    if d <= 0.0 or f <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    dfdk = d - (0.5 * delta / root) * xd_n if root > 0.0 else d
    return f, k, -delta * root, dfdk


@dataclass(frozen=True)
class _Terms:
    """What one evaluation at (q, qd, k) gives: the step and its derivatives."""

    q_next: npt.NDArray[np.float64]
    qd_next: npt.NDArray[np.float64]
    tau_ext: npt.NDArray[np.float64]
    dqdd_dq: npt.NDArray[np.float64]
    dqdd_dqd: npt.NDArray[np.float64]
    dqdd_dk: npt.NDArray[np.float64]
    dtau_dq: npt.NDArray[np.float64]
    dtau_dqd: npt.NDArray[np.float64]
    dtau_dk: npt.NDArray[np.float64]


def _evaluate(
    robot: RobotModel,
    data: pin.Data,
    q: npt.NDArray[np.float64],
    qd: npt.NDArray[np.float64],
    k: float,
    tau: npt.NDArray[np.float64],
    contact: ContactGeometry,
    delta: float,
    h: float,
) -> _Terms:
    model, fid = robot.model, robot.tool_frame_id
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
    n = contact.normal
    x = data.oMf[fid].translation
    Jn = n @ J  # (nq,): n^T J_v
    d = float((contact.point_m - x) @ n)
    f, dfdd, dfdv, dfdk = _contact_force(k, d, float(Jn @ qd), delta)
    tau_ext = Jn * f  # J^T n f_c
    pin.computeABADerivatives(model, data, q, qd, tau + tau_ext)
    qdd = data.ddq.copy()
    Minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
    # The contact torque's own derivatives (the rigid-body part is in ABA's): d = -Jn . dq.
    dtau_dq = np.outer(Jn, -dfdd * Jn)
    dtau_dqd = np.outer(Jn, dfdv * Jn)
    dtau_dk = Jn * dfdk
    qd_next = qd + h * qdd
    return _Terms(
        q_next=q + h * qd_next,
        qd_next=qd_next,
        tau_ext=tau_ext,
        dqdd_dq=data.ddq_dq.copy() + Minv @ dtau_dq,
        dqdd_dqd=data.ddq_dv.copy() + Minv @ dtau_dqd,
        dqdd_dk=Minv @ dtau_dk,
        dtau_dq=dtau_dq,
        dtau_dqd=dtau_dqd,
        dtau_dk=dtau_dk,
    )


def impedance_force_n(
    mass_kg: float,
    stiffness_n_per_m: float,
    delta: float,
    x_err_m: float,
    xd_err_m_s: float,
    xdd_err_m_s2: float = 0.0,
) -> float:
    """000 eq 9: F_p = M x~'' + K_+ x~ + delta sqrt(K_+) x~' along one axis, with the estimated
    stiffness K_+ (the impedance the EKF's estimate implies for a position error x~)."""
    return (
        mass_kg * xdd_err_m_s2
        + stiffness_n_per_m * x_err_m
        + delta * math.sqrt(max(stiffness_n_per_m, 0.0)) * xd_err_m_s
    )


def semi_implicit_step(
    robot: RobotModel,
    data: pin.Data,
    x: npt.NDArray[np.float64],
    tau: npt.NDArray[np.float64],
    contact: ContactGeometry,
    delta: float,
    h: float,
) -> npt.NDArray[np.float64]:
    """000 eq 1-4: X_+ = f(X, tau) for X = [q, qd, k] (2 nq + 1,)."""
    n = robot.nq
    t = _evaluate(robot, data, x[:n], x[n : 2 * n], float(x[-1]), tau, contact, delta, h)
    return np.concatenate([t.q_next, t.qd_next, [x[-1]]])


def linearise(
    robot: RobotModel,
    data: pin.Data,
    x: npt.NDArray[np.float64],
    tau: npt.NDArray[np.float64],
    contact: ContactGeometry,
    delta: float,
    h: float,
) -> npt.NDArray[np.float64]:
    """000 eq 5: A = df/dX, (2 nq + 1, 2 nq + 1), with the qd blocks eq 5 leaves out.

    A = [[I + h^2 G_q, h (I + h G_qd), h^2 G_k],
         [h G_q,       I + h G_qd,     h G_k  ],
         [0,           0,              1      ]]   with G_y = d(qdd)/dy.
    """
    n = robot.nq
    t = _evaluate(robot, data, x[:n], x[n : 2 * n], float(x[-1]), tau, contact, delta, h)
    return _transition(t, n, h)


def _transition(t: _Terms, n: int, h: float) -> npt.NDArray[np.float64]:
    eye = np.eye(n)
    A = np.zeros((2 * n + 1, 2 * n + 1))
    A[:n, :n] = eye + h * h * t.dqdd_dq
    A[:n, n : 2 * n] = h * (eye + h * t.dqdd_dqd)
    A[:n, -1] = h * h * t.dqdd_dk
    A[n : 2 * n, :n] = h * t.dqdd_dq
    A[n : 2 * n, n : 2 * n] = eye + h * t.dqdd_dqd
    A[n : 2 * n, -1] = h * t.dqdd_dk
    A[-1, -1] = 1.0
    return A


@dataclass(frozen=True)
class EkfState:
    """The posterior N(mu, sigma) over X = [q, qd, k] (000 eq 6)."""

    mu: npt.NDArray[np.float64]
    sigma: npt.NDArray[np.float64]

    @property
    def stiffness_n_per_m(self) -> float:
        """The stiffness estimate."""
        return float(self.mu[-1])

    @property
    def stiffness_std_n_per_m(self) -> float:
        """Its standard deviation."""
        return float(math.sqrt(max(self.sigma[-1, -1], 0.0)))


def ekf_init(
    q: npt.NDArray[np.float64], qd: npt.NDArray[np.float64], config: EkfConfig
) -> EkfState:
    """The prior: the measured joint state and the stiffness prior."""
    n = q.shape[0]
    mu = np.concatenate([q, qd, [config.k0_n_per_m]])
    var = np.concatenate(
        [np.full(n, config.obs_q_std_rad**2), np.full(n, 1e-4), [config.k0_std_n_per_m**2]]
    )
    return EkfState(mu, np.diag(var))


def ekf_step(
    state: EkfState,
    robot: RobotModel,
    data: pin.Data,
    tau_applied: npt.NDArray[np.float64],
    q_meas: npt.NDArray[np.float64],
    tau_ext_meas: npt.NDArray[np.float64],
    contact: ContactGeometry,
    config: EkfConfig,
    h: float,
) -> EkfState:
    """One predict (with the tick's applied torque) and update (with the next measurements).

    Args:
        state: the posterior at the tick's start.
        robot, data: the model and a pinocchio scratch.
        tau_applied: (nq,) the joint torque applied during the tick (what the links got).
        q_meas: (nq,) the joint positions measured at the tick's end.
        tau_ext_meas: (nq,) the external joint torque measured at the tick's end.
        contact: the contact's normal and point.
        config: the filter's settings.
        h: the tick.

    Returns:
        The posterior at the tick's end.
    """
    n = robot.nq
    mu, sigma = state.mu, state.sigma
    t = _evaluate(
        robot, data, mu[:n], mu[n : 2 * n], float(mu[-1]), tau_applied, contact, config.delta, h
    )
    A = _transition(t, n, h)
    prior = np.concatenate([t.q_next, t.qd_next, [mu[-1]]])
    walk = config.k_walk * max(float(mu[-1]), config.k_min_n_per_m)
    Q = np.concatenate(
        [np.full(n, config.q_std_rad**2), np.full(n, config.qd_std_rad_s**2), [walk**2]]
    )
    P = A @ sigma @ A.T + np.diag(Q)
    # The observation at the predicted state: q and the contact's joint torque (eq 7).
    o = _evaluate(
        robot,
        data,
        prior[:n],
        prior[n : 2 * n],
        float(prior[-1]),
        tau_applied,
        contact,
        config.delta,
        h,
    )
    H = np.zeros((2 * n, 2 * n + 1))
    H[:n, :n] = np.eye(n)
    H[n:, :n] = o.dtau_dq
    H[n:, n : 2 * n] = o.dtau_dqd
    H[n:, -1] = o.dtau_dk
    R = np.diag(
        np.concatenate([np.full(n, config.obs_q_std_rad**2), np.full(n, config.obs_tau_std_nm**2)])
    )
    innovation = np.concatenate([q_meas - prior[:n], tau_ext_meas - o.tau_ext])
    S = H @ P @ H.T + R
    L = np.linalg.solve(S, H @ P).T  # Kalman gain P H^T S^-1 (S and P symmetric)
    mu_new = prior + L @ innovation
    mu_new[-1] = min(max(float(mu_new[-1]), config.k_min_n_per_m), config.k_max_n_per_m)
    I_LH = np.eye(2 * n + 1) - L @ H
    sigma_new = I_LH @ P @ I_LH.T + L @ R @ L.T  # Joseph form: stays symmetric and PSD
    return EkfState(mu_new, sigma_new)
