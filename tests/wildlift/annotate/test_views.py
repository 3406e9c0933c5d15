"""The boxes, face_labels and history views follow the one rule of docs/architecture.md
§5, whatever order the edits arrive in, and an incremental update equals a rebuild."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from wildlift import service as store_service
from wildlift.annotate import service
from wildlift.annotate.interpolate import interpolate_boxes
from wildlift.errors import ConcurrencyError, InputError
from wildlift.events import BoxesFitted, FittingRan, video_stream
from wildlift.geometry import axis_angle_to_matrix, matrix_to_quat
from wildlift.session import Session, client_actor, default_actor

VIDEO, TRACK, N = "v1", 1, 40


def _fit_quat(frame: int) -> list[float]:
    # Heading turns slowly; past frame 30 the fit's axes are swapped (x and y, PCA-style).
    R = axis_angle_to_matrix(np.array([0, 0, 1.0]), 0.02 * frame)
    if frame > 30:
        R = R @ np.array([[0, -1.0, 0], [1, 0, 0], [0, 0, 1]])
    return matrix_to_quat(R).tolist()


def _fitted(track: int = TRACK) -> BoxesFitted:
    return BoxesFitted(video_id=VIDEO, run_id="fit-1", track_run_id="track-1", track_id=track,
                       up="gimbal", boxes=[{
                           "frame": f, "center": [0.1 * f, 0.0, 1.0], "dims": [2.5, 0.7, 1.4],
                           "quat": _fit_quat(f), "heading_confidence": 0.9, "n_points": 100,
                           "confidence": 0.5 + 0.01 * f, "inliers": 0.9}
                           for f in range(N)])


@pytest.fixture
def store(tmp_path):
    path = tmp_path / "s"
    store_service.init_store(path)
    with store_service.open_store(path) as opened:
        opened.append(video_stream(VIDEO), [_fitted().to_new_event(actor="pipeline:fit@0")])
        opened.append(video_stream(VIDEO), [_fitted(2).to_new_event(actor="pipeline:fit@0")])
    # Frames exist for set-box in gaps: register them the way ingest does.
    return path


def _rows(path, table: str, track: int = TRACK) -> list[dict]:
    with store_service.open_for_reading(path) as opened:
        return opened.query(f"SELECT * EXCLUDE (last_position) FROM {table} WHERE track_id = ? "
                            "ORDER BY frame", [track]).to_pylist()


def _faces(path, track: int = TRACK) -> list[dict]:
    with store_service.open_for_reading(path) as opened:
        return opened.query("SELECT * FROM face_labels WHERE track_id = ? ORDER BY frame",
                            [track]).to_pylist()


def test_fitted_boxes_are_the_boxes_with_automatic_labels(store):
    boxes = _rows(store, "boxes")
    assert [b["frame"] for b in boxes] == list(range(N))
    assert {b["source"] for b in boxes} == {"auto"} and {b["keyframe"] for b in boxes} == {"none"}
    labels = _faces(store)
    assert {(r["front"], r["top"], r["left"], r["source"]) for r in labels} == {
        ("+x", "+z", "+y", "auto")}


def test_only_a_box_shown_as_fitted_carries_the_fits_confidence(store):
    assert [b["confidence"] for b in _rows(store, "boxes")] == pytest.approx(
        [0.5 + 0.01 * f for f in range(N)])
    service.set_box(store, VIDEO, TRACK, 3, center=[0.3, 0.0, 1.1], dims=[2.0, 0.7, 1.4],
                     quat=_fit_quat(3))
    service.keyframe(store, VIDEO, TRACK, 1, "full")
    service.keyframe(store, VIDEO, TRACK, 5, "full")
    rows = {b["frame"]: b for b in _rows(store, "boxes")}
    assert rows[3]["source"] == "edited" and rows[3]["confidence"] is None
    assert rows[2]["source"] == "interpolated" and rows[2]["confidence"] is None
    assert rows[7]["source"] == "auto" and rows[7]["confidence"] == pytest.approx(0.57)


def test_frames_between_full_keyframes_follow_lerp_and_slerp(store):
    service.set_box(store, VIDEO, TRACK, 10, center=[1.0, 2.0, 1.0], dims=[3.0, 1.0, 1.5])
    service.set_box(store, VIDEO, TRACK, 20, center=[3.0, 0.0, 1.0], quat=_fit_quat(20))
    service.set_box(store, VIDEO, TRACK, 15, center=[9.0, 9.0, 9.0])  # explicit: kept
    for f in (10, 20):
        service.keyframe(store, VIDEO, TRACK, f, "full")
    boxes = {b["frame"]: b for b in _rows(store, "boxes")}
    k0, k1 = boxes[10], boxes[20]
    for f in range(11, 20):
        b = boxes[f]
        if f == 15:
            assert (b["source"], b["cx"]) == ("edited", 9.0)
            continue
        c, d, q = interpolate_boxes(
            [k0["cx"], k0["cy"], k0["cz"]], [k0["l"], k0["w"], k0["h"]],
            [k0["qw"], k0["qx"], k0["qy"], k0["qz"]], [k1["cx"], k1["cy"], k1["cz"]],
            [k1["l"], k1["w"], k1["h"]], [k1["qw"], k1["qx"], k1["qy"], k1["qz"]],
            (f - 10) / 10)
        assert b["source"] == "interpolated"
        assert np.allclose([b["cx"], b["cy"], b["cz"], b["l"], b["w"], b["h"]],
                           [*c, *d], atol=1e-12)
        assert np.allclose(abs(np.dot([b["qw"], b["qx"], b["qy"], b["qz"]], q)), 1.0)
    assert boxes[9]["source"] == "auto" and boxes[21]["source"] == "auto"
    assert boxes[10]["keyframe"] == "full"
    service.keyframe(store, VIDEO, TRACK, 20, "none")
    after = {b["frame"]: b for b in _rows(store, "boxes")}
    assert after[12]["source"] == "auto" and after[15]["source"] == "edited"


def test_the_order_of_edits_does_not_matter(tmp_path, store):
    other = tmp_path / "other"
    shutil.copytree(store, other)
    service.keyframe(store, VIDEO, TRACK, 5, "full")
    service.set_box(store, VIDEO, TRACK, 5, dims=[2.0, 0.5, 1.0])
    service.keyframe(store, VIDEO, TRACK, 25, "full")
    service.set_box(store, VIDEO, TRACK, 25, center=[0.0, 4.0, 1.0])
    service.set_box(other, VIDEO, TRACK, 25, center=[0.0, 4.0, 1.0])
    service.keyframe(other, VIDEO, TRACK, 25, "full")
    service.set_box(other, VIDEO, TRACK, 5, dims=[2.0, 0.5, 1.0])
    service.keyframe(other, VIDEO, TRACK, 5, "full")
    assert _rows(store, "boxes") == _rows(other, "boxes")
    assert _faces(store) == _faces(other)


def test_labels_come_from_the_nearest_labelled_frame_through_the_box_axes(store):
    service.label_faces(store, VIDEO, TRACK, 5, front="-x", top="+z", left="-y")
    service.label_faces(store, VIDEO, TRACK, 35, front="-y", top="+z", left="+x")
    labels = {r["frame"]: r for r in _faces(store)}
    assert labels[5]["source"] == "keyframe" and labels[6]["source"] == "transferred"
    assert (labels[19]["front"], labels[19]["left"]) == ("-x", "-y")  # nearer 5
    # Past frame 30 the fit's axes are swapped: the heading the person gave at 35 (-y)
    # is the world direction that -x was before the swap.
    assert (labels[31]["front"], labels[31]["left"]) == ("-y", "+x")
    assert labels[20]["front"] == "-x" or labels[21]["front"] == "-y"
    assert labels[5]["back"] == "+x" and labels[5]["bottom"] == "-z"


def test_an_incremental_update_equals_a_rebuild(store):
    service.keyframe(store, VIDEO, TRACK, 8, "full")
    service.keyframe(store, VIDEO, TRACK, 16, "full")
    service.set_box(store, VIDEO, TRACK, 12, quat=_fit_quat(30))
    service.label_faces(store, VIDEO, TRACK, 16, front="-x", top="+z", left="-y")
    service.review(store, VIDEO, TRACK, 3, "rejected")
    service.set_box(store, VIDEO, TRACK, 16, center=[5.0, 5.0, 1.0])
    before = {t: _rows(store, t) for t in ("boxes",)} | {"faces": _faces(store)}
    with store_service.open_store(store) as opened:
        opened.rebuild("annotate")
    after = {t: _rows(store, t) for t in ("boxes",)} | {"faces": _faces(store)}
    assert before == after
    assert _rows(store, "boxes")[3]["reviewed"] == "rejected"


def test_history_records_who_changed_what_and_the_state_before(store):
    service.set_box(store, VIDEO, TRACK, 7, dims=[2.0, 0.6, 1.2], track_wide=False)
    service.set_box(store, VIDEO, TRACK, 7, dims=[2.2, 0.6, 1.2], track_wide=False)
    rows = service.history(store, video_id=VIDEO, track_id=TRACK, frame=7)
    assert [r["event_type"] for r in rows] == ["BoxSet", "BoxSet"]
    assert rows[0]["actor"].startswith("user:")
    assert '"source":"auto"' in rows[0]["before"] and '2.0' in rows[0]["after"]
    earlier = service.history(store, track_id=TRACK, as_of=str(rows[0]["global_position"]))
    assert len(earlier) == 1


def test_every_edit_records_the_actor_it_is_given(store):
    tab = client_actor("tab-1", user="ana")
    assert tab == "user:ana@tab-1"
    version = service.set_box(store, VIDEO, TRACK, 3, center=[0.3, 0.1, 1.0], actor=tab).version
    version = service.keyframe(store, VIDEO, TRACK, 3, "full", expected_version=version,
                               actor=tab).version
    version = service.label_faces(store, VIDEO, TRACK, 3, front="+x", top="+z", left="+y",
                                  expected_version=version, actor=tab).version
    version = service.review(store, VIDEO, TRACK, 4, "accepted", expected_version=version,
                             actor=tab).version
    version = service.copy_box(store, VIDEO, TRACK, 5, "prev", expected_version=version,
                               actor=tab).version
    version = service.proportions(store, VIDEO, TRACK, 6, expected_version=version,
                                  actor=tab).version
    version = service.propagate(store, VIDEO, TRACK, 6, expected_version=version,
                                actor=tab).version
    service.undo(store, VIDEO, TRACK, actor="user:ana@tab-2")
    split = service.split(store, VIDEO, TRACK, 20, actor=tab)
    service.merge(store, VIDEO, TRACK, split.new_track_id, actor=tab)
    service.set_box(store, VIDEO, 2, 3, center=[0.3, 0.1, 1.0])  # no actor: the process's
    with store_service.open_for_reading(store) as opened:
        actors = opened.query("SELECT stream_id, actor, count(*) AS n FROM events WHERE "
                              "stream_id LIKE 'track:%' GROUP BY ALL ORDER BY ALL").to_pylist()
        history = {r["actor"] for r in opened.query("SELECT DISTINCT actor FROM history WHERE "
                                                    "track_id = ?", [TRACK]).to_pylist()}
    by_stream = {(r["stream_id"], r["actor"]) for r in actors}
    assert by_stream == {("track:v1:1", tab), ("track:v1:1", "user:ana@tab-2"),
                         ("track:v1:2", default_actor())}
    assert history == {tab, "user:ana@tab-2"}


def _fingerprints(held, tables) -> dict[tuple[str, str], tuple]:
    """``{(table, video): (rows, hash)}``, each table's rows split by video as the snapshot
    splits them."""
    with held.reading() as opened:
        return {(t, r["video_id"]): (r["n"], r["h"]) for t in tables for r in opened.rows(
            f"SELECT video_id, count(*) AS n, sum(hash(r)) AS h FROM {t} r GROUP BY 1")}


def test_each_edit_changes_only_the_tables_it_declares(store):
    """The snapshot refreshes only what `tables_changed` names: it must not miss one."""
    edits = {
        "BoxSet": lambda h: service.set_box(h, VIDEO, TRACK, 5, center=[0.5, 0.2, 1.0]),
        "KeyframeSet": lambda h: service.keyframe(h, VIDEO, TRACK, 9, "full"),
        "FacesLabelled": lambda h: service.label_faces(h, VIDEO, TRACK, 12, front="-x",
                                                      top="+z", left="-y"),
        "BoxReviewed": lambda h: service.review(h, VIDEO, TRACK, 14, "rejected"),
        "TrackDimsSet": lambda h: service.set_box(h, VIDEO, TRACK, 3, dims=[2.0, 0.5, 1.0]),
    }
    with Session.hold(store) as held:
        opened = held.store
        by_name = {p.name: p for p in opened.projectors}
        tables = [t for p in opened.projectors for t in p.tables]
        for kind, edit in edits.items():
            opened._runner.take_changed()
            before = _fingerprints(held, tables)
            edit(held)
            after = _fingerprints(held, tables)
            moved = {key for key in before.keys() | after.keys()
                     if before.get(key) != after.get(key)}
            declared = opened._runner.take_changed()
            assert moved, kind
            missed = {(t, v) for t, v in moved
                      if t not in declared or declared[t] is not None and v not in declared[t]}
            assert not missed, (kind, missed)
            types = {r["event_type"] for r in opened.rows(
                "SELECT DISTINCT event_type FROM events WHERE global_position > ?",
                [opened.head_position() - 3])}
            assert kind in types
            assert set(by_name["annotate"].tables_changed({kind})) < set(
                by_name["annotate"].tables)


def test_refused_edits_write_nothing(store):
    version = service.set_box(store, VIDEO, TRACK, 1, dims=[2.0, 0.6, 1.2],
                              track_wide=False).version
    with pytest.raises(ConcurrencyError):
        service.set_box(store, VIDEO, TRACK, 1, dims=[9.0, 0.6, 1.2],
                        expected_version=version - 1)
    assert _rows(store, "boxes")[1]["l"] == 2.0
    with pytest.raises(InputError, match="no boxes for track 9"):
        service.keyframe(store, VIDEO, 9, 1, "full")
    with pytest.raises(InputError, match="no box at frame 99"):
        service.review(store, VIDEO, TRACK, 99, "accepted")
    with pytest.raises(InputError):
        service.label_faces(store, VIDEO, TRACK, 1, front="+x", top="+x", left="+y")
    with pytest.raises(InputError, match="positive"):
        service.set_box(store, VIDEO, TRACK, 1, dims=[0.0, 1.0, 1.0])
    assert len(service.history(store, track_id=TRACK)) == 1


def test_another_track_is_untouched(store):
    before = _rows(store, "boxes", track=2)
    service.keyframe(store, VIDEO, TRACK, 4, "full")
    service.set_box(store, VIDEO, TRACK, 4, center=[0.0, 0.0, 0.0])
    assert _rows(store, "boxes", track=2) == before


def test_copy_propagate_and_proportions_set_boxes_with_their_source(store):
    service.set_box(store, VIDEO, TRACK, 9, center=[7.0, 7.0, 1.0], dims=[3.0, 1.0, 2.0],
                    track_wide=False)
    service.copy_box(store, VIDEO, TRACK, 10, "prev")
    boxes = {b["frame"]: b for b in _rows(store, "boxes")}
    assert boxes[10]["source"] == "copied" and boxes[10]["cx"] == 7.0
    service.proportions(store, VIDEO, TRACK, 11, species="zebra")
    b = {b["frame"]: b for b in _rows(store, "boxes")}[11]
    from wildlift.annotate.proportions import species_ratios

    ratios = species_ratios("zebra")
    assert np.allclose(np.array([b["l"], b["w"], b["h"]]) / b["l"], ratios / ratios[0])
    assert np.prod([b["l"], b["w"], b["h"]]) == pytest.approx(2.5 * 0.7 * 1.4)
    version = service.propagate(store, VIDEO, 2, 3).version
    assert version == N
    others = _rows(store, "boxes", track=2)
    assert {(r["l"], r["w"], r["h"], r["source"]) for r in others} == {(2.5, 0.7, 1.4,
                                                                        "propagated")}
    assert [r["cx"] for r in others] == pytest.approx([0.1 * f for f in range(N)])
    with pytest.raises(InputError, match="no box before"):
        service.copy_box(store, VIDEO, TRACK, 0, "prev")


def _dims(path, track: int = TRACK) -> dict[int, tuple]:
    # Rounded: interpolation's LERP adds float noise to equal sizes.
    return {b["frame"]: tuple(round(b[k], 9) for k in "lwh") for b in _rows(path, "boxes", track)}


def test_new_dims_are_the_whole_tracks_unless_said_otherwise(store):
    service.set_box(store, VIDEO, TRACK, 5, center=[9.0, 9.0, 1.0])  # an edit elsewhere
    service.keyframe(store, VIDEO, TRACK, 20, "full")
    service.keyframe(store, VIDEO, TRACK, 30, "full")
    service.set_box(store, VIDEO, TRACK, 12, dims=[3.0, 1.0, 2.0])
    boxes = {b["frame"]: b for b in _rows(store, "boxes")}
    # Every box takes the size: the automatic ones, the edited one at 5 (its centre
    # kept), and the keyframes' interpolation between them.
    assert set(_dims(store).values()) == {(3.0, 1.0, 2.0)}
    assert boxes[5]["cx"] == 9.0 and boxes[5]["source"] == "edited"
    assert boxes[25]["source"] == "interpolated" and boxes[0]["source"] == "auto"
    assert _dims(store, track=2)[0] == (2.5, 0.7, 1.4)  # another track is another animal
    # One frame alone, when asked.
    service.set_box(store, VIDEO, TRACK, 13, dims=[1.0, 1.0, 1.0], track_wide=False)
    dims = _dims(store)
    assert dims[13] == (1.0, 1.0, 1.0) and dims[14] == (3.0, 1.0, 2.0)
    # The same size again changes nothing track-wide; a centre-only edit keeps the size.
    kinds = [r["event_type"] for r in service.history(store, track_id=TRACK)]
    service.set_box(store, VIDEO, TRACK, 14, center=[0.0, 0.0, 0.0])
    assert [r["event_type"] for r in service.history(store, track_id=TRACK)] == [
        *kinds, "BoxSet"]
    assert _dims(store)[14] == (3.0, 1.0, 2.0)
    # A rebuild gives the same views.
    before = _rows(store, "boxes")
    with store_service.open_store(store) as opened:
        opened.rebuild("annotate")
    assert _rows(store, "boxes") == before


def test_undoing_a_track_wide_size_restores_every_box(store):
    service.set_box(store, VIDEO, TRACK, 5, center=[9.0, 9.0, 1.0])
    before = _rows(store, "boxes")
    service.set_box(store, VIDEO, TRACK, 12, dims=[3.0, 1.0, 2.0])
    service.undo(store, VIDEO, TRACK)
    after = _rows(store, "boxes")
    # The fit's own size is back on the automatic boxes and the edit's on frame 5; the
    # boxes the undo set are edits now (as every undo of a BoxSet makes them).
    assert _dims(store) == {b["frame"]: tuple(round(b[k], 9) for k in "lwh") for b in before}
    assert [b["cx"] for b in after] == [b["cx"] for b in before]
    assert {b["frame"]: b["source"] for b in after if b["source"] != "auto"} == {
        5: "edited", 12: "edited"}
    # A second size, undone, goes back to the first.
    service.set_box(store, VIDEO, TRACK, 12, dims=[3.0, 1.0, 2.0])
    service.set_box(store, VIDEO, TRACK, 20, dims=[4.0, 1.0, 2.0])
    service.undo(store, VIDEO, TRACK)
    assert set(_dims(store).values()) == {(3.0, 1.0, 2.0)}


def test_a_split_keeps_the_size_on_both_parts_and_a_merge_keeps_the_kept_tracks(store):
    service.set_box(store, VIDEO, 2, 3, dims=[3.0, 1.0, 2.0])
    service.split(store, VIDEO, 2, 20)
    assert set(_dims(store, track=3).values()) == {(3.0, 1.0, 2.0)}
    service.set_box(store, VIDEO, 3, 25, dims=[4.0, 1.0, 2.0])
    service.merge(store, VIDEO, 2, 3)
    dims = _dims(store, track=2)
    # The merged boxes are automatic ones now on track 2, which has its own size; the
    # edited box at 25 keeps the size it was given.
    assert dims[30] == (3.0, 1.0, 2.0) and dims[25] == (4.0, 1.0, 2.0)


def test_merge_and_split_move_a_tracks_boxes(store):
    service.set_box(store, VIDEO, 2, 3, center=[5.0, 5.0, 5.0])
    service.split(store, VIDEO, 2, 20)
    assert [r["frame"] for r in _rows(store, "boxes", track=2)] == list(range(20))
    assert [r["frame"] for r in _rows(store, "boxes", track=3)] == list(range(20, N))
    service.merge(store, VIDEO, 2, 3)
    merged = _rows(store, "boxes", track=2)
    assert [r["frame"] for r in merged] == list(range(N)) and merged[3]["cx"] == 5.0
    assert _rows(store, "boxes", track=3) == []
    # A later split never reuses an id some track already had.
    service.split(store, VIDEO, 2, 30)
    assert _rows(store, "boxes", track=4) and not _rows(store, "boxes", track=3)
    with pytest.raises(InputError, match="itself"):
        service.merge(store, VIDEO, 2, 2)
    with pytest.raises(InputError, match="split after"):
        service.split(store, VIDEO, 2, 0)


def _all_boxes(path) -> list[tuple]:
    """Every box of the store, whatever its track: (frame, centre, dims, quat)."""
    with store_service.open_for_reading(path) as opened:
        return sorted(tuple(r.values()) for r in opened.query(
            "SELECT frame, cx, cy, cz, l, w, h, qw, qx, qy, qz FROM boxes").to_pylist())


def _head(path) -> int:
    with store_service.open_for_reading(path) as opened:
        return opened.head_position()


def test_merging_tracks_that_share_frames_is_refused_naming_them(store):
    head, before = _head(store), _all_boxes(store)
    with pytest.raises(InputError, match=r"both have a box at 40 frames \(0-39\).*--prefer"):
        service.merge(store, VIDEO, TRACK, 2)
    assert _head(store) == head and _all_boxes(store) == before


def test_a_merge_with_a_preference_keeps_every_box(store):
    service.set_box(store, VIDEO, 2, 5, center=[9.0, 9.0, 9.0])
    before = _all_boxes(store)
    theirs = {r["frame"]: r for r in _rows(store, "boxes", track=2)}
    service.merge(store, VIDEO, TRACK, 2, prefer=2)
    assert _all_boxes(store) == before  # moved between tracks, none lost or changed
    kept = {r["frame"]: r for r in _rows(store, "boxes", track=TRACK)}
    assert kept[5]["cx"] == 9.0 and kept[5]["source"] == "edited"
    assert all(kept[f]["cx"] == theirs[f]["cx"] for f in kept)
    assert [r["frame"] for r in _rows(store, "boxes", track=2)] == list(range(N))
    after = service.history(store, video_id=VIDEO, track_id=TRACK)[-1]
    assert after["event_type"] == "TracksMerged" and '"overlap_frames":[0,1,' in after["after"]


def test_a_rejected_box_gives_way_without_a_preference(store):
    # Track 3 is track 2's frames 20 on; track 1 is rejected there, so track 3's boxes win.
    service.split(store, VIDEO, 2, 20)
    for f in range(20, N):
        service.review(store, VIDEO, TRACK, f, "rejected")
    before = _all_boxes(store)
    service.merge(store, VIDEO, TRACK, 3)
    assert _all_boxes(store) == before
    kept = _rows(store, "boxes", track=TRACK)
    assert [r["frame"] for r in kept] == list(range(N))
    assert {r["reviewed"] for r in kept[20:]} == {None}
    residue = _rows(store, "boxes", track=3)
    assert [r["frame"] for r in residue] == list(range(20, N))
    assert {r["reviewed"] for r in residue} == {"rejected"}


def test_a_merge_that_would_interpolate_over_boxes_is_refused(store):
    service.split(store, VIDEO, 2, 20)  # track 3: frames 20-39
    service.split(store, VIDEO, TRACK, 10)  # track 4: frames 10-39 of track 1
    service.split(store, VIDEO, 4, 30)  # track 5: frames 30-39
    for f in (0, 9):
        service.keyframe(store, VIDEO, TRACK, f, "full")
    service.keyframe(store, VIDEO, 5, 39, "full")
    service.merge(store, VIDEO, 5, 3, prefer=5)  # 3's frames 20-29 join 5, 30-39 stay
    head = _head(store)
    # Track 1 (0-9, full keyframes at 0 and 9) and 5 (20-39, a full keyframe at 39): the
    # joined keyframes 9 and 39 would fill the gap 10-19 and interpolate over 5's 20-38.
    with pytest.raises(InputError, match="would change or add boxes at frames 10-38"):
        service.merge(store, VIDEO, TRACK, 5)
    assert _head(store) == head


def test_a_merge_checks_the_other_tracks_version_too(store):
    service.split(store, VIDEO, 2, 20)
    service.split(store, VIDEO, TRACK, 20)  # 1: 0-19, 4: 20-39; 2: 0-19, 3: 20-39
    with store_service.open_for_reading(store) as opened:
        seen = opened.stream_version("track:v1:3")
    service.set_box(store, VIDEO, 3, 25, center=[1.0, 1.0, 1.0])
    # A merge that read track 3 before that edit is refused as a whole.
    with pytest.raises(ConcurrencyError):
        with store_service.open_store(store) as opened:
            from store import AppendBatch
            from wildlift.events import TracksMerged

            opened.append_batches([
                AppendBatch(stream_id="track:v1:1", expected_version=1, events=[TracksMerged(
                    video_id=VIDEO, track_id=1, merged_track_id=3,
                    prefer="kept").to_new_event()]),
                AppendBatch(stream_id="track:v1:3", expected_version=seen, events=[])])
    assert service.merge(store, VIDEO, TRACK, 3).version == 2


def test_a_split_track_keeps_its_detections_and_lineage(store):
    result = service.split(store, VIDEO, 2, 20)
    assert result.new_track_id == 3 and result.version == 1
    moved = _rows(store, "boxes", track=3)
    assert {r["det_track_id"] for r in moved} == {2}
    with store_service.open_for_reading(store) as opened:
        lineage = opened.query("SELECT * FROM track_lineage WHERE track_id = 3").to_pylist()
    assert lineage == [{"video_id": VIDEO, "track_id": 3, "origin_track_id": 2,
                        "parent_track_id": 2, "split_frame": 20}]
    service.split(store, VIDEO, 3, 30)  # a split of a split descends from the tracker's 2
    with store_service.open_for_reading(store) as opened:
        assert opened.query("SELECT origin_track_id FROM track_lineage WHERE track_id = 4"
                            ).to_pylist() == [{"origin_track_id": 2}]


def test_merges_and_splits_rebuild_to_the_same_views(store):
    service.split(store, VIDEO, 2, 20)
    service.merge(store, VIDEO, TRACK, 3, prefer=3)
    service.split(store, VIDEO, TRACK, 30)
    tables = ("boxes", "face_labels", "track_lineage")

    def read():
        with store_service.open_for_reading(store) as opened:
            return {t: sorted(map(str, opened.query(f"SELECT * FROM {t}").to_pylist()))
                    for t in tables}

    before = read()
    with store_service.open_store(store) as opened:
        opened.rebuild("annotate")
    assert read() == before


def _refit(path, run: str, track_run: str = "track-1") -> None:
    """A new fit run of both tracker tracks, boxes moved a little."""
    events = []
    for track in (1, 2):
        fitted = _fitted(track)
        boxes = [{**b, "center": [b["center"][0], 0.5, 1.0]} for b in fitted.boxes]
        events.append(dataclasses.replace(fitted, run_id=run, track_run_id=track_run,
                                          boxes=boxes).to_new_event(actor="pipeline:fit@0"))
    events.append(FittingRan(video_id=VIDEO, run_id=run, track_run_id=track_run,
                             settings={}, n_tracks=2, n_boxes=2 * N).to_new_event(
                                 actor="pipeline:fit@0"))
    with store_service.open_store(path) as opened:
        opened.append(video_stream(VIDEO), events)


def _owners(path) -> dict[int, list[int]]:
    with store_service.open_for_reading(path) as opened:
        rows = opened.query("SELECT track_id, frame FROM boxes ORDER BY 1, 2").to_pylist()
    out: dict[int, list[int]] = {}
    for r in rows:
        out.setdefault(r["track_id"], []).append(r["frame"])
    return out


def test_a_refit_keeps_the_merges_and_splits_people_made(store):
    service.split(store, VIDEO, 2, 20)  # 2: 0-19, 3: 20-39
    service.split(store, VIDEO, TRACK, 30)  # 1: 0-29, 4: 30-39
    service.merge(store, VIDEO, 3, 4, prefer=3)  # 3: 20-39, 4 keeps its 30-39
    before = _owners(store)
    _refit(store, "fit-2")
    assert _owners(store) == before
    assert {r["cy"] for r in _rows(store, "boxes", track=3)} == {0.5}  # the new fits
    # A refit of another tracking run is of other identities: they take their own ids.
    _refit(store, "fit-3", track_run="track-2")
    assert _owners(store) == {1: list(range(N)), 2: list(range(N))}
