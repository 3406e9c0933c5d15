"""One small simulated survey, through the whole pipeline, shared by the exporter tests.

zebra-herd (seed 0), 16 frames at 320x180: ingest with the SRT, the synthetic
reconstruction and segmentation, tracking, the box fit, one edited box, one rejected box,
one accepted box, and a viewpoint run. Deterministic: the same run gives the same store.
Every detection of it has a box; `strays` adds two animals that have none.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from support.sim import fitted_store

from store import AppendBatch
from wildlift import service as store_service
from wildlift.annotate import service as annotate
from wildlift.events import DetectionsRecorded, FrameTracked, video_stream
from wildlift.io import rle as rle_io
from wildlift.sim import PRESETS, SimOptions, simulate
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
    # The harsh preset the golden files were written under (the exporters' format, not
    # the reconstruction, is what they check).
    simulate(flight, "zebra-herd", 0, frames=16, size=(320, 180),
             options=SimOptions(reconstruction=PRESETS["harsh"]))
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


@dataclass(frozen=True)
class Strays:
    store: Path
    untracked: tuple[int, tuple[float, float, float, float]]
    """(frame, mask box x1, y1, x2, y2) of a detection no track took."""
    dropped: tuple[int, tuple[float, float, float, float]]
    """The same of a detection whose cluster the lift dropped."""


@pytest.fixture(scope="session")
def strays(survey, tmp_path_factory) -> Strays:
    """A copy of the survey whose segmentation found two more animals, in frames 3 and 4,
    that never got a box: one the tracker did not assign, one the lift dropped (too few
    points), recorded as the pipeline records them."""
    store = tmp_path_factory.mktemp("strays") / "store"
    shutil.copytree(survey.store, store)
    with store_service.open_for_reading(store) as opened:
        runs = {r["stage"]: r["run_id"] for r in opened.query(
            "SELECT stage, run_id FROM rt_runs WHERE video_id = 'herd'").to_pylist()}
        det_id = opened.query("SELECT max(det_id) + 1 AS d FROM detections").to_pylist()[0]["d"]
    found = {}
    events = []
    for frame, (rows, cols) in ((3, (slice(5, 15), slice(8, 30))),
                                (4, (slice(150, 172), slice(280, 301)))):
        mask = np.zeros((180, 320), bool)
        mask[rows, cols] = True
        rle = rle_io.encode(mask)
        found[frame] = rle_io.bbox_xyxy(rle)
        events.append(DetectionsRecorded(video_id="herd", run_id=runs["segment"], frame=frame,
                                         detections=[{"det_id": det_id, "class_name": "zebra",
                                                      "score": 0.8,
                                                      "bbox": list(found[frame]),
                                                      "rle": rle}]))
    events.append(FrameTracked(
        video_id="herd", run_id=runs["track"], seg_run_id=runs["segment"],
        recon_run_id=runs["reconstruct"], frame=4,
        detections=[{"det_id": det_id, "n_raw": 3, "n_points": 0, "centroid": None,
                     "extent": None, "dropped": "3 points under the mask (< 20)",
                     "track_id": None, "reidentified": False}]))
    store_service.append(store, [AppendBatch(stream_id=video_stream("herd"), events=[
        e.to_new_event(actor="test") for e in events])])
    return Strays(store, (3, found[3]), (4, found[4]))
