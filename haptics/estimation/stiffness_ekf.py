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

from haptics.jit import kernel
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


@kernel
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


def _contact_terms(
    robot: RobotModel,
    data: pin.Data,
    q: npt.NDArray[np.float64],
    qd: npt.NDArray[np.float64],
    k: float,
    contact: ContactGeometry,
    delta: float,
) -> tuple[npt.NDArray[np.float64], float, npt.NDArray[np.float64]]:
    """The contact at X = [q, qd, k]: (Jn = n^T J_v (nq,), f_c, df_c/dX (2 nq + 1,))."""
    model, fid = robot.model, robot.tool_frame_id
    pin.computeJointJacobians(model, data, q)
    x = pin.updateFramePlacement(model, data, fid).translation
    J = pin.getFrameJacobian(model, data, fid, _LWA)
    return _contact_linearisation(J, x, contact.normal, contact.point_m, qd, k, delta)


@kernel
def _contact_linearisation(
    J: npt.NDArray[np.float64],
    x: npt.NDArray[np.float64],
    normal: npt.NDArray[np.float64],
    point: npt.NDArray[np.float64],
    qd: npt.NDArray[np.float64],
    k: float,
    delta: float,
) -> tuple[npt.NDArray[np.float64], float, npt.NDArray[np.float64]]:
    """`_contact_terms` from the tool's Jacobian J (6, nq) and centre x.

    The contact's joint torque is J^T n f_c = Jn f_c; its linearisation keeps the force's
    change, d(Jn f_c)/dX = Jn (x) df_c/dX (f_c dJn/dq is left out: it is of order f_c times
    the arm's reach, small beside k Jn Jn^T once k is in the hundreds of N/m).
    """
    Jn = normal @ J[:3]  # (nq,): n^T J_v
    f, dfdd, dfdv, dfdk = _contact_force(k, float((point - x) @ normal), float(Jn @ qd), delta)
    # d = (x_c - x) . n, so dd/dq = -Jn; xd_n = Jn . qd, so dxd_n/dqd = Jn.
    return Jn, f, np.concatenate((-dfdd * Jn, dfdv * Jn, np.array([dfdk])))


_DynamicsTerms = tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
    npt.NDArray[np.float64],
]


def _dynamics_terms(
    robot: RobotModel,
    data: pin.Data,
    x: npt.NDArray[np.float64],
    tau: npt.NDArray[np.float64],
    contact: ContactGeometry,
    delta: float,
) -> _DynamicsTerms:
    """What pinocchio gives at X = [q, qd, k] under tau and the contact's torque: (qdd, dqdd/dq,
    dqdd/dqd, M^-1 (upper triangle, as pinocchio fills it), Jn, df_c/dX)."""
    n = robot.nq
    q, qd = x[:n], x[n : 2 * n]
    Jn, f, df_dx = _contact_terms(robot, data, q, qd, float(x[-1]), contact, delta)
    pin.computeABADerivatives(robot.model, data, q, qd, tau + Jn * f)
    return data.ddq, data.ddq_dq, data.ddq_dv, data.Minv, Jn, df_dx


@kernel
def _semi_implicit(
    x: npt.NDArray[np.float64],
    ddq: npt.NDArray[np.float64],
    ddq_dq: npt.NDArray[np.float64],
    ddq_dv: npt.NDArray[np.float64],
    Minv_upper: npt.NDArray[np.float64],
    Jn: npt.NDArray[np.float64],
    df_dx: npt.NDArray[np.float64],
    h: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """000 eq 1-4 from X = [q, qd, k] and its `_dynamics_terms`: (X_+, G = d(qdd)/dX
    (nq, 2 nq + 1))."""
    n = ddq.shape[0]
    # The rigid-body part is ABA's; the contact torque Jn f_c adds M^-1 d(Jn f_c)/dX.
    Minv = np.triu(Minv_upper) + np.triu(Minv_upper, 1).T
    G = np.empty((n, 2 * n + 1))
    G[:, :n] = ddq_dq + Minv @ np.outer(Jn, df_dx[:n])
    G[:, n : 2 * n] = ddq_dv + Minv @ np.outer(Jn, df_dx[n : 2 * n])
    G[:, 2 * n] = Minv @ (Jn * df_dx[2 * n])
    qd_next = x[n : 2 * n] + h * ddq
    return np.concatenate((x[:n] + h * qd_next, qd_next, x[2 * n :])), G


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
    return _semi_implicit(x, *_dynamics_terms(robot, data, x, tau, contact, delta), h)[0]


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
    G = _semi_implicit(x, *_dynamics_terms(robot, data, x, tau, contact, delta), h)[1]
    return _transition(G, h)


@kernel
def _transition(G: npt.NDArray[np.float64], h: float) -> npt.NDArray[np.float64]:
    """`linearise`'s A from G = d(qdd)/dX = [G_q, G_qd, G_k]."""
    n = G.shape[0]
    eye = np.eye(n)
    G_q, G_qd, G_k = G[:, :n], G[:, n : 2 * n], G[:, 2 * n]
    A = np.zeros((2 * n + 1, 2 * n + 1))
    A[:n, :n] = eye + h * h * G_q
    A[:n, n : 2 * n] = h * (eye + h * G_qd)
    A[:n, 2 * n] = h * h * G_k
    A[n : 2 * n, :n] = h * G_q
    A[n : 2 * n, n : 2 * n] = eye + h * G_qd
    A[n : 2 * n, 2 * n] = h * G_k
    A[2 * n, 2 * n] = 1.0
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
    n, c = robot.nq, config
    mu = state.mu
    walk = c.k_walk * max(float(mu[-1]), c.k_min_n_per_m)
    terms = _dynamics_terms(robot, data, mu, tau_applied, contact, c.delta)
    prior, P = _predict(mu, state.sigma, *terms, h, c.q_std_rad**2, c.qd_std_rad_s**2, walk**2)
    # The observation at the predicted state: q and the contact's joint torque (eq 7).
    Jn, f, df_dx = _contact_terms(
        robot, data, prior[:n], prior[n : 2 * n], float(prior[-1]), contact, c.delta
    )
    obs_var = (c.obs_q_std_rad**2, c.obs_tau_std_nm**2)
    mu_new, sigma_new = _update(prior, P, Jn, f, df_dx, q_meas, tau_ext_meas, *obs_var)
    mu_new[-1] = min(max(float(mu_new[-1]), c.k_min_n_per_m), c.k_max_n_per_m)
    return EkfState(mu_new, sigma_new)


@kernel
def _predict(
    mu: npt.NDArray[np.float64],
    sigma: npt.NDArray[np.float64],
    ddq: npt.NDArray[np.float64],
    ddq_dq: npt.NDArray[np.float64],
    ddq_dv: npt.NDArray[np.float64],
    Minv_upper: npt.NDArray[np.float64],
    Jn: npt.NDArray[np.float64],
    df_dx: npt.NDArray[np.float64],
    h: float,
    q_var: float,
    qd_var: float,
    k_var: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The EKF's prediction from mu's `_dynamics_terms`: (the prior's mean, A sigma A^T + Q),
    Q diagonal with these variances on q, qd and k."""
    prior, G = _semi_implicit(mu, ddq, ddq_dq, ddq_dv, Minv_upper, Jn, df_dx, h)
    A = _transition(G, h)
    P = A @ sigma @ A.T
    n = ddq.shape[0]
    for i in range(n):
        P[i, i] += q_var
        P[n + i, n + i] += qd_var
    P[2 * n, 2 * n] += k_var
    return prior, P


@kernel
def _update(
    prior: npt.NDArray[np.float64],
    P: npt.NDArray[np.float64],
    Jn: npt.NDArray[np.float64],
    f: float,
    df_dx: npt.NDArray[np.float64],
    q_meas: npt.NDArray[np.float64],
    tau_ext_meas: npt.NDArray[np.float64],
    q_obs_var: float,
    tau_obs_var: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The EKF update with the observation h(X) = [q, Jn f_c] linearised at the prior: H is the
    identity on q above the rank-one Jn (x) df_c/dX; R is diagonal with these variances."""
    n = Jn.shape[0]
    obs_var = np.empty(2 * n)
    obs_var[:n] = q_obs_var
    obs_var[n:] = tau_obs_var
    H = np.zeros((2 * n, 2 * n + 1))
    for i in range(n):
        H[i, i] = 1.0
    H[n:] = np.outer(Jn, df_dx)
    innovation = np.concatenate((q_meas - prior[:n], tau_ext_meas - Jn * f))
    HP = H @ P
    S = HP @ H.T
    for i in range(2 * n):
        S[i, i] += obs_var[i]
    # The Kalman gain P H^T S^-1 (S and P symmetric). numba's solve gives the solution in
    # column order: made row-ordered, as numpy's is, the products below are numpy's, bit for bit.
    L = np.ascontiguousarray(np.linalg.solve(S, HP)).T
    mu = prior + L @ innovation
    I_LH = np.eye(2 * n + 1) - L @ H
    # Joseph form (stays symmetric and PSD); R is diagonal, so L R L^T = (L * diag R) L^T.
    return mu, I_LH @ P @ I_LH.T + (L * obs_var) @ L.T
