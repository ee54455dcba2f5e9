"""Each list of choices has one home; the lists that name the same things agree."""

from __future__ import annotations

import pytest

from haptics.config import CONTACT_MODEL_CHOICES
from haptics.renderer import NORMAL_MODELS
from scene.materials import CONTACT_MODELS
from teleop.config import CONTROLLER_MODES, FORCE_LAWS, ControllerConfig
from teleop.config_io import config_from_dict
from teleop.experiments.seed000 import METHODS


def test_the_contact_model_choices_are_the_renderers_normal_models_and_material() -> None:
    assert ("material", *NORMAL_MODELS) == CONTACT_MODEL_CHOICES
    assert set(CONTACT_MODELS) <= set(NORMAL_MODELS)


def test_seed000_compares_the_force_laws_other_than_001s_impedance() -> None:
    assert set(METHODS) == set(FORCE_LAWS) - {"impedance"}


def test_an_unknown_controller_mode_is_refused_naming_the_choices() -> None:
    """It used to be checked only when a Session was built."""
    assert CONTROLLER_MODES == ("impedance", "hybrid_force")
    for mode in CONTROLLER_MODES:
        assert ControllerConfig(mode=mode).mode == mode
    with pytest.raises(ValueError, match=r"mode='admittance'; use one of impedance, hybrid_force"):
        ControllerConfig(mode="admittance")
    data = {"teleop": {"controller": {"mode": "admittance"}}}
    with pytest.raises(ValueError, match=r"config\.teleop\.controller: .*'admittance'"):
        config_from_dict(data)  # a scenario file or the page's settings
