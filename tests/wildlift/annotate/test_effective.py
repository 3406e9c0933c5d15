"""Merging two tracks moves boxes between them and never loses one (the pure rule)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from wildlift.annotate.effective import (
    TrackState,
    effective_boxes,
    merge_changes,
    merged_states,
    plan_merge,
    route_fits,
    split_inputs,
)

frames = st.dictionaries(st.integers(0, 30), st.booleans(), max_size=20)


@given(frames, frames, st.sampled_from([None, "kept", "merged"]))
def test_every_frame_both_have_is_decided_once(kept, merged, prefer):
    plan = plan_merge(kept, merged, prefer)
    both = set(kept) & set(merged)
    assert set(plan.overlap) == both
    decided = set(plan.kept_wins) | set(plan.merged_wins)
    assert decided.isdisjoint(plan.unresolved) and set(plan.kept_wins).isdisjoint(
        plan.merged_wins)
    assert decided | set(plan.unresolved) == both
    for f in both:
        if kept[f] != merged[f]:  # a rejected box gives way, whatever the preference
            assert (f in plan.merged_wins) == kept[f]
    if prefer is not None:
        assert not plan.unresolved
    else:
        assert set(plan.unresolved) == {f for f in both if kept[f] == merged[f]}


@given(frames, frames, st.sampled_from(["kept", "merged"]))
def test_split_inputs_loses_no_row_and_gives_a_frame_one_row(kept, merged, prefer):
    plan = plan_merge(kept, merged, prefer)
    rows_a = {f: ("A", f) for f in kept}
    rows_b = {f: ("B", f) for f in merged}
    a, b = split_inputs(rows_a, rows_b, plan)
    assert sorted([*a.values(), *b.values()]) == sorted([*rows_a.values(), *rows_b.values()])
    for f in plan.kept_wins:
        assert a[f] == ("A", f) and b[f] == ("B", f)
    for f in plan.merged_wins:
        assert a[f] == ("B", f) and b[f] == ("A", f)
    for f in set(merged) - set(kept):
        assert a[f] == ("B", f)


def _state(frames_: range, x: float, keyframes: dict[int, str] | None = None) -> TrackState:
    state = TrackState()
    for f in frames_:
        state.fits[f] = (np.array([x, float(f), 0.0]), np.array([2.0, 1.0, 1.0]),
                         np.array([1.0, 0, 0, 0]))
    state.keyframes.update(keyframes or {})
    return state


def test_disjoint_tracks_merge_into_one_unchanged():
    kept, merged = _state(range(0, 10), 0.0), _state(range(15, 25), 5.0)
    plan = plan_merge(dict.fromkeys(kept.fits, False), dict.fromkeys(merged.fits, False), None)
    assert plan.overlap == () and merge_changes(kept, merged, plan) == ()
    a, b = merged_states(kept, merged, plan)
    assert [x.frame for x in effective_boxes(a)] == [*range(10), *range(15, 25)]
    assert effective_boxes(b) == []


def test_a_keyframe_that_would_interpolate_over_the_other_tracks_boxes_is_a_change():
    # A's full keyframes at 0 and 40 span B's frames 15-24.
    kept = _state(range(0, 10), 0.0, {0: "full"})
    kept.fits[40] = (np.array([0.0, 40.0, 0.0]), np.array([2.0, 1.0, 1.0]),
                     np.array([1.0, 0, 0, 0]))
    kept.keyframes[40] = "full"
    merged = _state(range(15, 25), 5.0)
    plan = plan_merge(dict.fromkeys(kept.frames(), False), dict.fromkeys(merged.fits, False),
                      None)
    # A's interpolated frames 15-24 overlap B's fitted ones: unresolved without a choice.
    assert plan.unresolved == tuple(range(15, 25))
    plan = plan_merge(dict.fromkeys(kept.frames(), False), dict.fromkeys(merged.fits, False),
                      "merged")
    # B's fits would move into A, where the keyframes interpolate over them.
    assert merge_changes(kept, merged, plan) == tuple(range(15, 25))
    plan = plan_merge(dict.fromkeys(kept.frames(), False), dict.fromkeys(merged.fits, False),
                      "kept")
    assert merge_changes(kept, merged, plan) == ()


def test_prefer_must_name_a_side():
    with pytest.raises(ValueError, match="prefer"):
        plan_merge({}, {}, "first")


def test_refit_fits_go_where_the_tracks_earlier_fits_are():
    owners = {0: 1, 1: 1, 5: 7, 6: 7}  # frames 0-1 on track 1, 5-6 moved to track 7
    assert route_fits([0, 1, 5, 6], owners, 1) == [1, 1, 7, 7]
    # A frame the earlier fit had not: the nearest fitted frame's track (the earlier on a tie).
    assert route_fits([2, 3, 4, 9], owners, 1) == [1, 1, 7, 7]
    assert route_fits([3], {1: 1, 5: 7}, 1) == [1]
    assert route_fits([0, 4], {}, 3) == [3, 3]
