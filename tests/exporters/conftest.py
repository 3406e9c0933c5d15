"""One small simulated survey, through the whole pipeline, shared by the exporter tests.

zebra-herd (seed 0), 16 frames at 320x180: ingest with the SRT, the synthetic
reconstruction and segmentation, tracking, the box fit, one edited box, one rejected box,
one accepted box, and a viewpoint run. Deterministic: the same run gives the same store.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from support.sim import fitted_store

from wildlift import service as store_service
from wildlift.annotate import service as annotate
from wildlift.sim import simulate
from wildlift.viewpoint.service import compute_viewpoints


@dataclass(frozen=True)
class Survey:
    store: Path
    flight: Path
    edited: tuple[int, int]
    """(track, frame) of the box a person set."""
    rejected: tuple[int, int]
    accepted: tuple[int, int]


@pytest.fixture(scope="session")
def survey(tmp_path_factory) -> Survey:
    work = tmp_path_factory.mktemp("export-survey")
    flight, store = work / "flight", work / "store"
    simulate(flight, "zebra-herd", 0, frames=16, size=(320, 180))
    fitted_store(flight, store, "herd")
    with store_service.open_for_reading(store) as opened:
        rows = opened.query("SELECT track_id, frame, cx, cy, cz FROM boxes ORDER BY track_id, "
                            "frame").to_pylist()
    first, second, third = rows[0], rows[1], rows[2]
    annotate.set_box(store, "herd", first["track_id"], first["frame"],
                     center=[first["cx"], first["cy"], first["cz"] + 0.01])
    annotate.review(store, "herd", second["track_id"], second["frame"], "rejected")
    annotate.review(store, "herd", third["track_id"], third["frame"], "accepted")
    compute_viewpoints(store, "herd")
    return Survey(store, flight, (first["track_id"], first["frame"]),
                  (second["track_id"], second["frame"]), (third["track_id"], third["frame"]))
