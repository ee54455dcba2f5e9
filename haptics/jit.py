"""Compiled kernels: numba's `njit` with an on-disk cache, typed for mypy.

The haptic loop's dense linear algebra runs on 6- and 7-element arrays, where numpy spends
~1 us of call overhead per operation and the arithmetic itself is a few ns. A kernel does the
whole chain in one call. `cache=True` keeps the machine code in `__pycache__` beside the source,
so only the first process on a new checkout compiles (seconds); later ones load it (~0.1 s).
`nogil=True` lets a solver thread (the MPC's) run beside a tick that is inside a kernel.

Kernels compile per argument type: callers pass arrays they made themselves (float64,
C-contiguous, writeable), so one signature serves every tick, and `Session` calls each kernel
once at construction, so no tick ever compiles.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from scene.jit import kernel as kernel  # the one decorator, shared with scene's kernels

# A (3,) vector as three floats: a kernel taking one has a single signature whatever array
# (read-only, strided) the floats came from.
Vec3 = tuple[float, float, float]


@kernel
def spd_solve_upper(
    A: npt.NDArray[np.float64], B: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Solves A X = B (B: (n, m)) for symmetric positive definite A, reading A's upper triangle.

    Cholesky A = U^T U by columns, then two triangular solves per column of B. A matrix that is
    not positive definite (it should never happen) falls back to an LU solve of the symmetrised
    matrix, as `haptics.dynamics.spd_solve` does.
    """
    n = A.shape[0]
    U = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= U[k, j] * U[k, j]
        if not s > 0.0:
            full = np.triu(A) + np.triu(A, 1).T
            return np.ascontiguousarray(np.linalg.solve(full, np.ascontiguousarray(B)))
        d = np.sqrt(s)
        U[j, j] = d
        for i in range(j + 1, n):
            s = A[j, i]
            for k in range(j):
                s -= U[k, j] * U[k, i]
            U[j, i] = s / d
    X = np.empty((n, B.shape[1]))
    for c in range(B.shape[1]):
        for i in range(n):  # U^T y = b
            s = B[i, c]
            for k in range(i):
                s -= U[k, i] * X[k, c]
            X[i, c] = s / U[i, i]
        for i in range(n - 1, -1, -1):  # U x = y
            s = X[i, c]
            for k in range(i + 1, n):
                s -= U[i, k] * X[k, c]
            X[i, c] = s / U[i, i]
    return X


@kernel
def matmul(A: npt.NDArray[np.float64], B: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A @ B by loops: for 6x7 operands a BLAS call costs more than the arithmetic."""
    n, k = A.shape
    m = B.shape[1]
    C = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            s = 0.0
            for p in range(k):
                s += A[i, p] * B[p, j]
            C[i, j] = s
    return C


@kernel
def matvec(A: npt.NDArray[np.float64], x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """A @ x by loops (see `matmul`)."""
    n, k = A.shape
    y = np.zeros(n)
    for i in range(n):
        s = 0.0
        for p in range(k):
            s += A[i, p] * x[p]
        y[i] = s
    return y
