"""Species proportions: derived from the body plans; applied with the volume kept."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from wildlift.annotate.proportions import SPECIES_PROPORTIONS, apply_proportions, species_ratios
from wildlift.errors import InputError
from wildlift.sim.species import SPECIES, SPECIES_PLANS, posed_parts

sides = hnp.arrays(np.float64, 3, elements=st.floats(0.01, 100))


def test_the_table_covers_every_simulated_species_and_a_generic_animal():
    assert set(SPECIES_PROPORTIONS) == {*SPECIES, "generic"}
    for ratios in SPECIES_PROPORTIONS.values():
        assert ratios[0] == 1.0 and all(0 < r < 2 for r in ratios)
    # A giraffe is taller than long, a rhino low and long, as in the field guides.
    assert SPECIES_PROPORTIONS["giraffe"][2] > 1 > SPECIES_PROPORTIONS["zebra"][2]
    assert SPECIES_PROPORTIONS["rhino"][2] < SPECIES_PROPORTIONS["elephant"][2]
    generic = np.array(SPECIES_PROPORTIONS["generic"])
    table = np.array([SPECIES_PROPORTIONS[s] for s in SPECIES])
    assert (table.min(axis=0) <= generic).all() and (generic <= table.max(axis=0)).all()


@pytest.mark.parametrize("species", SPECIES)
def test_the_table_is_the_box_of_the_standing_body_plan(species):
    # Independently of the support function: sample the ellipsoids' surfaces densely.
    centers, rotations, semi = posed_parts(SPECIES_PLANS[species], 1.0, 0.0, 0.0, 0.0)
    sphere = np.random.default_rng(0).normal(size=(20_000, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    points = np.einsum("pij,pnj->pni", rotations, sphere[None] * semi[:, None]) + centers[:, None]
    dims = np.ptp(points.reshape(-1, 3), axis=0)
    assert np.allclose(dims / dims[0], SPECIES_PROPORTIONS[species], rtol=0.01)


@given(dims=sides, ratios=sides)
@settings(max_examples=50, deadline=None)
def test_apply_proportions_fixes_the_ratio_and_keeps_the_volume(dims, ratios):
    out = apply_proportions(dims, ratios)
    assert np.allclose(out / out[0], ratios / ratios[0], rtol=1e-12)
    assert np.isclose(np.prod(out), np.prod(dims), rtol=1e-12)
    assert np.allclose(apply_proportions(out, ratios), out, rtol=1e-12)  # idempotent


def test_the_table_can_be_overridden_and_unknown_species_are_named():
    assert species_ratios("okapi", {"okapi": (1.0, 0.3, 0.8)}).tolist() == [1.0, 0.3, 0.8]
    with pytest.raises(InputError, match="no proportions for species 'okapi'; known: .*generic"):
        species_ratios("okapi")
    with pytest.raises(InputError, match="> 0"):
        apply_proportions(np.array([1.0, 0.0, 1.0]), np.ones(3))
