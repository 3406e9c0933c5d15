"""The stitching pass on constructed tracklets with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from wildlift.errors import InputError
from wildlift.rt.stitch import Link, StitchConfig, Tracklet, chains, stitch

FPS = 10.0
EYE = np.array([0.0, -40.0, 30.0])  # the drone, looking at the origin from the south


def _walk(track_id: int, frames: range, start, velocity=(0.0, 0.0, 0.0), *,
          cls: str = "zebra", size: float = 2.0, colour=None) -> Tracklet:
    f = np.array(frames)
    positions = np.asarray(start, float) + np.outer(f - f[0], velocity)
    looks = None if colour is None else np.tile(np.asarray(colour, float), (2, 1))
    return Tracklet(track_id, cls, f, positions, np.tile(EYE, (len(f), 1)), size, looks)


def test_an_animal_hidden_for_a_while_is_one_animal():
    walk = (0.1, 0.0, 0.0)  # 1 unit/s = half a body length per second
    a = _walk(1, range(0, 20), (0.0, 0.0, 0.0), walk)
    b = _walk(2, range(40, 60), (4.0, 0.0, 0.0), walk)  # where the walk took it
    links = stitch([a, b], FPS)
    assert [(x.kept, x.merged) for x in links] == [(1, 2)]
    e = links[0].evidence
    assert e["gap_frames"] == 21 and e["shared_by"] == 0 and e["size_ratio"] == 1.0
    assert e["residual_lengths"] <= e["allowed_lengths"]


@pytest.mark.parametrize("other", [
    _walk(2, range(40, 60), (60.0, 0.0, 0.0)),  # farther than it can have walked in 2 s
    _walk(2, range(40, 60), (2.0, 0.0, 0.0), cls="giraffe"),  # another species
    _walk(2, range(40, 60), (2.0, 0.0, 0.0), size=4.0),  # twice the size
    _walk(2, range(10, 30), (2.0, 0.0, 0.0)),  # seen at the same time: two animals
    _walk(2, range(400, 420), (0.0, 0.0, 0.0)),  # beyond max_gap
])
def test_no_link_where_one_animal_is_implausible(other):
    a = _walk(1, range(0, 20), (0.0, 0.0, 0.0))
    assert stitch([a, other], FPS, StitchConfig(max_gap=300)) == []


def test_the_walk_allowed_grows_with_the_gap():
    a = _walk(1, range(0, 10), (0.0, 0.0, 0.0))
    far = (12.0, 0.0, 0.0)  # 6 body lengths
    assert stitch([a, _walk(2, range(20, 30), far)], FPS) == []  # 1 s: 2 lengths allowed
    assert len(stitch([a, _walk(2, range(70, 80), far)], FPS)) == 1  # 6 s: 7 allowed


def test_with_nothing_allowed_only_an_exact_continuation_links():
    a = _walk(1, range(0, 10), (0.0, 0.0, 0.0))
    exact = StitchConfig(speed=0.0, tolerance=0.0, group=False)
    assert len(stitch([a, _walk(2, range(20, 30), (0.0, 0.0, 0.0))], FPS, exact)) == 1
    assert stitch([a, _walk(2, range(20, 30), (0.1, 0.0, 0.0))], FPS, exact) == []


def test_depth_along_the_ray_counts_at_its_weight():
    a = _walk(1, range(0, 10), (0.0, 0.0, 0.0))
    ray = -EYE / np.linalg.norm(EYE)  # from the drone to the origin
    deeper = _walk(2, range(20, 30), tuple(5.0 * ray))  # 2.5 lengths along the ray
    assert len(stitch([a, deeper], FPS)) == 1  # 0.25 x 2.5 = 0.6 lengths
    assert stitch([a, deeper], FPS, StitchConfig(along_ray_weight=1.0)) == []
    across = _walk(2, range(20, 30), (5.0, 0.0, 0.0))
    assert stitch([a, across], FPS) == []


def _herd(shift) -> list[Tracklet]:
    """Four zebras in a square of 1.5 body lengths that leave the view at frame 19 and
    come back at frame 50, all moved by ``shift``; tracks 1-4 before, 5-8 after (in
    another order)."""
    spots = [np.array(v, float) for v in ((0, 0, 0), (3, 0, 0), (0, 3, 0), (3, 3, 0))]
    before = [_walk(k + 1, range(0, 20), spots[k]) for k in range(4)]
    after = [_walk(5 + i, range(50, 70), spots[k] + shift) for i, k in enumerate(_ORDER)]
    return before + after


_ORDER = (2, 0, 3, 1)
_TRUTH = {(k + 1, 5 + i) for i, k in enumerate(_ORDER)}


def test_a_herd_that_moved_together_links_by_its_formation():
    shift = np.array([3.0, 0.0, 0.0])  # one spacing: each lands where a neighbour was
    links = stitch(_herd(shift), FPS, StitchConfig(group=True))
    assert {(x.kept, x.merged) for x in links} == _TRUTH
    assert all(x.evidence["shared_by"] == 4 for x in links)
    assert all(x.evidence["residual_lengths"] < 0.01 for x in links)
    # Without the shared displacement the two that landed on a neighbour's place are
    # given the neighbour's track.
    alone = stitch(_herd(shift), FPS, StitchConfig(group=False))
    assert len(alone) == 4 and {(x.kept, x.merged) for x in alone} != _TRUTH


def test_a_shared_displacement_beyond_max_offset_is_not_used():
    links = stitch(_herd(np.array([40.0, 0.0, 0.0])), FPS,
                   StitchConfig(group=True, max_offset=10.0))
    assert links == []


def test_a_chain_is_two_links_and_merges_into_its_first_track():
    walk = (0.1, 0.0, 0.0)
    tracks = [_walk(1, range(0, 10), (0.0, 0.0, 0.0), walk),
              _walk(2, range(20, 30), (2.0, 0.0, 0.0), walk),
              _walk(3, range(40, 50), (4.0, 0.0, 0.0), walk)]
    links = stitch(tracks, FPS)
    assert [(x.kept, x.merged) for x in links] == [(1, 2), (2, 3)]
    assert [(x.kept, x.merged) for x in chains(links)] == [(1, 2), (1, 3)]
    assert [(x.kept, x.merged) for x in stitch(tracks, FPS, exclude={(1, 2)})] == [(2, 3)]


def _neighbours(looks_first, looks_second) -> list[Tracklet]:
    """Two zebras side by side (0.75 body lengths apart) hidden from frame 19 to 40, back
    where the other was, so that by position alone the swap and the truth cost alike
    within 0.05 lengths; tracks 1 and 2 before, 3 (the first zebra) and 4 after."""
    return [_walk(1, range(0, 20), (0.0, 0.0, 0.0), colour=looks_first),
            _walk(2, range(0, 20), (1.5, 0.0, 0.0), colour=looks_second),
            _walk(3, range(40, 60), (0.8, 0.0, 0.0), colour=looks_first),
            _walk(4, range(40, 60), (0.7, 0.0, 0.0), colour=looks_second)]


def test_two_neighbours_link_by_how_they_look():
    pale, dark = (0.05, -0.10), (-0.05, -0.20)
    by_place = stitch(_neighbours(None, None), FPS)
    assert {(x.kept, x.merged) for x in by_place} == {(1, 4), (2, 3)}  # nearer, wrongly
    assert all(x.evidence["appearance_change"] is None for x in by_place)
    links = stitch(_neighbours(pale, dark), FPS)
    assert {(x.kept, x.merged) for x in links} == {(1, 3), (2, 4)}
    # Each look is the same at both ends, so each link's change is zero; a swap would
    # have changed by the one difference there is between two animals here.
    assert [x.evidence["appearance_change"] for x in links] == [0.0, 0.0]
    ignored = stitch(_neighbours(pale, dark), FPS, StitchConfig(appearance_weight=0.0))
    assert {(x.kept, x.merged) for x in ignored} == {(1, 4), (2, 3)}


def test_appearance_needs_two_animals_seen_at_once_to_set_its_scale():
    alone = [_walk(1, range(0, 20), (0.0, 0.0, 0.0), colour=(0.0, 0.0)),
             _walk(2, range(40, 60), (0.5, 0.0, 0.0), colour=(0.3, 0.3))]
    links = stitch(alone, FPS)
    assert len(links) == 1 and links[0].evidence["appearance_change"] is None


def test_a_gate_refuses_a_pair_that_looks_like_another_animal():
    pale, dark = (0.05, -0.10), (-0.05, -0.20)
    tracks = [_walk(1, range(0, 20), (0.0, 0.0, 0.0), colour=dark),
              _walk(2, range(0, 20), (9.0, 0.0, 0.0), colour=pale),  # too far to be 3
              _walk(3, range(40, 60), (0.5, 0.0, 0.0), colour=pale)]
    links = stitch(tracks, FPS)
    assert [(x.kept, x.merged) for x in links] == [(1, 3)]  # appearance costs, no more
    assert links[0].evidence["appearance_change"] == 1.0  # as unlike as 1 and 2
    assert stitch(tracks, FPS, StitchConfig(appearance_gate=0.5)) == []


def test_chains_order_each_group_by_the_merged_track():
    links = [Link(5, 9, {}), Link(1, 5, {}), Link(9, 12, {}), Link(2, 3, {})]
    assert [(x.kept, x.merged) for x in chains(links)] == [(1, 5), (1, 9), (1, 12), (2, 3)]


def test_bad_input_is_refused():
    with pytest.raises(InputError, match="positions"):
        Tracklet(1, "zebra", np.arange(3), np.zeros((2, 3)), np.zeros((3, 3)), 1.0)
    with pytest.raises(InputError, match="ascend"):
        Tracklet(1, "zebra", np.array([2, 1]), np.zeros((2, 3)), np.zeros((2, 3)), 1.0)
    with pytest.raises(InputError, match="size"):
        Tracklet(1, "zebra", np.arange(2), np.zeros((2, 3)), np.zeros((2, 3)), 0.0)
    with pytest.raises(InputError, match="appearance"):
        Tracklet(1, "zebra", np.arange(2), np.zeros((2, 3)), np.zeros((2, 3)), 1.0,
                 np.zeros(2))
    with pytest.raises(InputError, match="appearance"):
        Tracklet(1, "zebra", np.arange(2), np.zeros((2, 3)), np.zeros((2, 3)), 1.0,
                 np.array([[0.0, np.nan], [0.0, 0.0]]))
    with pytest.raises(InputError, match="along_ray_weight"):
        StitchConfig(along_ray_weight=0.0)
    with pytest.raises(InputError, match="appearance_weight"):
        StitchConfig(appearance_weight=-1.0)
    with pytest.raises(InputError, match="appearance_gate"):
        StitchConfig(appearance_gate=0.0)
    a = _walk(1, range(0, 5), (0.0, 0.0, 0.0))
    with pytest.raises(InputError, match="own track id"):
        stitch([a, a], FPS)
    with pytest.raises(InputError, match="fps"):
        stitch([a], 0.0)
