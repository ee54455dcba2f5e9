"""`HapticRenderer`: contact model, friction and feedback chain, composed for `Session.step`.

Per tick: normal force by the contact model (a dispatch table) from `scene.contact_laws`, the laws
the simulated slave feels; the impact impulse at rigid onset (003 eq 8-11), spread as a half sine
over the Hertz contact duration of the material (Johnson 1985) instead of one tick; friction from
the normal force without the impulse (003 eq 12's F_n is the contact's, not the momentum
change's); then the feedback chain S(t) -> scale -> low-pass -> rate limit -> clamp -> passivity
controller -> clamp (the device limit stays last). The math is `render_step`, a pure function of
(params, state, input); the class only holds the state between ticks.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from haptics.config import CONTACT_MODEL_CHOICES, FRICTION_MODEL_CHOICES, HapticsConfig
from haptics.dynamics import SlaveDynamics
from haptics.feedback import (
    RAMP_SHAPES,
    LowPass,
    LowPassState,
    RampState,
    clamp_force_norm,
    clamp_norm3,
    design_lowpass,
    lowpass_init,
    lowpass_step,
    ramp_step,
    rate_limit,
    sos_step,
)
from haptics.friction import coulomb_threshold_friction, hertz_corrected_friction
from haptics.jit import Vec3, kernel
from haptics.passivity import MIN_SPEED_M_S as _MIN_SPEED_M_S
from haptics.passivity import Balance, PassivityState, passivity_port, passivity_step
from haptics.rigid import (
    dynamics_based_force,
    normal_component,
    normal_effective_mass_kg,
)
from haptics.soft import DeformationState, deformation_rates
from scene.contact import ContactRecord
from scene.contact_laws import (
    LAW_MODELS,
    ContactLaw,
    half_sine_share,
    hertz_impact_duration_s,
    hunt_crossley_force_n,
    kelvin_voigt_force_n,
    law_for,
    restitution_impulse_n_s,
)
from scene.frozen import fast_init
from scene.materials import Material, get_material


@dataclass(frozen=True)
class MaterialTerms:
    """A material and what the renderer derives from it once."""

    material: Material
    model: str
    kv_stiffness_n_per_m: float  # Kelvin-Voigt k: Hertz linearised at the working depth
    kv_damping_n_s_per_m: float  # b = 2 zeta sqrt(k m)
    law: ContactLaw  # the law the simulated slave feels for this material


@dataclass(frozen=True)
class RendererParams:
    """Everything fixed between scene changes: the section, each object's material terms, the
    filter design. `terms` maps object names (the contact record's `body`) to material terms;
    anything else the tool touches (the floor) renders as `fallback`."""

    config: HapticsConfig
    terms: dict[str, MaterialTerms]
    fallback: MaterialTerms
    tool_radius_m: float
    dt_s: float
    lowpass: LowPass | None
    soft_depth_m: float

    @staticmethod
    def build(
        config: HapticsConfig,
        materials: dict[str, Material] | Material,
        tool_radius_m: float,
        dt_s: float,
        soft_depth_m: float = 0.005,
    ) -> RendererParams:
        """Checks the section and resolves each object's model, naming any bad field.

        Args:
            config: the haptics section.
            materials: object name -> material (one `Material` renders everything the same).
            tool_radius_m: the tool sphere's radius.
            dt_s: the tick.
            soft_depth_m: depth at which Hertz is linearised for Kelvin-Voigt's k.
        """
        if config.contact_model not in CONTACT_MODEL_CHOICES:
            raise ValueError(
                f"haptics: contact_model={config.contact_model!r}; use one of "
                f"{', '.join(CONTACT_MODEL_CHOICES)}"
            )
        if config.friction_model not in FRICTION_MODEL_CHOICES:
            raise ValueError(
                f"haptics: friction_model={config.friction_model!r}; use one of "
                f"{', '.join(FRICTION_MODEL_CHOICES)}"
            )
        if config.ramp_shape not in RAMP_SHAPES:
            raise ValueError(f"haptics: ramp_shape={config.ramp_shape!r}; use {list(RAMP_SHAPES)}")
        if not 0.0 < config.ramp_t0_s <= 0.1:
            raise ValueError(f"haptics: ramp_t0_s must be in (0, 0.1] s, got {config.ramp_t0_s}")
        for name in ("v_sigma_m_s", "max_feedback_force_n", "force_scale"):
            value = getattr(config, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"haptics: {name} must be > 0, got {value}")
        for name in ("hertz_friction_delta", "max_force_rate_n_per_s", "ramp_release_s"):
            value = getattr(config, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"haptics: {name} must be >= 0, got {value}")
        if not (math.isfinite(tool_radius_m) and tool_radius_m > 0):
            raise ValueError(f"haptics: tool_radius_m must be > 0, got {tool_radius_m}")
        if isinstance(materials, Material):
            materials = {"*": materials}
        terms = {
            name: _terms(config, m, tool_radius_m, soft_depth_m) for name, m in materials.items()
        }
        fallback = (
            next(iter(terms.values()))
            if "*" in terms
            else _terms(config, get_material("wood"), tool_radius_m, soft_depth_m)
        )
        lp = (
            design_lowpass(config.lowpass_cutoff_hz, dt_s, config.lowpass_order)
            if config.lowpass
            else None
        )
        return RendererParams(config, terms, fallback, tool_radius_m, dt_s, lp, soft_depth_m)

    def with_materials(self, materials: dict[str, Material]) -> RendererParams:
        """The same parameters for a changed scene (a material change, a new obstacle)."""
        terms = {
            name: _terms(self.config, m, self.tool_radius_m, self.soft_depth_m)
            for name, m in materials.items()
        }
        return replace(self, terms=terms)

    def terms_for(self, body: str) -> MaterialTerms:
        """The material terms of the object named `body`."""
        return self.terms.get(body, self.fallback)

    @property
    def model(self) -> str:
        """The model of the first object (the one a single-material session uses)."""
        return next(iter(self.terms.values()), self.fallback).model


def _terms(
    config: HapticsConfig, material: Material, tool_radius_m: float, soft_depth_m: float
) -> MaterialTerms:
    model = material.default_model if config.contact_model == "material" else config.contact_model
    law = law_for(material, tool_radius_m, soft_depth_m, model if model in LAW_MODELS else "")
    return MaterialTerms(material, model, law.kv_stiffness_n_per_m, law.kv_damping_n_s_per_m, law)


@fast_init
@dataclass(frozen=True)
class RenderInput:
    """What the renderer reads each tick.

    Attributes:
        dyn: the slave's terms at the start of the tick.
        tau_task_nm: (nq,) M qdd_d + V(q, qd_d), from the slave controller.
        contact: the tool's contact after the physics step.
        master_velocity_m_s: (3,) the master handle's velocity (passivity port).
        t_s: simulated time of the tick.
    """

    dyn: SlaveDynamics
    tau_task_nm: npt.NDArray[np.float64]
    contact: ContactRecord
    master_velocity_m_s: npt.NDArray[np.float64]
    t_s: float


@fast_init
@dataclass(frozen=True)
class ImpactState:
    """The impulse being delivered: when its contact began, its size and its duration."""

    onset_s: float = 0.0
    impulse_n_s: float = 0.0
    duration_s: float = 0.0


@fast_init
@dataclass(frozen=True)
class RendererState:
    """What the renderer carries from tick to tick."""

    ramp: RampState = field(default_factory=RampState)
    impact: ImpactState = field(default_factory=ImpactState)
    deformation: DeformationState = field(default_factory=DeformationState)
    lowpass_z: LowPassState | None = None
    previous_feedback_n: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    passivity: PassivityState = field(default_factory=PassivityState)
    rejected_inputs: int = 0


@fast_init
@dataclass(frozen=True)
class RenderOutput:
    """One tick of rendering.

    Attributes:
        model: the contact model that rendered it ("" when nothing was touched).
        normal_force_n: F_n along the contact normal (impulse included), >= 0.
        impulse_n: the impact impulse's share of F_n this tick (003 eq 8-11).
        friction_force_n: (3,) F_t on the tool.
        contact_force_n: (3,) F_n n + F_t, before feedback shaping (slave side).
        ramp: S(t) in [0, 1].
        feedback_force_n: (3,) the force on the master (after the whole chain).
        clamped: whether the device clamp cut the force.
        passivity_alpha: the passivity controller's damping this tick (N s/m).
        passivity_energy_j: the observer's balance (negative = energy injected).
    """

    model: str
    normal_force_n: float
    impulse_n: float
    friction_force_n: npt.NDArray[np.float64]
    contact_force_n: npt.NDArray[np.float64]
    ramp: float
    feedback_force_n: npt.NDArray[np.float64]
    clamped: bool
    passivity_alpha: float
    passivity_energy_j: float


def _rigid(
    p: RendererParams, m: MaterialTerms, d: DeformationState, inp: RenderInput
) -> tuple[float, DeformationState]:
    wrench = dynamics_based_force(inp.dyn, inp.tau_task_nm)
    return normal_component(wrench, inp.contact.normal_world), d


def _hertz(
    p: RendererParams, m: MaterialTerms, d: DeformationState, inp: RenderInput
) -> tuple[float, DeformationState]:
    depth = inp.contact.penetration_m
    d, rate, _ = deformation_rates(d, depth, p.dt_s)
    return hunt_crossley_force_n(m.law.hertz_gain, m.law.hc_lambda, depth, rate), d


def _kelvin_voigt(
    p: RendererParams, m: MaterialTerms, d: DeformationState, inp: RenderInput
) -> tuple[float, DeformationState]:
    d, xd, xdd = deformation_rates(d, inp.contact.penetration_m, p.dt_s)
    f = kelvin_voigt_force_n(
        m.law.kv_mass_kg,
        m.law.kv_damping_n_s_per_m,
        m.law.kv_stiffness_n_per_m,
        inp.contact.penetration_m,
        xd,
        xdd,
    )
    return f, d


def _pybullet(
    p: RendererParams, m: MaterialTerms, d: DeformationState, inp: RenderInput
) -> tuple[float, DeformationState]:
    return inp.contact.normal_force_n, d


NormalModel = Callable[
    [RendererParams, MaterialTerms, DeformationState, RenderInput], tuple[float, DeformationState]
]
NORMAL_MODELS: dict[str, NormalModel] = {
    "rigid": _rigid,
    "hertz": _hertz,
    "kelvin_voigt": _kelvin_voigt,
    "pybullet": _pybullet,
}


def _friction(
    p: RendererParams, m: MaterialTerms, fn: float, v_t: npt.NDArray[np.float64], depth_m: float
) -> npt.NDArray[np.float64]:
    cfg, mat = p.config, m.material
    if cfg.friction_model == "coulomb":
        return coulomb_threshold_friction(mat.friction_coefficient, fn, v_t, cfg.v_sigma_m_s)
    if cfg.friction_model == "hertz":
        return hertz_corrected_friction(
            mat.friction_coefficient,
            fn,
            mat.poisson_ratio,
            p.tool_radius_m,
            max(depth_m, 0.0),
            v_t,
            cfg.hertz_friction_delta,
            m.kv_stiffness_n_per_m,
            cfg.v_sigma_m_s,
        )
    return np.zeros(3)


def _finite_input(inp: RenderInput) -> bool:
    """One cheap check over every float the renderer reads (NaN and inf propagate into the sum)."""
    c = inp.contact
    total = _sum_of_squares(
        inp.dyn.v_world_tool, inp.tau_task_nm, inp.master_velocity_m_s, c.normal_world
    )
    return math.isfinite(total + c.penetration_m + c.normal_force_n + inp.t_s)


@kernel
def _sum_of_squares(
    a: npt.NDArray[np.float64],
    b: npt.NDArray[np.float64],
    c: npt.NDArray[np.float64],
    d: npt.NDArray[np.float64],
) -> float:
    """The sum of every element squared: finite iff all are finite (and not huge)."""
    # One loop per argument: they may differ in type (a read-only array is another type).
    total = 0.0
    for i in range(a.shape[0]):
        total += a[i] * a[i]
    for i in range(b.shape[0]):
        total += b[i] * b[i]
    for i in range(c.shape[0]):
        total += c[i] * c[i]
    for i in range(d.shape[0]):
        total += d[i] * d[i]
    return total


_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False


def _impact_at_onset(
    inp: RenderInput, law: ContactLaw, n: npt.NDArray[np.float64], approach_m_s: float
) -> ImpactState:
    """003 eq 8-11's impulse M_x (1 + e) u of the impact beginning now, and how long the
    material's Hertz contact lasts at this approach speed (at least one tick)."""
    mass = normal_effective_mass_kg(inp.dyn, n)
    impulse = restitution_impulse_n_s(mass, approach_m_s, law.restitution)
    duration = hertz_impact_duration_s(mass, law.hertz_gain, approach_m_s)
    return ImpactState(inp.t_s, impulse, duration)


_NO_SECTIONS = np.zeros((0, 5))  # a renderer without the low-pass: no sections to run
_NO_STATE = np.zeros((0, 2, 3))


def _shaped_feedback(
    p: RendererParams,
    passivity: PassivityState,
    z: LowPassState | None,
    f: npt.NDArray[np.float64],
    s: float,
    mv: npt.NDArray[np.float64],
) -> tuple[LowPassState | None, npt.NDArray[np.float64], bool, PassivityState, float]:
    """The feedback chain without a rate limit (scale by S(t), low-pass, clamp, passivity,
    clamp) in one compiled call: (low-pass state, feedback, clamped, passivity state, alpha).

    `lowpass_step`, `clamp_force_norm`, `passivity_step` and `clamp_force_norm` in turn, by
    their own kernels (tests/test_feedback_chain.py compares the floats); the vectors go in as
    floats, so a read-only array never makes numba compile another signature.
    """
    cfg = p.config
    fx, fy, fz = f.tolist()
    vx, vy, vz = mv.tolist()
    lp = p.lowpass
    out, z_new, clamped, alpha, balance = _feedback_chain(
        (fx, fy, fz),
        float(cfg.force_scale * s),  # floats and bools: one compiled signature
        _NO_SECTIONS if lp is None else lp.coefficients,
        _NO_STATE if z is None else z,
        float(cfg.max_feedback_force_n),
        (vx, vy, vz),
        float(p.dt_s),
        bool(cfg.passivity),
        (passivity.energy_j, passivity.dissipated_j, passivity.active_ticks),
    )
    return (None if lp is None else z_new), out, clamped, PassivityState(*balance), alpha


@kernel
def _feedback_chain(
    f: Vec3,
    gain: float,
    sections: npt.NDArray[np.float64],
    z: LowPassState,
    max_force_n: float,
    mv: Vec3,
    dt_s: float,
    control: bool,
    balance: Balance,
) -> tuple[npt.NDArray[np.float64], LowPassState, bool, float, Balance]:
    """`_shaped_feedback`'s arithmetic: `sos_step`, `clamp_norm3`, `passivity_port` and
    `clamp_norm3`, the kernels the pure functions run, composed in one compiled call."""
    x = np.empty(3)
    x[0], x[1], x[2] = gain * f[0], gain * f[1], gain * f[2]
    z_new, y = sos_step(sections, z, x)
    g, clamped = clamp_norm3((y[0], y[1], y[2]), max_force_n)
    g, alpha, balance = passivity_port(g, mv, dt_s, control, balance, _MIN_SPEED_M_S)
    g, clamped_again = clamp_norm3(g, max_force_n)
    out = np.empty(3)
    out[0], out[1], out[2] = g
    return out, z_new, clamped or clamped_again, alpha, balance


def render_step(
    p: RendererParams, state: RendererState, inp: RenderInput
) -> tuple[RendererState, RenderOutput]:
    """Renders one tick. A non-finite input is counted and answered with a zero contact force
    (the chain still runs, so the feedback fades through the filters instead of jumping)."""
    cfg, contact = p.config, inp.contact
    ok = _finite_input(inp)
    rejected = state.rejected_inputs + (0 if ok else 1)
    in_contact = ok and contact.in_contact
    # The ramp's bookkeeping also finds contact onsets (with hysteresis) for the impulse, so it
    # runs even when S(t) is switched off.
    ramp_state, s, onset = ramp_step(
        state.ramp, in_contact, inp.t_s, cfg.ramp_t0_s, cfg.ramp_release_s, cfg.ramp_shape
    )
    if not cfg.ramp:
        s = 1.0
    deformation = state.deformation
    impact = state.impact
    fn = impulse = 0.0
    ft = _ZERO3
    model = ""
    if in_contact:
        n = contact.normal_world
        terms = p.terms_for(contact.body)
        model = terms.model
        fn, deformation = NORMAL_MODELS[model](p, terms, deformation, inp)
        v = inp.dyn.v_world_tool[:3]
        vn = float(v @ n)
        if model == "rigid" and cfg.impulse:
            if onset:
                impact = _impact_at_onset(inp, terms.law, n, -vn)
            if impact.impulse_n_s > 0.0:
                share = half_sine_share(inp.t_s - impact.onset_s, p.dt_s, impact.duration_s)
                impulse = impact.impulse_n_s * share / p.dt_s
        # 003 eq 12's F_n is the contact's normal force: the impulse is the momentum change of
        # the impact, not a load on the surface (with it, a 20 mm/s slide at a 0.1 m/s
        # approach rendered 211.9 N of friction for one tick instead of 7 N).
        ft = _friction(p, terms, fn, v - vn * n, contact.penetration_m)
        fn += impulse
        f = fn * n + ft
    else:
        deformation = DeformationState()
        impact = ImpactState()
        f = _ZERO3
    z = state.lowpass_z
    if p.lowpass is not None and z is None:
        z = lowpass_init(p.lowpass)
    mv = inp.master_velocity_m_s if ok else _ZERO3
    if cfg.max_force_rate_n_per_s > 0.0:
        # The rate limit sits between the low-pass and the clamp: the chain step by step.
        out = (cfg.force_scale * s) * f
        if p.lowpass is not None and z is not None:
            z, out = lowpass_step(p.lowpass, z, out)
        out = rate_limit(state.previous_feedback_n, out, cfg.max_force_rate_n_per_s * p.dt_s)
        out, clamped = clamp_force_norm(out, cfg.max_feedback_force_n)
        passivity, out, alpha = passivity_step(state.passivity, out, mv, p.dt_s, cfg.passivity)
        out, clamped_again = clamp_force_norm(out, cfg.max_feedback_force_n)
        clamped = clamped or clamped_again
    else:
        z, out, clamped, passivity, alpha = _shaped_feedback(p, state.passivity, z, f, s, mv)
    new_state = RendererState(ramp_state, impact, deformation, z, out, passivity, rejected)
    return new_state, RenderOutput(
        model=model,
        normal_force_n=fn,
        impulse_n=impulse,
        friction_force_n=ft,
        contact_force_n=f,
        ramp=s,
        feedback_force_n=out,
        clamped=clamped,
        passivity_alpha=alpha,
        passivity_energy_j=passivity.energy_j,
    )


class HapticRenderer:
    """Holds the renderer's parameters and its state between ticks.

    Args:
        params: from `RendererParams.build`.
    """

    def __init__(self, params: RendererParams) -> None:
        self.params = params
        self.state = RendererState()
        # The tick's kernels once (numba compiles them, or loads its cache: ~0.07-0.1 s for the
        # finite check, which the first ticks used to pay), with the types a tick passes: the
        # contact record's normal is read-only, the hand's velocity at times too.
        _sum_of_squares(np.zeros(6), np.zeros(7), np.zeros(3), _ZERO3)
        _sum_of_squares(np.zeros(6), np.zeros(7), _ZERO3, _ZERO3)
        lp = params.lowpass
        z = None if lp is None else lowpass_init(lp)
        _shaped_feedback(params, PassivityState(), z, np.zeros(3), 1.0, np.zeros(3))
        if params.config.max_force_rate_n_per_s > 0.0:  # the step-by-step chain's kernels
            clamp_force_norm(np.zeros(3), params.config.max_feedback_force_n)
            passivity_step(PassivityState(), np.zeros(3), np.zeros(3), params.dt_s, True)

    def update_materials(self, materials: dict[str, Material]) -> None:
        """Takes a changed scene (between ticks)."""
        self.params = self.params.with_materials(materials)

    def step(self, inp: RenderInput) -> RenderOutput:
        """Renders one tick and keeps the new state."""
        self.state, out = render_step(self.params, self.state, inp)
        return out
