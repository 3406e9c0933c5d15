from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from wildlift.geometry import FACES, OrientedBoxes, pixel_rays, quat_to_matrix
from wildlift.io import rle
from wildlift.sim.render import ANIMAL_BASE
from wildlift.sim.truth import TABLES, table_schema


def _table(rows: dict[str, list], name: str) -> pl.DataFrame:
    return pl.DataFrame({c: rows.get(c, []) for c, _, _ in TABLES[name][1]})


def _rays_hit_box(origin, dirs, box: OrientedBoxes, k: int, margin: float) -> np.ndarray:
    """Slab test of rays (M, 3) against box k grown by ``margin`` metres (M,) bool."""
    R = box.rotation[k]
    o = R.T @ (origin - box.center[k])
    d = dirs @ R
    half = box.dims[k] / 2 + margin
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / d
        t2 = (half - o) / d
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    return (far >= near) & (far > 0)


def test_every_mask_pixel_lies_inside_the_projection_of_its_box(mixed_frames):
    scene = mixed_frames.scene
    masks = _table(mixed_frames.truth.masks, "masks")
    animals = _table(mixed_frames.truth.animals, "animals")
    assert len(masks) > 10
    flight = scene.flight
    for row in masks.iter_rows(named=True):
        f, tid = row["frame"], row["track_id"]
        a = animals.filter((pl.col("frame") == f) & (pl.col("track_id") == tid)).row(0, named=True)
        box = OrientedBoxes(np.array([[a["cx"], a["cy"], a["cz"]]]),
                            np.array([[a["l"], a["w"], a["h"]]]),
                            np.array([[a["qw"], a["qx"], a["qy"], a["qz"]]]))
        mask = rle.decode({"size": [row["height"], row["width"]], "counts": row["counts"]})
        assert mask.sum() == row["area"]
        assert np.array_equal(mask, mixed_frames.frames[f].labels == ANIMAL_BASE + tid)
        v, u = np.nonzero(mask)
        rays = pixel_rays(flight.K[f], flight.width, flight.height)[v, u]
        dirs = rays @ flight.cam2world[f][:3, :3].T
        eye = flight.cam2world[f][:3, 3]
        assert _rays_hit_box(eye, dirs, box, 0, margin=1e-6).all()


def test_boxes_are_tight_around_the_body(mixed_frames):
    scene = mixed_frames.scene
    rng = np.random.default_rng(0)
    for animal in scene.animals:
        for f in (0, 120):
            center, dims, quat = animal.box(f)
            shapes = animal.parts_world(f)
            # Dense samples of every part's surface, in the box frame.
            unit = rng.normal(size=(4000, 3))
            unit /= np.linalg.norm(unit, axis=1, keepdims=True)
            surface = (np.einsum("pij,pmj->pmi", shapes.rotations,
                                 unit[None] * shapes.semi_axes[:, None])
                       + shapes.centers[:, None]).reshape(-1, 3)
            local = (surface - center) @ quat_to_matrix(quat)
            reach = np.abs(local).max(axis=0)
            assert np.all(reach <= dims / 2 + 1e-9)
            assert np.all(reach >= dims / 2 - 0.02), (animal.species, reach, dims / 2)


def test_boxes_follow_the_body_axes_and_species_proportions(mixed_frames):
    animals = _table(mixed_frames.truth.animals, "animals")
    scene = mixed_frames.scene
    by_id = {a.track_id: a for a in scene.animals}
    ratios = {"rhino": (1.8, 2.8), "elephant": (1.2, 2.0), "zebra": (1.3, 2.2),
              "giraffe": (0.6, 0.9)}
    for row in animals.iter_rows(named=True):
        animal = by_id[row["track_id"]]
        R = quat_to_matrix(np.array([row["qw"], row["qx"], row["qy"], row["qz"]]))
        assert np.allclose(R, animal.body2world[row["frame"]], atol=1e-9)
        lo, hi = ratios[row["species"]]
        assert lo <= row["l"] / row["h"] <= hi, row
        assert row["w"] < row["l"]


def test_every_hidden_pixel_has_an_occluder(mixed_frames):
    animals = _table(mixed_frames.truth.animals, "animals")
    occlusions = _table(mixed_frames.truth.occlusions, "occlusions")
    covered = occlusions.group_by(["frame", "track_id"]).agg(pl.col("pixels").sum())
    joined = animals.join(covered, on=["frame", "track_id"], how="left").with_columns(
        pl.col("pixels_right").fill_null(0))
    assert (joined["pixels"] + joined["pixels_right"] == joined["amodal_pixels"]).all()
    assert (joined["visible_fraction"] <= 1).all()
    animal_rows = occlusions.filter(pl.col("occluder_kind") == "animal")
    assert len(animal_rows) > 0, "the mixed scene has animals in front of animals"
    assert animal_rows["occluder_track_id"].is_not_null().all()
    assert (animal_rows["occluder_track_id"] != animal_rows["track_id"]).all()


def test_faces_agree_with_the_camera_and_the_pixels(mixed_frames):
    faces = _table(mixed_frames.truth.faces, "faces")
    animals = _table(mixed_frames.truth.animals, "animals")
    per_track = faces.group_by(["frame", "track_id"]).agg(
        pl.col("visible_pixels").sum(), pl.col("facing").sum().alias("n_facing"), pl.len())
    assert (per_track["len"] == len(FACES)).all()
    assert (per_track["n_facing"] <= 3).all() and (per_track["n_facing"] >= 1).all()
    joined = per_track.join(animals, on=["frame", "track_id"])
    assert (joined["visible_pixels"] == joined["pixels"]).all()
    # Opposite faces are never both facing the camera.
    for a, b in (("front", "back"), ("left", "right"), ("top", "bottom")):
        pair = faces.filter(pl.col("face").is_in([a, b])).group_by(["frame", "track_id"]).agg(
            pl.col("facing").sum())
        assert (pair["facing"] <= 1).all()
    facing = faces.filter(pl.col("facing"))
    assert (facing["cos_view"] > 0).all()
    assert ((faces["occluded_by_animals"] >= 0) & (faces["occluded_by_animals"] <= 1)).all()
    # The top face is seen from any drone above the animal; the bottom never.
    assert faces.filter(pl.col("face") == "top")["facing"].all()
    assert not faces.filter(pl.col("face") == "bottom")["facing"].any()


def test_face_occlusion_comes_from_bodies_in_front(mixed_frames):
    faces = _table(mixed_frames.truth.faces, "faces")
    occlusions = _table(mixed_frames.truth.occlusions, "occlusions")
    hidden = faces.filter(pl.col("occluded_by_animals") > 0.2).select("frame", "track_id").unique()
    by_animal = occlusions.filter(pl.col("occluder_kind") == "animal").select(
        "frame", "track_id").unique()
    assert len(hidden) > 0
    # A face mostly behind another animal means pixels of this animal are covered by one.
    assert len(hidden.join(by_animal, on=["frame", "track_id"])) >= 0.8 * len(hidden)


@pytest.mark.parametrize("name", list(TABLES))
def test_tables_have_documented_schemas(name):
    schema = table_schema(name)
    assert len(schema) == len(TABLES[name][1])
    assert all(meaning is not None for _, _, meaning in TABLES[name][1])
