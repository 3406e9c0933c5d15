"""What is known of each species' size before any footage: adult box sizes in metres.

Each row is the tight box of a standing adult, (length, width, height) in metres, from
field-guide figures (Kingdon, *The Kingdon Field Guide to African Mammals*, 2nd ed. 2015;
Estes, *The Behavior Guide to African Mammals*, 1991): head-and-body length (the box's
length includes the head held forward), shoulder height plus the head or neck above
it, and the breadth of the trunk. Sexes and individuals differ by 10-20 %, which
`SIZE_SPREAD` states. The fit uses the ratios (a reconstruction has no metres until a
scale is known); `docs/fitting.md` says how.

`HEAD_CUES` says which end of the body is the head where the animal's motion cannot
(docs/fitting.md §4).
"""

from __future__ import annotations

import numpy as np

from wildlift.errors import InputError

SPECIES_SIZE_M: dict[str, tuple[float, float, float]] = {
    # head-body 2.2-2.5 m, shoulder 1.27-1.40 m, head carried to about 1.6 m.
    "zebra": (2.4, 0.6, 1.6),
    # head-body 3.4-4.2 m, shoulder 1.5-1.85 m.
    "rhino": (3.8, 1.2, 1.8),
    # head-body 6-7.5 m with the trunk, shoulder 2.5-3.5 m, trunk breadth about 2 m.
    "elephant": (5.5, 2.0, 3.3),
    # total height 4.3-5.3 m, body and neck forward about 4 m, trunk breadth about 0.9 m.
    "giraffe": (4.2, 0.9, 4.8),
}
"""(length, width, height) in metres of a standing adult, per species (the prompts'
class names)."""

SIZE_SPREAD = 0.2
"""Relative spread (one standard deviation) of an individual's dimensions about its
species' row, and of its proportions."""


def size_prior(species: str | None) -> np.ndarray | None:
    """(3,) the species' (length, width, height) in metres; None for a class not in
    `SPECIES_SIZE_M` (the fit then has no prior)."""
    if species is None:
        return None
    row = SPECIES_SIZE_M.get(species.strip().lower())
    return None if row is None else np.array(row, dtype=float)


def proportions(species: str | None) -> np.ndarray | None:
    """(3,) the species' proportions (1, width / length, height / length); None when
    the species is unknown."""
    size = size_prior(species)
    if size is None:
        return None
    if (size <= 0).any():
        raise InputError(f"the size prior of {species!r} must be > 0")
    return size / size[0]


HEAD_CUES: dict[str, tuple[str, float]] = {
    # The neck carries the head 2 m above the withers: the highest points are at the front.
    "giraffe": ("raised", 0.2),
    # The head reaches beyond the torso at the front and the rump ends square, so the
    # points along the length have their long tail at the front.
    "zebra": ("forward", 0.5),
    "rhino": ("forward", 0.5),
    # The African elephant is highest at the shoulder and its head; the back slopes down
    # to the rump. A weaker cue (the trunk hangs down in front): full evidence at 0.1.
    "elephant": ("raised", 0.1),
}
"""Per species, the cue that tells the head end from the rump in a frame's points, and
the value of the cue at which it counts as full evidence (`head_evidence`):

- ``"raised"``: the centroid of the highest fifth of the points lies towards the head, in
  lengths from the centroid of all points;
- ``"forward"``: the skewness of the points along the length is positive towards the head.
"""


def head_evidence(points_local: np.ndarray, dims: np.ndarray, species: str | None) -> float:
    """Evidence in [-1, 1] that the box's +x end is the head, from ``points_local (N, 3)``
    (one frame's points in box-local axes: x the length, z up) and the box's ``dims (3,)``,
    by the species' `HEAD_CUES`; 0 for a species without one or with fewer than 8 points."""
    cue = HEAD_CUES.get((species or "").strip().lower())
    points = np.asarray(points_local, dtype=float)
    if cue is None or len(points) < 8:
        return 0.0
    kind, full = cue
    x = points[:, 0] / max(float(dims[0]), 1e-12)
    if kind == "raised":
        top = points[:, 2] >= np.quantile(points[:, 2], 0.8)
        value = float(x[top].mean() - x.mean())
    else:
        spread = float(np.std(x))
        value = float(np.mean((x - x.mean()) ** 3) / spread ** 3) if spread > 0 else 0.0
    return float(np.clip(value / full, -1.0, 1.0))
