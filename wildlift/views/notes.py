"""The ``notes`` view: every annotator's note, one row each."""

from __future__ import annotations

import duckdb
import pyarrow as pa

from store import registered
from wildlift.views.base import VideoProjector


class NotesProjector(VideoProjector):
    name = "notes"
    version = 1
    tables = ("notes",)
    event_types = ("NoteAdded",)

    def create(self, con: duckdb.DuckDBPyConnection) -> None:
        con.execute(
            """CREATE TABLE notes (
                global_position BIGINT NOT NULL,
                event_id VARCHAR NOT NULL,
                video_id VARCHAR NOT NULL,
                track_id BIGINT,
                frame BIGINT,
                text VARCHAR NOT NULL,
                actor VARCHAR NOT NULL,
                recorded_at TIMESTAMPTZ NOT NULL
            )"""
        )

    def apply(self, con: duckdb.DuckDBPyConnection, events: pa.Table) -> None:
        with registered(con, "_notes_batch", events):
            con.execute(
                """INSERT INTO notes
                SELECT global_position, event_id, payload::JSON->>'video_id',
                       (payload::JSON->>'track_id')::BIGINT, (payload::JSON->>'frame')::BIGINT,
                       payload::JSON->>'text', actor, recorded_at
                FROM _notes_batch WHERE event_type = 'NoteAdded'"""
            )
