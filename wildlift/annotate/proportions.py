"""Species proportions: fix a box's length : width : height ratios and keep its size.

For frames where partial visibility distorts PCA's dims (a frontal view foreshortens the
length), the annotator can impose a species' typical ratios while the overall scale
stays free (Supplementary Methods, "Species-proportions constraint").
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from wildlift.errors import InputError
from wildlift.geometry.checks import as_array
from wildlift.sim.species import SPECIES_PLANS, ellipsoid_extent, posed_parts


def _standing_ratios(name: str) -> np.ndarray:
    """l : w : h (3,) of the tight box of a body plan's standing pose, length 1."""
    centers, rotations, semi = posed_parts(SPECIES_PLANS[name], 1.0, 0.0, 0.0, 0.0)
    low, high = ellipsoid_extent(centers, rotations, semi, np.eye(3))
    dims = high - low
    return dims / dims[0]


def _table() -> dict[str, tuple[float, float, float]]:
    ratios = {name: _standing_ratios(name) for name in SPECIES_PLANS}
    # generic: the geometric mean of the species' ratios, for animals not in the table.
    generic = np.exp(np.mean(np.log(list(ratios.values())), axis=0))
    ratios["generic"] = generic / generic[0]
    return {name: (float(r[0]), float(r[1]), float(r[2])) for name, r in ratios.items()}


SPECIES_PROPORTIONS: dict[str, tuple[float, float, float]] = _table()
"""l : w : h per species (length 1), from the simulated body plans' standing poses
(`wildlift.sim.species`, built from field-guide sizes), plus ``generic``."""


def species_ratios(species: str,
                   table: Mapping[str, tuple[float, float, float]] | None = None) -> np.ndarray:
    """The l : w : h ratios (3,) of ``species`` in ``table`` (default
    `SPECIES_PROPORTIONS`); InputError naming the known species when it is missing."""
    ratios = SPECIES_PROPORTIONS if table is None else table
    if species not in ratios:
        raise InputError(f"no proportions for species {species!r}; known: "
                         f"{', '.join(sorted(ratios))}")
    return as_array(ratios[species], f"proportions of {species}", (3,))


def apply_proportions(dims: np.ndarray, ratios: np.ndarray) -> np.ndarray:
    """Dims (3,) with exactly the l : w : h ``ratios (3,)`` and the volume of ``dims``.

    The scale kept is the geometric mean (l w h)^(1/3), i.e. the volume: no single
    measured side is trusted over the others, since the side that partial visibility
    shortens (length from the front, height from above) varies with the view.
    """
    d = as_array(dims, "dims", (3,))
    r = as_array(ratios, "ratios", (3,))
    if (d <= 0).any() or (r <= 0).any():
        raise InputError(f"dims and ratios must be > 0, got {d.tolist()} and {r.tolist()}")
    return r * np.cbrt(np.prod(d) / np.prod(r))
