"""The views snapshot split by video: an edit's refresh rewrites that video's files, and
what other processes read from it is the database's state exactly."""

from __future__ import annotations

import datetime as dt

from store.snapshot import Manifest, SnapshotReader
from wildlift.annotate import service
from wildlift.session import Session
from wildlift.sim.archive import ArchiveSize, make_archive
from wildlift.views import projectors


def _tables(con, names) -> dict[str, list[str]]:
    """Every row of each table, as text (timestamps in UTC: the snapshot's files and the
    database name the zone differently)."""
    def text(row: tuple) -> str:
        return repr(tuple(v.astimezone(dt.UTC).isoformat() if isinstance(v, dt.datetime)
                          else v for v in row))

    return {t: sorted(map(text, con.execute(f"SELECT * FROM {t}").fetchall())) for t in names}


def test_an_edit_rewrites_its_video_s_files_and_the_snapshot_is_the_database(tmp_path):
    path = tmp_path / "store"
    make_archive(path, ArchiveSize(flights=2, frames=20, animals=2, edits=0))
    names = [t for p in projectors() for t in p.tables]
    with Session.hold(path) as held:
        before = held.store.write_snapshot()
        service.set_box(held, "flight0001", 1, 4, center=[1.0, 2.0, 0.5])
        service.review(held, "flight0001", 2, 6, "rejected")
        service.label_faces(held, "flight0001", 1, 8, front="-x", top="+z", left="-y")
        service.keyframe(held, "flight0001", 1, 10, "full")
        split = service.split(held, "flight0001", 2, 12)
        service.undo(held, "flight0001", 1)  # the keyframe
        after = held.store.write_snapshot()
        cur = held.store.recorder.cursor()
        try:
            database = _tables(cur, names)
        finally:
            cur.close()
    assert split.new_track_id is not None
    for table in ("boxes", "box_edits", "history", "face_labels", "coverage"):
        old, new = before.tables[table], after.tables[table]
        assert new.key == "video_id"
        if table in ("box_edits", "history"):  # only the second flight was ever edited
            assert set(new.parts) == {"flight0001"}, table
        else:
            assert new.parts["flight0000"] == old.parts["flight0000"], table  # kept
        assert new.parts["flight0001"] != old.parts.get("flight0001"), table
    assert Manifest.load(path / "views") == after
    reader = SnapshotReader(path / "views", held.store.recorder.schemas)
    try:
        cur = reader.cursor()
        assert _tables(cur, names) == database
        cur.close()
    finally:
        reader.close()
