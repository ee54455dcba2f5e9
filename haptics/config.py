"""Configuration section owned by `haptics/`: the contact model and the feedback chain."""

from __future__ import annotations

from dataclasses import dataclass

CONTACT_MODEL_CHOICES = ("material", "rigid", "hertz", "kelvin_voigt", "pybullet")
FRICTION_MODEL_CHOICES = ("coulomb", "hertz", "none")


@dataclass(frozen=True)
class HapticsConfig:
    """How the force the operator feels is rendered.

    Args:
        contact_model: "material" (each material's default), "rigid" (003 eq 6), "hertz"
            (000 eq 11), "kelvin_voigt" (003 eq 13) or "pybullet" (the simulation's own force).
        friction_model: "coulomb" (003 eq 12), "hertz" (000 eq 13) or "none".
        v_sigma_m_s: 003 eq 12's velocity threshold.
        hertz_friction_delta: 000 eq 13's delta (viscous term delta sqrt(K) v_e; 0 = off).
        impulse: add 003 eq 8-11's impact impulse at rigid contact onset.
        ramp, ramp_t0_s, ramp_shape, ramp_release_s: 003 eq 17's variable stiffness S(t): rise
            time t0 (<= 0.1 s), "linear" or "smoothstep", and how long a separation must last
            before the next contact restarts the ramp.
        lowpass, lowpass_cutoff_hz, lowpass_order: Butterworth low-pass on the feedback (003:
            35 Hz).
        passivity: run the time-domain passivity controller (the observer always runs).
        force_scale: slave-to-master force scaling.
        max_force_rate_n_per_s: force-rate limit on the feedback (0 = off).
        max_feedback_force_n: the master's maximum force (Omega.3: 12 N); the clamp is last.
    """

    contact_model: str = "material"
    friction_model: str = "coulomb"
    v_sigma_m_s: float = 0.005
    hertz_friction_delta: float = 0.0
    impulse: bool = True
    ramp: bool = True
    ramp_t0_s: float = 0.05
    ramp_shape: str = "linear"
    ramp_release_s: float = 0.02
    lowpass: bool = True
    lowpass_cutoff_hz: float = 35.0
    lowpass_order: int = 2
    passivity: bool = True
    force_scale: float = 1.0
    max_force_rate_n_per_s: float = 0.0
    max_feedback_force_n: float = 12.0
