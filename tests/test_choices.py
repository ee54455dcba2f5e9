"""Each list of choices has one home; the lists that name the same things agree."""

from __future__ import annotations

from haptics.config import CONTACT_MODEL_CHOICES
from haptics.renderer import NORMAL_MODELS
from scene.materials import CONTACT_MODELS
from teleop.config import FORCE_LAWS
from teleop.experiments.seed000 import METHODS


def test_the_contact_model_choices_are_the_renderers_normal_models_and_material() -> None:
    assert ("material", *NORMAL_MODELS) == CONTACT_MODEL_CHOICES
    assert set(CONTACT_MODELS) <= set(NORMAL_MODELS)


def test_seed000_compares_the_force_laws_other_than_001s_impedance() -> None:
    assert set(METHODS) == set(FORCE_LAWS) - {"impedance"}
