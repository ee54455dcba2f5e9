"""The compiled contact solve (scene/_contact_kernel.py) against the numpy functions it replaced
in the world's step (scene/world.py `tool_contact`, `solve_contact`; scene/contact_laws.py):
bit for bit on random inputs, every law model, touching and not, sticking and sliding."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from scene import _contact_kernel as kernel
from scene.contact_laws import (
    friction_in_plane_n,
    implicit_normal_force_n,
    law_for,
)
from scene.materials import get_material
from scene.world import CONTACT_SWEEPS, SLIP_SIGMA_M_S, tool_contact

DT_S = 1e-3
# One material of each law model (wood: rigid, foam: Hertz, sponge: Kelvin-Voigt).
LAWS = {m: law_for(get_material(m), 0.025, 0.005) for m in ("wood", "foam", "sponge")}


def _blas_sums_in_order_with_fma() -> bool:
    """Whether numpy's BLAS rounds as the kernel's hand-written sums assume: the small gemm in
    order with one fma per term, the transposed gemv (S.T @ force) in order without fma, and
    ddot of 3 in order (OpenBLAS's Haswell kernels, the AMD hosts). Elsewhere (e.g. its SkylakeX
    kernels on an AVX-512 Xeon, whose dgemv_t rounds otherwise) they agree to rounding only."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        A, B = rng.normal(size=(3, 6)), rng.normal(size=(6, 6))
        if not np.array_equal(kernel._gemm(A, B), A @ B):
            return False
        f = rng.normal(size=3)
        in_order = [A[0, j] * f[0] + A[1, j] * f[1] + A[2, j] * f[2] for j in range(6)]
        if not np.array_equal(np.array(in_order), A.T @ f):
            return False
        if kernel._dot3(f, B[0, :3].copy()) != float(f @ B[0, :3]):
            return False
    return True


EXACT = _blas_sums_in_order_with_fma()


def _same(a: object, b: object) -> None:
    """Equal bit for bit (or to 1e-9 relative where numpy's BLAS rounds otherwise)."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if EXACT:
        np.testing.assert_array_equal(x, y)
    else:
        # A last-bit difference in S.T @ force passes through the implicit Kelvin-Voigt solve
        # and the friction sweeps, which amplify it (measured on an AVX-512 Xeon: 5.5e-11
        # relative on the sponge); a wrong formula differs in the leading digits.
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)


def test_hypot_is_cpythons_not_libms() -> None:
    """libm's hypot rounds otherwise in ~0.1 % of pairs; the kernel's must be math.hypot's."""
    rng = np.random.default_rng(1)
    xs = rng.normal(size=(40000, 2)) * 10.0 ** rng.uniform(-12, 4, size=(40000, 2))
    specials = [0.0, -0.0, 5e-324, 1e-310, 1e308, math.inf, -math.inf, 3.0, -4.0]
    pairs = [(float(a), float(b)) for a, b in xs] + [(a, b) for a in specials for b in specials]
    for a, b in pairs:
        assert kernel._hypot(a, b) == math.hypot(a, b), (a, b)
    assert (
        math.isnan(kernel._hypot(math.nan, 1.0)) and kernel._hypot(math.nan, math.inf) == math.inf
    )


def test_friction_in_plane_matches_the_float_solve() -> None:
    rng = np.random.default_rng(2)
    on_cone = 0
    for _ in range(5000):
        limit = 10.0 ** rng.uniform(-2, 2)
        u1, u2 = rng.normal(size=2) * 10.0 ** rng.uniform(-5, 0)
        g11, g22 = rng.uniform(0.0, 1e-3, size=2)
        g12 = rng.uniform(-0.9, 0.9) * math.sqrt(g11 * g22)
        reg = SLIP_SIGMA_M_S / limit
        ref = friction_in_plane_n(limit, u1, u2, g11, g12, g22, reg)
        assert kernel.friction_in_plane_n(limit, u1, u2, g11, g12, g22, reg) == ref
        on_cone += math.hypot(*ref) >= limit * (1.0 - 1e-9)
    assert 500 < on_cone < 4500  # both regimes: sliding on the cone and sticking inside it


@pytest.mark.parametrize("material", list(LAWS))
def test_implicit_normal_force_matches_each_law(material: str) -> None:
    law = LAWS[material]
    vec = kernel.law_vector(law)
    rng = np.random.default_rng(3)
    pushing = 0
    for _ in range(3000):
        depth = rng.normal() * 1e-3
        rate, free_rate = rng.normal(size=2) * 0.05
        mass = 10.0 ** rng.uniform(-1, 1)
        ref = implicit_normal_force_n(law, depth, rate, free_rate, mass, DT_S)
        assert kernel.implicit_normal_force_n(vec, depth, rate, free_rate, mass, DT_S) == ref
        pushing += ref > 0.0
    assert 300 < pushing < 2700


Array = npt.NDArray[np.float64]


def _random_contact(
    rng: np.random.Generator,
) -> tuple[float, Array, float, Array, Array, Array, Array]:
    """One contact as the world meets it: an SPD tool inverse mass, twists, a normal, a point."""
    G = rng.normal(size=(6, 6))
    A6: Array = G @ G.T * 10.0 ** rng.uniform(-2, 1) + 0.01 * np.eye(6)
    v6 = rng.normal(size=6) * 0.05
    v6_free = v6 + rng.normal(size=6) * 0.05
    n = rng.normal(size=3)
    n = n / np.linalg.norm(n) if rng.uniform() < 0.6 else np.array([0.0, 0.0, 1.0])
    r = rng.normal(size=3) * 0.01
    return float(rng.uniform(0.0, 1.0)), n, float(rng.normal() * 1e-3), r, A6, v6, v6_free


@pytest.mark.parametrize("material", list(LAWS))
def test_tool_contact_kernel_matches_the_numpy_step(material: str) -> None:
    """The world's per-contact step: F_n, friction, force and the next free twist."""
    law = LAWS[material]
    vec = kernel.law_vector(law)
    rng = np.random.default_rng(4)
    touching = sliding = 0
    for _ in range(300):
        mu, n, depth, r, A6, v6, v6_free = _random_contact(rng)
        ref = tool_contact(law, mu, n, depth, r, A6, v6, v6_free, DT_S)
        got = kernel.tool_contact(
            vec, mu, n, depth, r, A6, v6, v6_free, DT_S, CONTACT_SWEEPS, SLIP_SIGMA_M_S
        )
        for a, b in zip(got, ref, strict=True):
            _same(a, b)
        fn, friction = ref[0], ref[1]
        touching += fn > 0.0
        sliding += fn > 0.0 and float(np.linalg.norm(friction)) >= mu * fn * (1.0 - 1e-9) > 0.0
    assert 40 < touching < 280
    assert sliding > 10  # the friction's cone reached, not only its viscous regime
