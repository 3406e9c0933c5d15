"""The exporters' shared ground: no name from the data writes outside the folder, and a
box keeps its species and its detection through merges and splits."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from support.reliability import record

from exporters.source import inside, load_export
from wildlift.annotate import service as annotate
from wildlift.errors import ExportError


def test_names_from_the_data_never_leave_the_export_folder(tmp_path):
    assert inside(tmp_path, "images/v1/000001.jpg") == (tmp_path / "images/v1/000001.jpg"
                                                        ).resolve()
    for escape in ("../x.txt", "images/../../x", "/etc/passwd", "seqinfo/../../../x.ini", "."):
        with pytest.raises(ExportError, match="outside the export folder"):
            inside(tmp_path, escape)
    assert list(tmp_path.iterdir()) == []
    record("security", "export paths that would leave the export folder", refused=5)


def test_split_and_merged_tracks_keep_their_species_and_masks(survey, tmp_path):
    store = tmp_path / "store"
    shutil.copytree(survey.store, store)
    before = load_export(store).videos[0]
    track = int(np.bincount(before.track_ids).argmax())  # the longest track
    frames = before.frames[before.track_ids == track]
    species = before.classes[int(np.nonzero(before.track_ids == track)[0][0])]
    new = annotate.split(store, "herd", track, int(frames[len(frames) // 2])).new_track_id
    after = load_export(store).videos[0]
    mine = after.track_ids == new
    assert mine.any() and {after.classes[i] for i in np.nonzero(mine)[0]} == {species}
    # Every exported box keeps the mask and 2D box of the detection it was fitted to.
    key = {(f, t): i for i, (f, t) in enumerate(zip(before.frames, before.track_ids,
                                                    strict=True))}
    for i in np.nonzero(mine)[0]:
        j = key[after.frames[i], track]
        assert after.rles[i] == before.rles[j]
        assert np.array_equal(after.bbox2d[i], before.bbox2d[j], equal_nan=True)
    annotate.merge(store, "herd", track, new)
    again = load_export(store).videos[0]
    assert np.array_equal(again.track_ids, before.track_ids) and again.rles == before.rles
    assert again.classes == before.classes
