"""The tool's contact solve as one compiled kernel: `scene.world.solve_contact` and its
surroundings (the contact point's terms, the law's implicit normal force, the in-plane
friction, the tool's velocity update) in one call instead of ~40 small numpy calls.

The kernel must give the numpy reference's floats bit for bit (the golden replays are exact), so
it reproduces each operation's rounding: numpy's matrix products of these sizes go to OpenBLAS,
whose gemm sums in order with fused multiply-adds (`_fma`), whose matrix-vector product with a
transposed operand sums in order without them, and whose other matrix-vector products are
called through numba's `np.dot` (the same BLAS kernel). `np.cross` is its two products and a
subtraction; `math.hypot` is CPython's own correctly rounded algorithm (`_hypot`), not libm's.
tests/test_contact_kernel.py holds the kernel to the numpy functions on random inputs.

numba's `njit(cache=True)` keeps the machine code in `__pycache__`; `PhysicsWorld` calls the
kernel once at construction, so no tick compiles. The decorator is `scene.jit.kernel`, the
one `haptics.jit` re-exports.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from numba import types
from numba.extending import intrinsic

from scene.contact_laws import (
    POSITION_CORRECTION,
    RESTITUTION_THRESHOLD_M_S,
    ContactLaw,
)
from scene.jit import kernel

# ContactLaw.model as the kernel's code (index into contact_laws.LAW_MODELS).
_RIGID, _HERTZ, _KELVIN_VOIGT = 0.0, 1.0, 2.0
_CODES = {"rigid": _RIGID, "hertz": _HERTZ, "kelvin_voigt": _KELVIN_VOIGT}
_DBL_MIN = 2.2250738585072014e-308


@intrinsic
def _fma_intrinsic(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    """a * b + c rounded once (LLVM's fma: what OpenBLAS's gemm kernel does per term)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fma(args[0], args[1], args[2])

    return sig, codegen


_fma = cast("Callable[[float, float, float], float]", _fma_intrinsic)


def law_vector(law: ContactLaw) -> npt.NDArray[np.float64]:
    """The law's constants as the kernel reads them: (code, e, K, lambda, m, b, k)."""
    return np.array(
        [
            _CODES[law.model],
            law.restitution,
            law.hertz_gain,
            law.hc_lambda,
            law.kv_mass_kg,
            law.kv_damping_n_s_per_m,
            law.kv_stiffness_n_per_m,
        ]
    )


@kernel
def _gemm(A: npt.NDArray[np.float64], B: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A @ B as numpy's BLAS computes it for these sizes: in order, one fma per term."""
    n, k = A.shape
    m = B.shape[1]
    C = np.empty((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for p in range(k):
                s = _fma(A[i, p], B[p, j], s)
            C[i, j] = s
    return C


@kernel
def _dot3(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> float:
    """a @ b of two 3-vectors, in order (numpy's ddot at this length)."""
    s = 0.0
    for i in range(3):
        s += a[i] * b[i]
    return s


@kernel
def _cross(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """np.cross of two 3-vectors (two products and a subtraction per component)."""
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@kernel
def _hypot(x: float, y: float) -> float:
    """CPython's math.hypot of two floats (Modules/mathmodule.c vector_norm): libm's hypot
    rounds differently in ~0.1 % of cases."""
    x, y = abs(x), abs(y)
    if math.isnan(x) or math.isnan(y):
        big = x if x > y else y
        return big if math.isinf(big) else math.nan
    big = x if x > y else y
    if math.isinf(big):
        return big
    if big == 0.0:
        return big
    max_e = math.frexp(big)[1]
    if max_e < -1023:  # subnormal: scale to normals first
        return _DBL_MIN * _hypot(x / _DBL_MIN, y / _DBL_MIN)
    scale = math.ldexp(1.0, -max_e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for v in (x, y):
        v *= scale
        hi = v * v
        lo = _fma(v, v, -hi)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi = -h * h
    lo = _fma(-h, h, -hi)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    v = csum - 1.0 + (frac1 + frac2)
    h += v / (2.0 * h)
    return h / scale


@kernel
def _residual(
    law: npt.NDArray[np.float64],
    depth_m: float,
    rate_m_s: float,
    free_rate_m_s: float,
    mass_kg: float,
    dt_s: float,
    u: float,
) -> tuple[float, float]:
    """contact_laws._residual."""
    d = depth_m + dt_s * u
    if d <= 0.0:
        return u - free_rate_m_s, 1.0
    if law[0] == _HERTZ:
        gain, lam = law[2], law[3]
        root = math.sqrt(d)
        force = (gain + lam * u) * d * root
        slope = 1.5 * root * dt_s * (gain + lam * u) + lam * d * root
    else:  # kelvin_voigt
        m, b, k = law[4], law[5], law[6]
        force = m * (u - rate_m_s) / dt_s + b * u + k * d
        slope = m / dt_s + b + k * dt_s
    if force <= 0.0:
        return u - free_rate_m_s, 1.0
    return u - free_rate_m_s + dt_s * force / mass_kg, 1.0 + dt_s * slope / mass_kg


@kernel
def implicit_normal_force_n(
    law: npt.NDArray[np.float64],
    depth_m: float,
    rate_m_s: float,
    free_rate_m_s: float,
    mass_kg: float,
    dt_s: float,
) -> float:
    """contact_laws.implicit_normal_force_n on the law's `law_vector`."""
    reach = -depth_m / dt_s
    if free_rate_m_s <= reach:
        return 0.0
    if law[0] == _RIGID:
        if rate_m_s > RESTITUTION_THRESHOLD_M_S:
            target = -law[1] * rate_m_s
        else:
            target = reach if depth_m < 0.0 else POSITION_CORRECTION * reach
        f = mass_kg * (free_rate_m_s - target) / dt_s
        return f if f > 0.0 else 0.0
    lo, hi = reach, free_rate_m_s
    u = hi
    for _ in range(60):
        r, slope = _residual(law, depth_m, rate_m_s, free_rate_m_s, mass_kg, dt_s, u)
        if r > 0.0:
            hi = u
        else:
            lo = u
        step = u - r / slope if slope > 0.0 else 0.5 * (lo + hi)
        u_next = step if lo < step < hi else 0.5 * (lo + hi)
        if abs(u_next - u) <= 1e-13 * (1.0 + abs(u)) or hi - lo <= 1e-13 * (1.0 + abs(hi)):
            u = u_next
            break
        u = u_next
    f = mass_kg * (free_rate_m_s - u) / dt_s
    return f if f > 0.0 else 0.0


@kernel
def friction_in_plane_n(
    limit_n: float, u1: float, u2: float, g11: float, g12: float, g22: float, reg: float
) -> tuple[float, float]:
    """contact_laws.friction_in_plane_n."""
    if limit_n <= 0.0 or (u1 == 0.0 and u2 == 0.0):
        return 0.0, 0.0
    a, b, d = g11 + reg, g12, g22 + reg
    mean, half = 0.5 * (a + d), _hypot(0.5 * (a - d), b)
    h1, h2 = mean + half, mean - half
    theta = 0.5 * math.atan2(2.0 * b, a - d)
    c, s = math.cos(theta), math.sin(theta)
    w1, w2 = c * u1 + s * u2, -s * u1 + c * u2
    lam = 0.0
    for _ in range(50):
        g1, g2 = w1 / (h1 + lam), w2 / (h2 + lam)
        norm = _hypot(g1, g2)
        if norm <= limit_n * (1.0 + 1e-12):
            break
        dnorm = -(g1 * g1 / (h1 + lam) + g2 * g2 / (h2 + lam)) / norm
        lam += (1.0 / limit_n - 1.0 / norm) * norm * norm / -dnorm
    g1, g2 = w1 / (h1 + lam), w2 / (h2 + lam)
    norm = _hypot(g1, g2)
    ratio = limit_n / (norm if not norm < 1e-300 else 1e-300)  # max(norm, 1e-300)
    scale = ratio if ratio < 1.0 else 1.0
    return -scale * (c * g1 - s * g2), -scale * (s * g1 + c * g2)


@kernel
def solve_contact(
    law: npt.NDArray[np.float64],
    mu: float,
    n: npt.NDArray[np.float64],
    depth_m: float,
    v_m_s: npt.NDArray[np.float64],
    v_free_m_s: npt.NDArray[np.float64],
    inverse_mass: npt.NDArray[np.float64],
    dt_s: float,
    sweeps: int,
    sigma_m_s: float,
) -> tuple[float, npt.NDArray[np.float64]]:
    """scene.world.solve_contact on the law's `law_vector` (`sweeps`, `sigma_m_s`: the world's
    CONTACT_SWEEPS and SLIP_SIGMA_M_S)."""
    basis = np.empty((3, 3))  # rows: n, t1, t2 (world._tangent_basis)
    seed = np.zeros(3)
    if abs(n[0]) < 0.9:
        seed[0] = 1.0
    else:
        seed[1] = 1.0
    along = _dot3(seed, n)
    t1 = np.empty(3)
    for i in range(3):
        t1[i] = seed[i] - along * n[i]
    norm = math.sqrt(_dot3(t1, t1))
    for i in range(3):
        t1[i] /= norm
    t2 = _cross(n, t1)
    for i in range(3):
        basis[0, i], basis[1, i], basis[2, i] = n[i], t1[i], t2[i]
    K = _gemm(_gemm(basis, inverse_mass), basis.T.copy())
    kn, kn1, kn2 = K[0, 0], K[0, 1], K[0, 2]
    k11, k12, k22 = K[1, 1], 0.5 * (K[1, 2] + K[2, 1]), K[2, 2]
    free = np.dot(basis, v_free_m_s)
    free_n, free_1, free_2 = free[0], free[1], free[2]
    mass_n = 1.0 / kn
    rate = -_dot3(v_m_s, n)
    fn, f1, f2 = 0.0, 0.0, 0.0
    for _ in range(sweeps):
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
                sigma_m_s / limit,
            )
        change = abs(fn_new - fn) + abs(g1 - f1) + abs(g2 - f2)
        fn, f1, f2 = fn_new, g1, g2
        if change <= 1e-6 * (1.0 + fn):
            break
    friction = np.empty(3)
    for i in range(3):
        friction[i] = f1 * basis[1, i] + f2 * basis[2, i]
    return fn, friction


@kernel
def tool_contact(
    law: npt.NDArray[np.float64],
    mu: float,
    n: npt.NDArray[np.float64],
    depth_m: float,
    r_m: npt.NDArray[np.float64],
    A6: npt.NDArray[np.float64],
    v6: npt.NDArray[np.float64],
    v6_free: npt.NDArray[np.float64],
    dt_s: float,
    sweeps: int,
    sigma_m_s: float,
) -> tuple[float, npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """One contact of `PhysicsWorld._apply_contact_laws`: the contact point's terms from the
    tool's 6-D ones (v_c = S [v; w], S = [I, -[r]x]), the solve, the force and the tool's free
    end velocity with the force in it.

    Returns:
        (F_n, (3,) friction, (3,) total force, (6,) the next free end velocity; the input one
        when F_n <= 0).
    """
    S = np.zeros((3, 6))
    for i in range(3):
        S[i, i] = 1.0
        S[i, 3 + i] = -0.0  # -[r]x's diagonal, as numpy negates it
    S[0, 4], S[0, 5] = r_m[2], -r_m[1]
    S[1, 3], S[1, 5] = -r_m[2], r_m[0]
    S[2, 3], S[2, 4] = r_m[1], -r_m[0]
    w = v6[3:].copy()
    A_c = _gemm(_gemm(S, A6), S.T.copy())
    v_c = np.dot(S, v6)
    spin = _cross(w, _cross(w, r_m))
    v_c_free = np.dot(S, v6_free)
    for i in range(3):
        v_c_free[i] = v_c_free[i] + dt_s * spin[i]
    fn, friction = solve_contact(law, mu, n, depth_m, v_c, v_c_free, A_c, dt_s, sweeps, sigma_m_s)
    force = np.empty(3)
    for i in range(3):
        force[i] = fn * n[i] + friction[i]
    if fn <= 0.0:
        return fn, friction, force, v6_free
    g = np.empty(6)  # S.T @ force: numpy's transposed gemv sums in order, no fma
    for j in range(6):
        s = 0.0
        for i in range(3):
            s += S[i, j] * force[i]
        g[j] = s
    push = np.dot(A6, g)
    out = np.empty(6)
    for j in range(6):
        out[j] = v6_free[j] + dt_s * push[j]
    return fn, friction, force, out
