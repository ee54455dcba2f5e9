"""The renderer's compiled feedback chain gives the same floats as its pure functions in turn.

Both run the same kernels (`clamp_norm3`, `passivity_port`, `sos_step`), so the bit-for-bit
comparison pins the chain's wiring (order, arguments); the property checks beside it catch a
kernel that stopped clamping or damping, which the comparison alone would pass.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from haptics.config import HapticsConfig
from haptics.feedback import clamp_force_norm, lowpass_init, lowpass_step
from haptics.passivity import PassivityState, passivity_step
from haptics.renderer import RendererParams, _shaped_feedback
from scene.materials import get_material


def _step_by_step(
    p: RendererParams,
    passivity: PassivityState,
    z: np.ndarray | None,
    f: np.ndarray,
    s: float,
    mv: np.ndarray,
) -> tuple[np.ndarray | None, np.ndarray, bool, PassivityState, float]:
    """The chain as render_step wrote it before the kernel."""
    cfg = p.config
    out = (cfg.force_scale * s) * f
    if p.lowpass is not None:
        assert z is not None
        z, out = lowpass_step(p.lowpass, z, out)
    out, clamped = clamp_force_norm(out, cfg.max_feedback_force_n)
    passivity, out, alpha = passivity_step(passivity, out, mv, p.dt_s, cfg.passivity)
    out, clamped_again = clamp_force_norm(out, cfg.max_feedback_force_n)
    return z, out, clamped or clamped_again, passivity, alpha


def _same(a: object, b: object) -> bool:
    """Bit-equal floats and arrays (NaN equal to NaN), recursively."""
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, PassivityState) and isinstance(b, PassivityState):
        return (
            _same(a.energy_j, b.energy_j)
            and _same(a.dissipated_j, b.dissipated_j)
            and a.active_ticks == b.active_ticks
        )
    return a == b


def _port_checks(
    p: RendererParams,
    before: PassivityState,
    after: PassivityState,
    out: np.ndarray,
    mv: np.ndarray,
    alpha: float,
) -> bool:
    """What the clamp and the damper must do, from their definitions: both sides of the
    comparison run the same kernels, so it alone would pass one that stopped doing it.

    The device limit holds; an acting damper zeroes the balance and, unless the last clamp cut
    its force, the force applied makes the port's balance exactly zero (f -> f - alpha v
    dissipates what the port generated). Returns whether that last check ran.
    """
    limit = p.config.max_feedback_force_n
    norm = float(np.linalg.norm(out))
    assert norm <= limit * (1.0 + 1e-12), out
    if alpha == 0.0:
        return False
    assert after.energy_j == 0.0, after
    if norm >= limit * (1.0 - 1e-9):
        return False
    balance = before.energy_j - float(out @ mv) * p.dt_s
    assert abs(balance) <= 1e-12 + 1e-9 * abs(before.energy_j), (balance, before)
    return True


@pytest.mark.parametrize("lowpass", [True, False])
@pytest.mark.parametrize("passivity", [True, False])
def test_fused_chain_matches_the_pure_functions(lowpass: bool, passivity: bool) -> None:
    config = HapticsConfig(lowpass=lowpass, passivity=passivity, force_scale=0.7)
    p = RendererParams.build(config, get_material("wood"), 0.01, 0.001, 0.002)
    rng = np.random.default_rng(16)
    fused_state = ref_state = PassivityState()
    fused_z = ref_z = None if p.lowpass is None else lowpass_init(p.lowpass)
    damped = clamped = balanced = 0
    for tick in range(3000):
        # noisy forces, every other 300 ticks pressing at ~2.5x the clamp (through the low-pass
        # too); hand speeds from rest to ~0.5 m/s; ramp values in [0, 1]
        press = 30.0 * (tick // 300 % 2)
        f = (rng.normal(0.0, 5.0, 3) + np.array([0.0, 0.0, press])) * (tick % 7 != 0)
        mv = rng.normal(0.0, 0.2, 3) * (tick % 11 != 0)
        s = float(rng.uniform()) if tick % 3 else 1.0
        if tick % 500 == 499:  # a negative balance, so the damper acts
            fused_state = ref_state = PassivityState(-0.05, ref_state.dissipated_j, 3)
        fused = _shaped_feedback(p, fused_state, fused_z, f, s, mv)
        ref = _step_by_step(p, ref_state, ref_z, f, s, mv)
        assert all(_same(a, b) for a, b in zip(fused, ref, strict=True)), (tick, fused, ref)
        before = fused_state
        fused_z, out, was_clamped, fused_state, alpha = fused
        balanced += _port_checks(p, before, fused_state, out, mv, alpha)
        ref_z, ref_state = ref[0], ref[3]
        damped += alpha > 0.0
        clamped += was_clamped
    # the comparison covered both the clamp and (with the controller on) the damper
    assert clamped > 100
    assert (damped > 10) == passivity
    assert (balanced > 10) == passivity


def test_fused_chain_non_finite_force() -> None:
    p = RendererParams.build(HapticsConfig(), get_material("wood"), 0.01, 0.001, 0.002)
    z = lowpass_init(p.lowpass) if p.lowpass is not None else None
    mv = np.array([0.01, 0.0, 0.0])
    for f in (np.array([np.nan, 0.0, 1.0]), np.array([np.inf, 0.0, 0.0])):
        fused = _shaped_feedback(p, PassivityState(-1.0), z, f, 1.0, mv)
        ref = _step_by_step(p, PassivityState(-1.0), z, f, 1.0, mv)
        assert all(_same(a, b) for a, b in zip(fused, ref, strict=True))
