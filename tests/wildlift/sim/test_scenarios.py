"""The named scenarios do what the paper's sequences do (Supplementary Table 1, Results)."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from support.sim import render_frames

from wildlift.errors import InputError
from wildlift.sim import SCENARIOS, SUITE, build_scene
from wildlift.sim.scenarios import body_lengths
from wildlift.sim.truth import TABLES

SMALL = (192, 108)


def _animals(rendered) -> pl.DataFrame:
    rows = rendered.truth.animals
    return pl.DataFrame({c: rows[c] for c, _, _ in TABLES["animals"][1]})


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of True."""
    padded = np.concatenate([[False], flags, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


@pytest.fixture(scope="module")
def full_run():
    cache = {}

    def run(name: str):
        if name not in cache:
            scene = build_scene(name, 0, size=SMALL)
            cache[name] = render_frames(scene, list(range(scene.n_frames)))
        return cache[name]

    return run


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_flights_stay_within_the_papers_acquisition_ranges(name):
    scene = build_scene(name, 0)
    eye = scene.flight.eye
    above_ground = eye[:, 2] - scene.terrain.height(eye[:, 0], eye[:, 1])
    assert np.all((above_ground >= 3) & (above_ground <= 85))
    pitch = scene.flight.gimbal[:, 1]
    assert np.all((pitch >= -57) & (pitch <= -1))
    assert 3.75 <= scene.fps <= 15
    assert scene.size == (512, 288)


def test_scenes_are_a_function_of_their_arguments():
    a, b = build_scene("zebra-herd", 4, frames=30), build_scene("zebra-herd", 4, frames=30)
    c = build_scene("zebra-herd", 5, frames=30)
    assert np.array_equal(a.flight.cam2world, b.flight.cam2world)
    assert all(np.array_equal(x.position, y.position) for x, y in zip(a.animals, b.animals,
                                                                       strict=True))
    assert not np.array_equal(a.animals[0].position, c.animals[0].position)


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(InputError, match="unknown scenario 'hippo'"):
        build_scene("hippo")
    with pytest.raises(InputError, match="frames"):
        build_scene("mixed", frames=0)
    with pytest.raises(InputError, match="size"):
        build_scene("mixed", size=(8, 8))


def test_the_suite_covers_every_scenario_at_200_frames():
    assert {e.scenario for e in SUITE} == set(SCENARIOS)
    assert all(e.frames == 200 for e in SUITE)


def test_elephants_are_slow():
    scene = build_scene("elephant-group", 0)
    for animal in scene.animals:
        per_frame = animal.speed / scene.fps
        assert np.all(per_frame < 0.5 * body_lengths()["elephant"] * animal.scale)


def test_two_herd_zebras_cross_within_one_body_length():
    scene = build_scene("zebra-herd", 0)
    length = body_lengths()["zebra"]
    a, b = scene.animals[1], scene.animals[2]
    gap = b.position[:, :2] - a.position[:, :2]
    heading = a.body2world[:, :2, 0]
    side = np.stack([-heading[:, 1], heading[:, 0]], -1)
    lateral = np.sum(gap * side, axis=1)
    assert np.sign(lateral[0]) != np.sign(lateral[-1]), "they swap sides"
    assert np.linalg.norm(gap, axis=1).min() < length


@pytest.mark.slow
def test_giraffes_pass_behind_trees_for_30_to_80_frames(full_run):
    animals = _animals(full_run("giraffe-trees"))
    for (tid,), g in animals.group_by("track_id"):
        fraction = g.sort("frame")["visible_fraction"].to_numpy()
        hidden = [run for run in _runs(fraction < 0.3) if run[1] >= 10]
        assert len(hidden) == 1, (tid, hidden)
        start, length = hidden[0]
        assert 30 <= length <= 80, (tid, length)
        assert fraction[:start].max() > 0.6 and fraction[start + length:].max() > 0.6


@pytest.mark.slow
@pytest.mark.parametrize("name", ["zebra-herd", "mixed"])
def test_animals_leave_the_view_and_come_back(full_run, name):
    animals = _animals(full_run(name))
    returned = 0
    for _, g in animals.group_by("track_id"):
        in_view = g.sort("frame")["in_view"].to_numpy()
        gaps = [r for r in _runs(~in_view) if r[1] >= 10 and r[0] > 0
                and r[0] + r[1] < len(in_view)]
        returned += bool(gaps)
    assert returned >= 3


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SCENARIOS))
def test_animals_cover_the_papers_share_of_the_image(full_run, name):
    animals = _animals(full_run(name)).filter(pl.col("in_view"))
    share = animals["pixels"].to_numpy() / (SMALL[0] * SMALL[1])
    assert 0.0005 <= np.median(share) <= 0.109, np.median(share)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["zebra-crossing", "elephant-group"])
def test_animals_overlap_in_the_image(full_run, name):
    rows = full_run(name).truth.occlusions
    kinds = pl.DataFrame({"kind": rows["occluder_kind"], "fraction": rows["fraction"]})
    by_animals = kinds.filter(pl.col("kind") == "animal")
    assert by_animals["fraction"].max() > 0.3
