"""Seed 000's slab variation (scene.slab_modulus_factors, slab_top_offsets_m): the simulated
slabs carry the drawn modulus and height, and bad values are refused by name."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from scene.config import SceneConfig
from scene.materials import get_material
from scene.robots import RobotModel
from scene.world import PhysicsWorld, layout_for, preset_boxes

SLABS = SceneConfig(preset="slabs")


def test_offsets_raise_and_lower_the_tops_and_keep_the_undersides(panda: RobotModel) -> None:
    layout = layout_for(panda, SLABS)
    nominal = preset_boxes(layout, SLABS)
    varied = preset_boxes(layout, replace(SLABS, slab_top_offsets_m=(0.002, -0.003, 0.0, 0.001)))
    for a, b, dz in zip(nominal, varied, (0.002, -0.003, 0.0, 0.001), strict=True):
        top_a = a.center_m[2] + a.half_extents_m[2]
        top_b = b.center_m[2] + b.half_extents_m[2]
        assert top_b - top_a == pytest.approx(dz, abs=1e-12)
        bottom_a = a.center_m[2] - a.half_extents_m[2]
        bottom_b = b.center_m[2] - b.half_extents_m[2]
        assert bottom_b == pytest.approx(bottom_a, abs=1e-12)


def test_the_world_simulates_each_slab_with_its_drawn_modulus(panda: RobotModel) -> None:
    factors = (1.0, 1.5, 0.5, 1.2)
    with PhysicsWorld(panda, replace(SLABS, slab_modulus_factors=factors)) as world:
        simulated = [m.youngs_modulus_pa for _, m in world._boxes]
        drawn = [world.laws[spec.name].hertz_gain for spec, _ in world._boxes]
    with PhysicsWorld(panda, SLABS) as world:
        nominal_gain = [world.laws[spec.name].hertz_gain for spec, _ in world._boxes]
    nominal = [get_material(name).youngs_modulus_pa for name in SLABS.slab_materials]
    assert simulated == pytest.approx([f * e for f, e in zip(factors, nominal, strict=True)])
    # The law the simulation applies (000 eq 11's K = 4/3 E* sqrt(R)) is built from the drawn
    # modulus: for these soft slabs E* is ~E_2 / (1 - nu_2^2), so K scales with the factor.
    assert [k / k0 for k, k0 in zip(drawn, nominal_gain, strict=True)] == pytest.approx(
        factors, rel=1e-3
    )


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("slab_modulus_factors", (1.0, 1.0), "2 values for 4"),
        ("slab_modulus_factors", (1.0, 0.0, 1.0, 1.0), "must be > 0"),
        ("slab_top_offsets_m", (0.0, -0.5, 0.0, 0.0), "below the table"),
    ],
)
def test_bad_variation_is_refused_naming_the_key(
    panda: RobotModel, key: str, value: tuple[float, ...], words: str
) -> None:
    with pytest.raises(ValueError, match=words):
        PhysicsWorld(panda, replace(SLABS, **{key: value}))


def test_the_draws_are_within_the_stated_spreads_and_differ_per_run() -> None:
    from teleop.experiments.seed000 import SLAB_HEIGHT_SPREAD_M, SLAB_MODULUS_SPREAD, slab_draw

    draws = [slab_draw(r) for r in range(8)]
    assert slab_draw(3) == draws[3]  # seeded: a rerun draws the same slabs
    for d in draws:
        assert all(
            1 / SLAB_MODULUS_SPREAD <= f <= SLAB_MODULUS_SPREAD for f in d["slab_modulus_factors"]
        )
        assert all(abs(o) <= SLAB_HEIGHT_SPREAD_M for o in d["slab_top_offsets_m"])
    assert len({d["slab_modulus_factors"] for d in draws}) == len(draws)


@pytest.mark.slow
def test_runs_differ_by_their_slabs_not_only_by_sensor_noise(panda: RobotModel) -> None:
    from teleop.experiments.seed000 import run_crossing

    # CFE has no estimator, so no sensor noise: what differs between its runs is the slabs.
    def force(seed: int, vary: bool) -> np.ndarray:
        run = run_crossing(
            panda, "panda", "cfe", 10.0, seed=seed, start_y_m=0.0, end_y_m=1e-4, vary_slabs=vary
        )
        assert (run["slab_draw"] is not None) == vary
        return run["force_n"]

    run_1 = force(1, True)
    # The ablation: run 1 without its draw presses the nominal slabs, and its force moves.
    assert np.abs(run_1 - force(1, False)).max() > 0.1  # N: beyond any sensor's noise floor
    assert np.abs(run_1 - force(0, True)).max() > 0.1  # and run 0 meets other slabs than run 1


def test_a_ramped_muscle_is_part_way_between_its_two_states_by_hand() -> None:
    from teleop.experiments.seed000 import _ramp_fraction, blend_materials

    relaxed, contracted = get_material("forearm_relaxed"), get_material("forearm_contracted")
    # Smoothstep 3x^2 - 2x^3: a quarter of the way in time is 0.15625 of the way in value.
    assert _ramp_fraction(0.05, 0.2) == pytest.approx(3 * 0.25**2 - 2 * 0.25**3)
    assert (_ramp_fraction(-1.0, 0.2), _ramp_fraction(0.2, 0.2), _ramp_fraction(0.1, 0.0)) == (
        0.0,
        1.0,
        1.0,
    )
    half = blend_materials(relaxed, contracted, 0.5)
    assert half.youngs_modulus_pa == pytest.approx(70e3)  # (20 + 120) / 2 kPa
    assert half.restitution == pytest.approx(0.125)  # (0.10 + 0.15) / 2
    assert blend_materials(relaxed, contracted, 1.0) == contracted
    with pytest.raises(ValueError, match="s must be in"):
        blend_materials(relaxed, contracted, 1.5)


def test_the_controllers_models_read_the_catalogue_not_the_drawn_modulus(panda: RobotModel) -> None:
    # CFE's Hertz model and the MPC's read Session.model_material; the simulation runs the draw.
    from teleop.config import Config
    from teleop.session import Session

    factors = (1.0, 2.0, 0.5, 1.0)
    base = Config()
    config = replace(base, scene=replace(base.scene, preset="slabs", slab_modulus_factors=factors))
    with Session(config, robot=panda) as session:
        truth = session.world.materials()
        for i, (name, f) in enumerate(zip(SLABS.slab_materials, factors, strict=True)):
            body = f"slab_{i}_{name}"
            catalogue = get_material(name, config.scene.material_set)
            assert truth[body].youngs_modulus_pa == pytest.approx(f * catalogue.youngs_modulus_pa)
            assert session.model_material(body) == catalogue
        with pytest.raises(KeyError):
            session.model_material("no_such_body")


@pytest.mark.slow
def test_cfe_in_a_drawn_run_is_handed_the_catalogue_material(panda: RobotModel) -> None:
    # End to end: the hybrid controller's law input (teleop.session) goes through
    # model_material, so the estimator CFE reads from holds the catalogue's material.
    from teleop.config import Config
    from teleop.experiments.seed000 import _continuous_config, slab_draw
    from teleop.master.sources import WaypointPath
    from teleop.runtime import run_deterministic
    from teleop.session import Session

    config: Config = _continuous_config("panda", "cfe", 5.0, 25.0, slab_draw(0))
    z = -config.scene.clearance_m
    times = np.array([0.0, 2.0, 3.0])
    points = np.array([[0.0, 0.0, z], [0.0, -0.1, z], [0.0, -0.1, z]])
    path = WaypointPath(times, points / config.teleop.mapping.scale, blend="linear")
    with Session(config, source=path, robot=panda) as session:
        run_deterministic(session, 3000)
        estimator = session.contact_estimator
        assert estimator is not None and estimator.material is not None  # it touched a slab
        name = estimator.material.name
        truth = next(
            m
            for body, m in session.world.materials().items()
            if body.startswith("slab_") and m.name == name
        )
    catalogue = get_material(name, config.scene.material_set)
    assert truth.youngs_modulus_pa != pytest.approx(catalogue.youngs_modulus_pa)  # drawn
    assert estimator.material == catalogue
