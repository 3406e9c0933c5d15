"""What every WildLIFT projector shares: its tables split by video."""

from __future__ import annotations

import orjson
import pyarrow as pa

from store import Projector


class VideoProjector(Projector):
    """A projector whose rows each belong to one video (``video_id``), as every WildLIFT
    event does: the snapshot keeps a file per video, so a refresh after an edit rewrites
    that video's rows, not the archive's."""

    partition_key = "video_id"

    def partitions(self, events: pa.Table) -> set[str] | None:
        videos = set()
        for payload in events.column("payload").to_pylist():
            video = orjson.loads(payload).get("video_id")
            if not isinstance(video, str):
                return None  # not a video's: any part may change
            videos.add(video)
        return videos
