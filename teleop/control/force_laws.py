"""Force laws for the hybrid controller's normal amendment: 000's MPC and its two baselines.

Each law turns the measurements of one outer period into the depth e of the demand below the
reference along the normal (the hybrid controller then executes x_d = x_r + e n_in):

- "mpc" (000 eq 15-16, as a linear MPC solved as a QP by OSQP, the documented alternative to
  CasADi + IPOPT): over a horizon of N periods, the force F_j = F_{j-1} + lam (k_eff (e_j - e0)
  - F_{j-1}) predicted with the EKF's stiffness k (in series with the inner loop's own), costs on
  force error, demand speed and the depth the stiffness implies for F_d, hard bounds
  F_j <= F_max (eq 16's force constraint), |e_j - e_{j-1}| <= v_max T and e_j >= e0 - 2 mm.
- "gape" (000 sec 4.2.2 (ii), "gaussian process estimation"): the EKF's contact position and
  stiffness give the variable impedance (the depth's gain scheduled by 1/k_eff, k_eff the
  estimate in series with the inner loop) and the force loop closes on the *measured* normal
  force: e += (T / tau) (F_d - F) / k_eff.
- "cfe" (000 sec 4.2.2 (i), "contact force estimation + position control"): force control along
  the normal with the Hertz model (eq 11) of the material under the tool as the contact's
  kinematics: the measured force maps to a depth d(F) = (F / K)^(2/3) + F / k_loop (Hertz, in
  series with the inner loop) and the demand moves by (T / tau) (d(F_d) - d(F)); impedance along
  the path (the hybrid controller's tangential reference).

Every law reads the same sensor (the F/T force along the normal) at the same outer period.
The list of laws ("impedance" is 001's, in teleop/control/hybrid.py) is `teleop.config.FORCE_LAWS`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import osqp
from scipy import sparse

from haptics.estimation.contact_position import ONSET_FORCE_N, OnsetTracker, track_onset
from haptics.estimation.stiffness_ekf import (
    ContactGeometry,
    ekf_init,
    ekf_step,
    impedance_force_n,
)
from haptics.jit import kernel
from scene.contact_laws import hertz_gain, hertz_tangent_n_per_m

if TYPE_CHECKING:
    from haptics.dynamics import SlaveDynamics
    from haptics.estimation.stiffness_ekf import EkfConfig, EkfState
    from scene.contact import ContactRecord
    from scene.materials import Material
    from scene.robots import RobotModel

_SOLVED = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
# A plan stopped by the iteration cap is used only this close to feasible (N or m per row).
_MAX_PRIMAL_RESIDUAL = 1e-4
# Damping in J_v^+ = J_v^T (J_v J_v^T + damping)^-1: bounded at a singular pose.
_DAMPING_3 = 1e-9 * np.eye(3)
_DAMPING_3.flags.writeable = False


@dataclass(frozen=True)
class MpcConfig:
    """The MPC's horizon, weights and bounds.

    Args:
        horizon: N, periods predicted.
        force_weight: Q_f, per N^2.
        speed_weight: Q_w, per (m/s)^2 of the demand.
        position_weight: Q_p, per m^2 off the depth k implies for F_d.
        max_force_n: F_max (eq 16), hard.
        max_speed_m_s: the demand's speed bound, hard.
        lag_bandwidth_hz: the force follows the demand through the inner loop as a first-order
            lag of this bandwidth ("lag").
        inner_loop_model: "lag", or "second_order": the prediction is the inner joint loop it
            commands (a second-order loop of `loop_bandwidth_hz` and `loop_damping_ratio`
            along the normal, stiffness k_loop = m w^2) against the contact's spring k (the EKF's),
            discretised exactly over the period, started from the measured force (F / k) and
            the depth's rate.
        loop_bandwidth_hz, loop_damping_ratio: that loop's.
        model_stiffness_cap_n_per_m: k in the second-order model is at most this (a rigid
            contact's 1e7 N/m would make the model ring at ~300 Hz, which the plant does not).
        disturbance_gain: offset-free MPC: a constant force disturbance d added to the
            prediction, d += gain (F - F_predicted) each period (0: off); reset to 0 while the
            sensor reads no force.
        disturbance_limit_share: |d| <= this share of F_d.
        rigid_above_cap: the second-order model takes a k above the cap as rigid (the tool held
            on the surface, the force the loop's spring at once) instead of as the cap's spring,
            which lags the plant's instant response and rang at the speed bound on wood.
        model_stiffness: the second-order model's contact stiffness: "ekf" (the EKF's), or
            "hertz": eq 11's tangent for the material under the tool at the measured force
            (the Hertz model CFE reads; the EKF's where no material is known yet). "hertz"
            crossed worse (15 N wood|gel 4.5 vs 1.1 N, 5 N sponge SD 0.80 vs 0.36 N, seed 0):
            past an edge the tool presses the rigid corner and the next slab at once, the
            sensor names the slab carrying more force, and the slab's law is the wrong model
            there, where the EKF's estimate of what the tool feels is not. Or "stiffer": the
            stiffer of the EKF's and that tangent (issue 18): a model softer than the plant
            makes the plan overshoot each step (it rang at the speed bound, 2 <-> 6 N, rolling
            off the wood's corner, where the EKF, its surface anchored, read the held force's
            1 mm sink as a 5-10 kN/m spring), a stiffer one only slows it; where the two
            disagree the model takes the stiffer.
        depth_rate_source: the model's initial depth rate: "tool" (the tool's speed along the
            normal), or "force", the force's own rate over k across the period (the MPC's own
            samples): at an edge the surface moves under the tool (it rolls off the wood's
            corner at ~5 mm/s), whose speed is then no compression rate: the first step past
            the corner predicted 5.1 N from it and got 2.3 N. "force" lags half a period: on a
            plant that is exactly the model it leaves a small ring a static press does not have
            (+-0.03 N at 1e4 N/m, +-0.2 N at 1e5). Measured and not kept (BENCHMARKS.md, issue
            18): the rate over the last tick, which reads pybullet's one-tick contact spikes at
            the edges (5 N runs 0-3 wood|gel 4.0 / 1.5 / 3.1 / 5.7 N), and the chosen stiffness
            x 1.5 (the tangent over the secant the EKF's spring reads).
        material_memory_periods: the Hertz law the model reads is the stiffest of the materials
            named within this many periods (0: the one named now): past an edge the tool
            presses both slabs for 35-50 ms and the sensor names the one carrying more, the
            soft one while the rigid corner still carries part.
        surface_rate_gain: the second-order model's surface moves over the horizon at a rate
            estimated from its own surface estimates (e0 - loop error - F / k, eq 14's force
            estimate) across periods, low-passed with this share a period (0: the surface
            stands still), the demand leading it by the loop's lag 2 zeta v / w. Only a
            receding surface is followed (rolling off an edge, the corner falls away under the
            tool: 15 N, the foam's corner into the sponge, F_z fell 15 -> 10 N over 18 mm while
            the stiff model read each drop as a few micrometres), at most
            `max_surface_rate_m_s`, and not by the rigid model (rolling off the wood's corner
            the drift carried on past the step onto the gel: 5 N, 2.3-6.8 N); reset off the
            surface and when the model's stiffness changes 2x (its F / k jumps).
        max_surface_rate_m_s: the rate's ceiling.
    """

    horizon: int = 10
    force_weight: float = 1.0
    speed_weight: float = 2e-3
    position_weight: float = 0.0
    max_force_n: float = 25.0
    max_speed_m_s: float = 0.02
    lag_bandwidth_hz: float = 8.0
    inner_loop_model: str = "lag"
    loop_bandwidth_hz: float = 15.0
    loop_damping_ratio: float = 1.0
    model_stiffness_cap_n_per_m: float = 2.0e5
    disturbance_gain: float = 0.0
    disturbance_limit_share: float = 0.25
    rigid_above_cap: bool = True
    model_stiffness: str = "ekf"
    depth_rate_source: str = "tool"
    material_memory_periods: int = 0
    surface_rate_gain: float = 0.0
    max_surface_rate_m_s: float = 0.05

    def __post_init__(self) -> None:
        if self.model_stiffness not in ("ekf", "hertz", "stiffer"):
            raise ValueError(
                f"MpcConfig.model_stiffness {self.model_stiffness!r}: ekf, hertz or stiffer"
            )
        if self.depth_rate_source not in ("tool", "force"):
            raise ValueError(
                f"MpcConfig.depth_rate_source {self.depth_rate_source!r}: tool or force"
            )


@dataclass(frozen=True)
class LawInput:
    """What a force law reads each period.

    Attributes:
        force_n: the measured normal force the tool exerts (sensor).
        depth_m: the tool's depth past the contact point along the normal (0 before contact).
        stiffness_n_per_m: the EKF's contact stiffness (nan before contact).
        joints: eq 15's joint limits about the current pose (mpc).
        impedance_force_n: 000 eq 9 with that stiffness at the depth and its rate (gape).
        loop_stiffness_n_per_m: the inner position loop's own stiffness along the normal.
        hertz_depth_m: the depth at which eq 11 of the material under the tool gives F_d (cfe).
        impedance_force_n: 000 eq 9 (gape's diagnostics).
        joints: eq 15's joint limits (mpc).
        hertz_gain: K of eq 11's F = K d^(3/2) for the material under the tool (cfe; nan before
            a material is known).
        depth_rate_m_s: the tool's speed into the surface (mpc's second-order model).
        force_rate_n_s: the sensed normal force's rate over the MPC's period (its second-order
            model with `depth_rate_source="force"`; nan otherwise and before two readings).
    """

    force_n: float
    depth_m: float
    stiffness_n_per_m: float
    loop_stiffness_n_per_m: float
    hertz_depth_m: float
    impedance_force_n: float = float("nan")
    joints: JointLimits | None = None
    hertz_gain: float = float("nan")
    depth_rate_m_s: float = 0.0
    force_rate_n_s: float = float("nan")


@dataclass(frozen=True)
class JointLimits:
    """Eq 15's joint constraints, linearised about the current pose for one solve.

    Attributes:
        q_rad, q_min_rad, q_max_rad: (nq,) the joint positions now and their limits.
        dq_de: (nq,) joint motion per metre of demand depth along the normal (J_v^+ n).
        qd_max_rad_s: (nq,) velocity limits.
        tau_gravity_nm: (nq,) g(q); dtau_df: (nq,) the torque per newton pressed, -J_v^T n_out.
        tau_max_nm: (nq,) torque limits.
    """

    q_rad: npt.NDArray[np.float64]
    q_min_rad: npt.NDArray[np.float64]
    q_max_rad: npt.NDArray[np.float64]
    dq_de: npt.NDArray[np.float64]
    qd_max_rad_s: npt.NDArray[np.float64]
    tau_gravity_nm: npt.NDArray[np.float64]
    dtau_df: npt.NDArray[np.float64]
    tau_max_nm: npt.NDArray[np.float64]


@dataclass
class MpcSolver:
    """Holds OSQP (a class: it owns the solver's workspace) and the solve times."""

    config: MpcConfig
    solve_us: list[float] = field(default_factory=list)
    failures: int = 0
    _solver: Any = None
    _nnz: tuple[int, int] = (-1, -1)
    disturbance_n: float = 0.0
    _predicted_n: float | None = None
    _gains: list[float] = field(default_factory=list)
    surface_rate_m_s: float = 0.0
    _surface: float | None = None
    _k_model: float = 0.0

    def solve(
        self,
        e0: float,
        force_n: float,
        k_eff: float,
        desired_n: float,
        period_s: float,
        joints: JointLimits | None = None,
        plant: InnerLoopState | None = None,
        speed_bound_m_s: float | None = None,
    ) -> float:
        """The first depth of the optimal plan (falls back to e0 when OSQP fails); `plant` is
        what the "second_order" model starts from (without it, the lag model is used);
        `speed_bound_m_s` replaces the config's `max_speed_m_s` for this solve."""
        c = self.config
        n = c.horizon
        if c.material_memory_periods > 0 and plant is not None:
            if not math.isnan(plant.hertz_gain):
                self._gains = [*self._gains, plant.hertz_gain][-c.material_memory_periods :]
            if self._gains:
                plant = replace(plant, hertz_gain=max(self._gains))
        if c.inner_loop_model == "second_order" and plant is not None:
            G, g, e_zero, k_eff = _second_order_response(c, plant, e0, force_n, period_s, desired_n)
            # Not on a rigid model (its k_eff is the loop's): rolling off the wood's corner onto
            # the gel the drift carried on past the step (5 N, runs 0-3: 2.3-6.8 N).
            if c.surface_rate_gain > 0.0 and k_eff < plant.loop_stiffness_n_per_m:
                g = g - G @ self._surface_drift(c, e_zero, k_eff, force_n, period_s)
            else:
                self._surface = None
        else:
            G, g, e_zero = _lag_response(c, e0, force_n, k_eff, period_s)
        if c.disturbance_gain > 0.0:
            # The model's miss on this period's force, integrated: a static error the model does
            # not have (the joint loop's) no longer leaves an offset.
            if force_n <= 0.0:
                # Off the surface there is no contact offset to carry: a disturbance kept from
                # the contact (the approach's impact put +14 N in it on the drawn wood) would make
                # the model see F_d where there is no force, and the demand backed off for good.
                self.disturbance_n = 0.0
            elif self._predicted_n is not None:
                self.disturbance_n += c.disturbance_gain * (force_n - self._predicted_n)
                # An impact's miss (tens of N for one period) is not a static error: bounded.
                limit = c.disturbance_limit_share * desired_n
                self.disturbance_n = min(max(self.disturbance_n, -limit), limit)
            g = g + self.disturbance_n
        D = np.eye(n) - np.eye(n, k=-1)  # e_j - e_{j-1}, with e_0 fixed
        d0 = np.zeros(n)
        d0[0] = e0
        e_target = e_zero + desired_n / k_eff
        qf, qw, qp = c.force_weight, c.speed_weight / period_s**2, c.position_weight
        P = 2.0 * (qf * G.T @ G + qw * D.T @ D + qp * np.eye(n))
        q = 2.0 * (qf * G.T @ (g - desired_n) - qw * D.T @ d0 - qp * e_target * np.ones(n))
        step = (c.max_speed_m_s if speed_bound_m_s is None else speed_bound_m_s) * period_s
        rows = [G, D, np.eye(n)]
        lower = [np.full(n, -np.inf), -step + d0, np.full(n, e_zero - 0.002)]
        upper = [c.max_force_n - g, step + d0, np.full(n, np.inf)]
        if joints is not None:
            J = joints
            for i in range(J.q_rad.shape[0]):
                a = float(J.dq_de[i])
                # q_i + a (e_j - e0) within its limits; a (e_j - e_{j-1}) / T within qd's.
                rows.append(a * np.eye(n))
                lower.append(np.full(n, J.q_min_rad[i] - J.q_rad[i] + a * e0))
                upper.append(np.full(n, J.q_max_rad[i] - J.q_rad[i] + a * e0))
                rows.append(a * D)
                lower.append(-J.qd_max_rad_s[i] * period_s + a * d0)
                upper.append(J.qd_max_rad_s[i] * period_s + a * d0)
                # tau_i = g_i + b F_j = g_i + b (G e + g) within +-tau_max.
                b = float(J.dtau_df[i])
                rows.append(b * G)
                lower.append(np.full(n, -J.tau_max_nm[i] - J.tau_gravity_nm[i]) - b * g)
                upper.append(np.full(n, J.tau_max_nm[i] - J.tau_gravity_nm[i]) - b * g)
        A = np.vstack(rows)
        lower_bound = np.concatenate(lower)
        upper_bound = np.concatenate(upper)
        t0 = time.perf_counter()
        P_csc = sparse.csc_matrix(np.triu(P))
        A_csc = sparse.csc_matrix(A)
        solver = self._solver
        if solver is None or P_csc.nnz != self._nnz[0] or A_csc.nnz != self._nnz[1]:
            solver = osqp.OSQP()
            solver.setup(
                P_csc,
                q,
                A_csc,
                lower_bound,
                upper_bound,
                verbose=False,
                # 1e-6 on depths of millimetres; the iteration cap bounds the solve's time (the
                # default 4000 iterations made the p99 9 ms), warm starts carry the last plan.
                eps_abs=1e-6,
                eps_rel=1e-6,
                max_iter=1000,
                polishing=False,
                warm_starting=True,
            )
            self._solver, self._nnz = solver, (P_csc.nnz, A_csc.nnz)
        else:  # the same sparsity every period: update the numbers, keep the factorisation's
            solver.update(Px=P_csc.data, Ax=A_csc.data, q=q, l=lower_bound, u=upper_bound)
        result = solver.solve(raise_error=False)  # a failure is handled below
        self.solve_us.append(1e6 * (time.perf_counter() - t0))
        x = result.x
        status = osqp.SolverStatus(result.info.status_val)
        usable = status in _SOLVED or (
            status == osqp.SolverStatus.OSQP_MAX_ITER_REACHED
            and result.info.prim_res <= _MAX_PRIMAL_RESIDUAL
        )
        if usable and x is not None and np.all(np.isfinite(x)):
            self._predicted_n = float(G[0] @ x + g[0])
        else:
            self._predicted_n = None
        if not usable or x is None or not np.all(np.isfinite(x)):
            # Infeasible: the force is above F_max by more than the speed bound can undo within
            # the horizon (an impact). Back off as fast as allowed, or hold when below F_d.
            self.failures += 1
            return e0 - step if force_n > desired_n else e0
        return float(x[0])

    def _surface_drift(
        self, c: MpcConfig, surface_m: float, k_eff: float, force_n: float, period_s: float
    ) -> npt.NDArray[np.float64]:
        """(horizon,) how far the surface moves by the end of each planned period, at the rate
        of `MpcConfig.surface_rate_gain` (updated here from this period's `surface_m`)."""
        same_model = self._k_model > 0.0 and 0.5 < k_eff / self._k_model < 2.0
        if force_n <= 0.0 or self._surface is None or not same_model:
            self.surface_rate_m_s = 0.0
        else:
            raw = (surface_m - self._surface) / period_s
            rate = self.surface_rate_m_s + c.surface_rate_gain * (raw - self.surface_rate_m_s)
            self.surface_rate_m_s = min(max(rate, 0.0), c.max_surface_rate_m_s)
        self._surface, self._k_model = surface_m, k_eff
        # The loop damps the tool's own speed, so a tool keeping up with a surface moving at v
        # trails its demand by 2 zeta v / w: the surface's drift in the demand's terms leads
        # by as much.
        lead_s = 2.0 * c.loop_damping_ratio / (2.0 * math.pi * c.loop_bandwidth_hz)
        return self.surface_rate_m_s * (period_s * np.arange(1.0, c.horizon + 1.0) + lead_s)


@dataclass(frozen=True)
class InnerLoopState:
    """What the second-order inner-loop model starts from.

    Attributes:
        contact_stiffness_n_per_m: k, the EKF's.
        loop_stiffness_n_per_m: k_loop = m w^2 along the normal.
        loop_error_m: the demand's depth less the tool's (along the normal).
        depth_rate_m_s: the tool's depth rate (into the surface).
        hertz_gain: K of eq 11 for the material under the tool (inf: rigid; nan: unknown).
        force_rate_n_s: the sensed force's rate over the period (nan: unknown).
    """

    contact_stiffness_n_per_m: float
    loop_stiffness_n_per_m: float
    loop_error_m: float
    depth_rate_m_s: float
    hertz_gain: float = float("nan")
    force_rate_n_s: float = float("nan")


def _lag_response(
    c: MpcConfig, e0: float, force_n: float, k_eff: float, period_s: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]:
    """F = G e + g over the horizon by the first-order lag; and where the force would vanish."""
    n = c.horizon
    lam = 1.0 - math.exp(-2.0 * math.pi * c.lag_bandwidth_hz * period_s)
    e_zero = e0 - force_n / k_eff
    G = np.zeros((n, n))
    g = np.zeros(n)
    decay = 1.0 - lam
    for j in range(n):
        g[j] = decay ** (j + 1) * force_n
        for i in range(j + 1):
            G[j, i] = lam * decay ** (j - i) * k_eff
        g[j] -= G[j, : j + 1].sum() * e_zero
    return G, g, e_zero


def inner_loop_matrices(
    c: MpcConfig, k_contact: float, k_loop: float, period_s: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(Ad (2, 2), Bd (2,)) of x'' = w^2 (u - x) - 2 zeta w x' - (k / m) x over one period with
    u held (exact, by the matrix exponential); x the depth past the surface, u the demand's."""
    from scipy.linalg import expm

    w = 2.0 * math.pi * c.loop_bandwidth_hz
    kr = k_contact / k_loop * w * w  # k / m, since k_loop = m w^2
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, 0] = -(w * w + kr)
    M[1, 1] = -2.0 * c.loop_damping_ratio * w
    M[1, 2] = w * w
    E = expm(M * period_s)
    return E[:2, :2], E[:2, 2]


def _second_order_response(
    c: MpcConfig,
    plant: InnerLoopState,
    e0: float,
    force_n: float,
    period_s: float,
    desired_n: float = 0.0,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float, float]:
    """F = G e + g over the horizon by the inner loop against the contact's spring; the
    surface's depth in the demand's coordinates; the series stiffness."""
    n = c.horizon
    k_loop = plant.loop_stiffness_n_per_m
    k = plant.contact_stiffness_n_per_m
    if c.model_stiffness != "ekf" and not math.isnan(plant.hertz_gain):
        # Eq 11's Hertz law of the material under the tool (the model CFE reads), its tangent
        # dF/dd = 1.5 K^(2/3) F^(1/3) at the measured force (at least a tenth of F_d, where the
        # tangent of an unloaded contact would vanish); a rigid material (K = inf) is rigid.
        if not math.isfinite(plant.hertz_gain):
            return _rigid_response(c, plant, e0, force_n)
        f_ref = max(force_n, 0.1 * desired_n)
        tangent = hertz_tangent_n_per_m(plant.hertz_gain, f_ref)
        ekf_known = k > 0 and math.isfinite(k)
        k = max(k, tangent) if c.model_stiffness == "stiffer" and ekf_known else tangent
    if c.rigid_above_cap and k > c.model_stiffness_cap_n_per_m and math.isfinite(k):
        return _rigid_response(c, plant, e0, force_n)
    k = min(k, c.model_stiffness_cap_n_per_m) if k > 0 and math.isfinite(k) else k_loop
    Ad, Bd = inner_loop_matrices(c, k, k_loop, period_s)
    # The tool is loop_error short of the demand; the surface F / k above the tool (eq 14's
    # force estimate: the measured force read through the contact's stiffness).
    x_rel = max(force_n, 0.0) / k
    surface = e0 - plant.loop_error_m - x_rel
    rate = plant.depth_rate_m_s
    if c.depth_rate_source != "tool" and math.isfinite(plant.force_rate_n_s):
        rate = plant.force_rate_n_s / k
    s = np.array([x_rel, rate])
    impulse = np.zeros(n)  # (Ad^m Bd)[0], m = 0..n-1
    Am = np.eye(2)
    free = np.zeros(n)
    for j in range(n):
        impulse[j] = (Am @ Bd)[0]
        Am = Ad @ Am
        free[j] = (Am @ s)[0]
    G = np.zeros((n, n))
    for j in range(n):
        for i in range(j + 1):
            G[j, i] = k * impulse[j - i]
    g = k * free - G.sum(axis=1) * surface
    return G, g, surface, effective_stiffness(k, k_loop)


def _rigid_response(
    c: MpcConfig, plant: InnerLoopState, e0: float, force_n: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float, float]:
    """`_second_order_response` for a contact stiffer than the period resolves (the loop's
    singular limit): the tool stays on the surface and presses with the loop's spring at once,
    F_j = k_loop (e_j - surface), the surface where the tool is (eq 14's force estimate: the
    measured force is the loop's, so the tool sits F / k_loop short of the demand)."""
    n = c.horizon
    k_loop = plant.loop_stiffness_n_per_m
    surface = e0 - max(force_n, 0.0) / k_loop
    G = k_loop * np.eye(n)
    g = np.full(n, -k_loop * surface)
    return G, g, surface, k_loop


@dataclass(frozen=True)
class LawState:
    """The integral laws' memory (gape)."""

    e_m: float = 0.0


@kernel
def _sensor_readings(
    J: npt.NDArray[np.float64],
    force_world_n: npt.NDArray[np.float64],
    q: npt.NDArray[np.float64],
    noise: npt.NDArray[np.float64],
    tau_std_nm: float,
    q_std_rad: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The simulated joint-torque sensor's J_v^T F and encoders' q, with `noise` (2 nq,)
    standard normal (the torques' first) scaled by their SDs."""
    n = q.shape[0]
    return J[:3].T @ force_world_n + tau_std_nm * noise[:n], q + q_std_rad * noise[n:]


def amendment_speed_bound_m_s(
    base_m_s: float, gain: float, desired_n: float, force_rate_n_s: float, cap_m_s: float
) -> float:
    """The force laws' speed bound on the demand along the normal.

    Args:
        base_m_s: the bound on any material (and before contact).
        gain: K of 000 eq 11 (F = K d^1.5) for the material the sensor names (nan: none; inf:
            rigid).
        desired_n: F_d.
        force_rate_n_s: the force rate the bound may reach (0: `base_m_s` always).
        cap_m_s: the highest bound.

    Returns:
        max(base, min(cap, rate / k_t)), k_t = 1.5 K^(2/3) F_d^(1/3) the tangent dF/dd at F_d:
        higher than `base_m_s` only where the material is soft enough that the faster sink
        still raises the force no faster than `force_rate_n_s`.
    """
    if force_rate_n_s <= 0.0 or not (math.isfinite(gain) and gain > 0.0) or desired_n <= 0.0:
        return base_m_s
    return max(base_m_s, min(cap_m_s, force_rate_n_s / hertz_tangent_n_per_m(gain, desired_n)))


def effective_stiffness(k_contact: float, k_loop: float) -> float:
    """The contact and the inner loop in series."""
    if not (k_contact > 0 and math.isfinite(k_contact)):
        return k_loop
    return 1.0 / (1.0 / k_contact + 1.0 / k_loop)


def gape_step(
    state: LawState,
    inp: LawInput,
    desired_n: float,
    period_s: float,
    time_constant_s: float,
    max_speed_m_s: float,
) -> tuple[LawState, float]:
    """GaPE: e += (T / tau) (F_d - F) / k_eff on the measured force F, the gain scheduled by the
    EKF's stiffness in series with the loop's (variable impedance); |de| <= v_max T."""
    k = effective_stiffness(inp.stiffness_n_per_m, inp.loop_stiffness_n_per_m)
    step = (period_s / time_constant_s) * (desired_n - inp.force_n) / k
    limit = max_speed_m_s * period_s
    e = state.e_m + min(max(step, -limit), limit)
    return LawState(e), e


def hertz_depth_for_force_m(force_n: float, gain: float, loop_stiffness_n_per_m: float) -> float:
    """000 eq 11 inverted, in series with the inner loop: d(F) = (F / K)^(2/3) + F / k_loop
    (0 for F <= 0; a rigid material, K = inf, leaves the loop's share)."""
    if force_n <= 0.0:
        return 0.0
    hertz = (force_n / gain) ** (2.0 / 3.0) if math.isfinite(gain) else 0.0
    return hertz + force_n / loop_stiffness_n_per_m


def cfe_step(
    state: LawState,
    inp: LawInput,
    desired_n: float,
    period_s: float,
    time_constant_s: float,
    max_speed_m_s: float,
) -> tuple[LawState, float]:
    """CFE: force control through the Hertz model, e += (T / tau) (d(F_d) - d(F)) with d the
    Hertz depth of `hertz_depth_for_force_m`; |de| <= v_max T."""
    k, k_loop = inp.hertz_gain, inp.loop_stiffness_n_per_m
    gap = hertz_depth_for_force_m(desired_n, k, k_loop) - hertz_depth_for_force_m(
        inp.force_n, k, k_loop
    )
    limit = max_speed_m_s * period_s
    e = state.e_m + min(max((period_s / time_constant_s) * gap, -limit), limit)
    return LawState(e), e


class ContactEstimator:
    """Runs the stiffness EKF every tick once the tool touches, for the "mpc" and "gape" laws,
    and forms each period's `LawInput`. Owns the EKF state, the contact geometry, the MPC's
    solver and the noise generator of the simulated joint-torque sensor.

    Args:
        robot: the slave.
        mpc: the MPC settings.
        ekf: the EKF settings.
        joint_bandwidth_hz: the inner loop's bandwidth (its stiffness along the normal).
        seed: the torque-sensor noise seed.
    """

    def __init__(
        self,
        robot: RobotModel,
        mpc: MpcConfig,
        ekf: EkfConfig,
        joint_bandwidth_hz: float,
        seed: int = 0,
    ) -> None:
        self.robot, self.ekf_config = robot, ekf
        self.mpc = MpcSolver(mpc)
        self.data = robot.model.createData()
        self.rng = np.random.default_rng(seed)
        self.omega = 2.0 * math.pi * joint_bandwidth_hz
        self.geometry: ContactGeometry | None = None
        self.state: EkfState | None = None
        self.material: Material | None = None
        # The contact position's own sensing: the last reading before a force set in, whether
        # the last reading was above the floor, the surface anchored (the body touched), and how
        # many surfaces were anchored (a counter for tests).
        self._onset = OnsetTracker()
        self._touching = False
        self._body = ""
        self.surfaces = 0
        # Ticks seen, and the normal force and tick of the last period's reading: the MPC's
        # model reads the contact's rate from them (`depth_rate_source="force"`).
        self._dt_s = float("nan")
        self._ticks = 0
        self._period_force = (float("nan"), 0)
        self._warm_kernels()

    def _warm_kernels(self) -> None:
        """Runs one EKF step at home (numba compiles its kernels, or loads them from its disk
        cache, on a first call), so that no tick waits for a compile."""
        r = self.robot
        q, zeros = r.home_q_rad.copy(), np.zeros(r.nq)
        anywhere = ContactGeometry(np.array([0.0, 0.0, 1.0]), np.zeros(3))
        state = ekf_init(q, zeros, self.ekf_config)
        ekf_step(state, r, self.data, zeros, q, zeros, anywhere, self.ekf_config, 1e-3)
        _sensor_readings(np.zeros((6, r.nq)), np.zeros(3), q, np.zeros(2 * r.nq), 0.0, 0.0)

    def update(
        self,
        dyn: SlaveDynamics,
        tau_prev: npt.NDArray[np.float64] | None,
        sensed: ContactRecord | None,
        dt_s: float,
        normal_in: npt.NDArray[np.float64] | None = None,
    ) -> None:
        """One EKF step for the tick that just ended (its torque, the force sensed after it);
        `normal_in` is the controller's pressing direction (into the surface; None: the contact's
        normal is the first force's direction)."""
        self._track_surface(dyn, sensed, normal_in)
        self._dt_s = dt_s
        self._ticks += 1
        if self.state is None or tau_prev is None:
            return
        # The first contact set the geometry and the state; every later tick has a sensed record.
        assert sensed is not None and self.geometry is not None
        cfg = self.ekf_config
        # One draw for both sensors: the generator fills it in order, the torques' noise first,
        # so the numbers are those of two draws in that order.
        noise = self.rng.standard_normal(2 * dyn.q.shape[0])
        tau_ext, q_meas = _sensor_readings(
            dyn.J, sensed.force_world_n, dyn.q, noise, cfg.obs_tau_std_nm, cfg.obs_q_std_rad
        )
        self.state = ekf_step(
            self.state, self.robot, self.data, tau_prev, q_meas, tau_ext, self.geometry, cfg, dt_s
        )

    def _track_surface(
        self,
        dyn: SlaveDynamics,
        sensed: ContactRecord | None,
        normal_in: npt.NDArray[np.float64] | None,
    ) -> None:
        """000 estimates the contact position from the robot's own sensing, surface by surface
        (`haptics.estimation.contact_position`): the filter is not handed the simulator's point
        or normal, and no surface is kept past the one it was found on.

        - Where a force sets in from below the sensor's floor (the first touch, or a touch after
          the contact was lost), the surface is the tool's centre (eq 10 on the encoders) where
          the force set in, interpolated to zero force (`track_onset`); the normal the
          controller's pressing direction reversed (000 presses along z; the first force's
          direction where none is given: sliding, its friction tilted it 13 deg on the drawn
          wood, and a normal tilted toward the path reads the traverse itself as a depth). The
          same surface touched again keeps the filter's state.
        - Where the tool slides onto another surface without losing contact (the sensor names
          another body: the slabs' arrangement is known, as 000 predefines it, and CFE reads it
          too), there is no zero-force reading to interpolate, and under a held force a surface
          and its stiffness are not separable (`contact_position`'s note). The new surface is
          anchored at the tool's centre at its first reading plus the depth the filter's prior
          gives the force (F / k0), along the normal already found, and the filter restarts
          from that prior (the new surface's stiffness is unknown): what the tool does next on
          it (sinking, rising) is what the estimate reads. Anchored at the tool's centre itself
          (run 0's drawn slabs, GaPE at 5 N), the foam, 0.3 mm above the gel, read negative
          depths and the stiffness ran to its 1e7 N/m cap; with F / k0 it reads 22 kN/m
          against the Hertz secant's 17 kN/m.
        """
        force = np.zeros(3) if sensed is None else np.asarray(sensed.force_world_n, dtype=float)
        tool = np.asarray(dyn.p_world_tool, dtype=float)
        body = sensed.body if sensed is not None else ""
        out = None if normal_in is None else -np.asarray(normal_in, dtype=float)
        touching = float(np.linalg.norm(force)) > ONSET_FORCE_N
        if not touching:
            self._onset, _ = track_onset(self._onset, tool, force, normal=out)
            self._touching = False
            return
        if not self._touching:  # a force sets in: the first touch or a touch after a loss
            self._onset, geometry = track_onset(self._onset, tool, force, normal=out)
            assert geometry is not None  # above the floor
            self.geometry = geometry
            if self.state is None or body != self._body:
                self.state = ekf_init(dyn.q, dyn.qd, self.ekf_config)
            self._touching, self._body = True, body
            self.surfaces += 1
            return
        if body and body != self._body and self.geometry is not None:
            n = self.geometry.normal
            depth = max(0.0, float(force @ n)) / self.ekf_config.k0_n_per_m
            self.geometry = ContactGeometry(n, tool + depth * n)
            self.state = ekf_init(dyn.q, dyn.qd, self.ekf_config)
            self._body = body
            self.surfaces += 1

    def law_input(
        self,
        dyn: SlaveDynamics,
        sensed: ContactRecord | None,
        s_n: npt.NDArray[np.float64],
        material: Material | None,
        desired_n: float,
    ) -> LawInput:
        """The period's measurements for the force laws."""
        force = 0.0 if sensed is None else float(-sensed.force_world_n @ s_n)
        depth = 0.0
        if self.geometry is not None:
            depth = max(
                0.0, float((self.geometry.point_m - dyn.p_world_tool) @ self.geometry.normal)
            )
        k = float("nan") if self.state is None else self.state.stiffness_n_per_m
        A_v = dyn.A[:3, :3]
        lam_nn = 1.0 / max(float(s_n @ A_v @ s_n), 1e-9)
        # Off the surface for a moment (a rigid material at a few micrometres' depth flickers),
        # the material is the last one touched.
        material = material if material is not None else self.material
        self.material = material
        hertz_depth, gain = 0.0, float("nan")
        if material is not None:
            e_star = material.effective_modulus_pa
            r = self.robot.tool_radius_m
            hertz_depth = (3.0 * desired_n / (4.0 * e_star * math.sqrt(r))) ** (2.0 / 3.0)
            gain = hertz_gain(e_star, r)
        impedance = float("nan")
        rate = float(s_n @ dyn.v_world_tool[:3])  # the depth's rate
        if self.geometry is not None and math.isfinite(k):
            impedance = impedance_force_n(lam_nn, k, self.ekf_config.delta, depth, rate)
        robot = self.robot
        Jv = dyn.J[:3]
        # J_v^+ n (into it). LU, not Cholesky: the MPC's plans stay bit for bit what they were
        # (once in four ticks, the ~2 us a Cholesky solve would save are not worth that).
        dq_de = Jv.T @ np.linalg.solve(Jv @ Jv.T + _DAMPING_3, s_n)
        joints = JointLimits(
            dyn.q,
            robot.q_lower_rad,
            robot.q_upper_rad,
            dq_de,
            robot.v_max_rad_s,
            dyn.gravity,
            Jv.T @ s_n,
            robot.tau_max_nm,
        )
        force_rate = float("nan")
        if self.mpc.config.depth_rate_source == "force":  # over the period: the MPC's samples
            before, last_tick = self._period_force
            self._period_force = (force, self._ticks)
            if before > 0.0 and force > 0.0:
                force_rate = (force - before) / (max(self._ticks - last_tick, 1) * self._dt_s)
        return LawInput(
            force,
            depth,
            k,
            lam_nn * self.omega**2,
            hertz_depth,
            impedance,
            joints,
            gain,
            rate,
            force_rate,
        )
