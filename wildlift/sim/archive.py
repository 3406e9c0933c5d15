"""A season's archive, cheap to make: stores of many long flights for measuring how every
cost grows (benchmarks/scale_bench.py), without rendering a frame or running a model.

Each flight is one video with the events a real run appends, in the same batches and
order (ingest, reconstruct, segment, track, fit, viewpoints; then a few edits): a
`VideoRegistered` and a `TelemetryMatched` with one record per frame; per frame a
`FrameReconstructed`, a `DetectionsRecorded` and a `FrameTracked`; per animal a
`BoxesFitted` and a `ViewpointsScored` covering every frame. The values are made up but
have the shapes and sizes of real ones (docs/architecture.md §8.3): boxes move smoothly,
every animal is seen in every frame, masks are ellipses from a pool of precomputed RLEs,
all frames share one small depth artifact (the artifact store keeps one copy of
identical content), and every flight's video is one plain footage file beside the store
(what the exports and the box tool read frames from). Nothing here is a truth to score
against.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from store import AppendBatch, uuid7
from wildlift.events import (
    BoxesFitted,
    BoxReviewed,
    BoxSet,
    DetectionsRecorded,
    DomainEvent,
    FacesLabelled,
    FittingRan,
    FrameReconstructed,
    FrameTracked,
    KeyframeSet,
    ReconstructionRan,
    SegmentationRan,
    TelemetryMatched,
    TrackingRan,
    VideoRegistered,
    ViewpointsRan,
    ViewpointsScored,
    track_stream,
    video_stream,
)
from wildlift.rt.service import stage_actor
from wildlift.session import Session
from wildlift.viewpoint.visibility import VIEW_FACES

SPECIES = ("zebra", "giraffe", "elephant", "rhino")
_DIMS = {"zebra": (2.4, 0.8, 1.4), "giraffe": (2.6, 1.0, 4.8), "elephant": (5.0, 2.2, 3.2),
         "rhino": (3.8, 1.6, 1.7)}
_SIZE = (512, 288)  # (width, height) of a frame
_FPS = 10.0
_GRADES = ("A", "B", "C", "F")
_WILDBOOK = ("left", "frontleft", "front", "frontright", "right", "backright", "back",
             "backleft")
_MASKS = 64  # RLEs in the pool


@dataclasses.dataclass(frozen=True, slots=True)
class ArchiveSize:
    """How big an archive is: ``flights`` videos of ``frames`` frames, ``animals`` in each
    frame (each animal one track), and ``edits`` human edits per flight."""

    flights: int
    frames: int = 2000
    animals: int = 10
    edits: int = 20

    def __post_init__(self) -> None:
        if self.flights < 1 or self.frames < 2 or self.animals < 1 or self.edits < 0:
            raise ValueError(f"an archive needs at least one flight of two frames and one "
                             f"animal, got {self}")

    @property
    def boxes(self) -> int:
        return self.flights * self.frames * self.animals


@dataclasses.dataclass(frozen=True, slots=True)
class ArchiveReport:
    """What `make_archive` wrote."""

    size: ArchiveSize
    videos: list[str]
    events: int
    seconds: float


def flight_id(index: int) -> str:
    """The video id of the archive's ``index``-th flight (from 0)."""
    return f"flight{index:04d}"


def make_archive(store: Path, size: ArchiveSize, *, seed: int = 0,
                 first_flight: int = 0) -> ArchiveReport:
    """Append ``size.flights`` flights (numbered from ``first_flight``) to the store at
    ``store`` (created if new), each stage in its own batch as a run appends it; the
    views fold as they go."""
    from wildlift.service import init_store

    started = time.perf_counter()
    init_store(Path(store))
    footage = footage_path(Path(store), size.frames)
    if not footage.exists():
        _write_footage(footage, size.frames)
    videos, events = [], 0
    with Session.hold(Path(store)) as session:
        depth = session.artifacts.put_arrays({
            "depth": np.full((36, 64), 30.0, np.float32),
            "conf": np.ones((36, 64), np.float32)}).to_json()
        masks = _mask_pool(np.random.default_rng(seed))
        for index in range(first_flight, first_flight + size.flights):
            rng = np.random.default_rng([seed, index])
            flight = _Flight(index, size, rng, depth, masks, footage)
            for batch in flight.batches(session):
                session.append([batch])
                events += len(batch.events)
            videos.append(flight.video_id)
    return ArchiveReport(size, videos, events, time.perf_counter() - started)


def footage_path(store: Path, frames: int) -> Path:
    """The footage file of ``frames`` frames of the archive at ``store``: beside it, as a
    video is beside a real store."""
    return store.with_name(f"{store.name}-footage-{frames}.mp4")


def _write_footage(path: Path, frames: int) -> None:
    """``frames`` frames of plain grass, small and quick to encode."""
    import cv2

    width, height = _SIZE
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), _FPS, (width, height))
    if not writer.isOpened():
        raise OSError(f"cannot write {tmp}")
    grass = np.zeros((height, width, 3), np.uint8)
    grass[:] = (60, 130, 90)
    for f in range(frames):
        grass[:, :, 2] = 80 + f % 40  # a frame differs from the last, as footage does
        writer.write(grass)
    writer.release()
    tmp.replace(path)


def _mask_pool(rng: np.random.Generator) -> list[tuple[dict[str, Any], list[float]]]:
    """``(rle, bbox)`` of ellipses of animal sizes at random places in a frame."""
    from wildlift.io.rle import encode

    width, height = _SIZE
    ys, xs = np.mgrid[0:height, 0:width]
    pool = []
    for _ in range(_MASKS):
        a, b = rng.uniform(12, 40), rng.uniform(8, 24)
        cx, cy = rng.uniform(a, width - a), rng.uniform(b, height - b)
        mask = ((xs - cx) / a) ** 2 + ((ys - cy) / b) ** 2 <= 1.0
        rows, cols = np.nonzero(mask)
        bbox = [float(cols.min()), float(rows.min()), float(cols.max() + 1),
                float(rows.max() + 1)]
        pool.append((encode(mask), bbox))
    return pool


class _Flight:
    """One flight's made-up animals, camera and scores."""

    def __init__(self, index: int, size: ArchiveSize, rng: np.random.Generator,
                 depth: dict[str, Any], masks: list[tuple[dict[str, Any], list[float]]],
                 footage: Path) -> None:
        self.video_id, self.size, self.rng = flight_id(index), size, rng
        self.depth, self.masks, self.footage = depth, masks, footage
        n, t = size.animals, np.arange(size.frames)
        self.species = [SPECIES[(i + index) % len(SPECIES)] for i in range(n)]
        start = rng.uniform(-40, 40, (n, 1, 2))
        speed = rng.uniform(0.05, 0.4, (n, 1, 1))
        turn = rng.uniform(-0.01, 0.01, (n, 1, 1))
        heading0 = rng.uniform(-math.pi, math.pi, (n, 1, 1))
        heading = heading0 + turn * t[None, :, None]  # (N, T, 1)
        step = speed * np.concatenate([np.cos(heading), np.sin(heading)], axis=2)
        self.xy = start + np.cumsum(step, axis=1)  # (N, T, 2) world metres
        self.yaw = heading[..., 0]  # (N, T)
        self.camera_xy = self.xy.mean(axis=0)  # (T, 2): the drone follows the herd

    def batches(self, session: Session) -> Iterator[AppendBatch]:
        size, vid = self.size, self.video_id
        frames = range(size.frames)
        yield self._run("ingest", [
            VideoRegistered(video_id=vid, path=str(self.footage.resolve()),
                            sha256=hashlib.sha256(vid.encode()).hexdigest(), fps=_FPS,
                            n_frames=size.frames, width=_SIZE[0], height=_SIZE[1],
                            duration_s=size.frames / _FPS, sample_fps=_FPS,
                            species_prompt=sorted(set(self.species)),
                            frames=[{"frame": f, "source_frame": f, "t": f / _FPS}
                                    for f in frames]),
            TelemetryMatched(video_id=vid, source=f"/archive/{vid}.SRT",
                             sha256=hashlib.sha256(vid.encode() + b"srt").hexdigest(),
                             family="dji-srt-brackets", n_cues=size.frames, n_skipped=0,
                             frames=[self._telemetry(f) for f in frames])])
        recon, seg, track, fit = (str(uuid7()) for _ in range(4))
        yield self._run("reconstruct", [
            *(self._reconstructed(recon, f) for f in frames),
            ReconstructionRan(video_id=vid, run_id=recon, backend="archive", settings={},
                              n_frames=size.frames)])
        yield self._run("segment", [
            *(self._detected(seg, f) for f in frames),
            SegmentationRan(video_id=vid, run_id=seg, backend="archive",
                            prompt=sorted(set(self.species)), settings={},
                            n_frames=size.frames, n_detections=size.frames * size.animals)])
        yield self._run("track", [
            *(self._tracked(track, seg, recon, f) for f in frames),
            TrackingRan(video_id=vid, run_id=track, seg_run_id=seg, recon_run_id=recon,
                        lift={}, tracker={}, n_tracks=size.animals,
                        n_assigned=size.frames * size.animals, n_dropped=0)])
        yield self._run("fit", [
            *(self._fitted(fit, track, a) for a in range(size.animals)),
            FittingRan(video_id=vid, run_id=fit, track_run_id=track, settings={},
                       n_tracks=size.animals, n_boxes=size.boxes // size.flights,
                       scale={"metres_per_unit": 1.0, "spread": 0.02,
                              "n_frames": size.frames})])
        run = str(uuid7())
        as_of = session.store.head_position() if session.store is not None else 0
        yield self._run("viewpoints", [
            *(self._scored(run, a) for a in range(size.animals)),
            ViewpointsRan(video_id=vid, run_id=run, as_of_position=as_of, settings={},
                          n_tracks=size.animals, n_frames=size.frames)])
        yield from self._edits()

    def _run(self, stage: str, events: list[DomainEvent]) -> AppendBatch:
        run_id = getattr(events[-1], "run_id", None) or str(uuid7())
        return AppendBatch(stream_id=video_stream(self.video_id), events=[
            e.to_new_event(actor=stage_actor(stage), correlation_id=run_id) for e in events])

    def _telemetry(self, frame: int) -> dict[str, Any]:
        east, north = self.camera_xy[frame]
        return {"frame": frame, "cue_index": frame, "lat": -1.5 + north / 111_320.0,
                "lon": 35.1 + east / 111_320.0, "rel_alt": 30.0, "abs_alt": 1630.0,
                "gimbal_pitch": -45.0, "gimbal_yaw": 0.0, "gimbal_roll": 0.0,
                "focal_len": 24.0, "dzoom_ratio": 1.0, "drone_pitch": None,
                "drone_roll": None, "drone_yaw": None}

    def _reconstructed(self, run: str, frame: int) -> FrameReconstructed:
        east, north = self.camera_xy[frame]
        s = math.sqrt(0.5)  # looking down at 45 degrees, OpenCV axes
        cam2world = [1.0, 0.0, 0.0, float(east), 0.0, -s, s, float(north) - 30.0,
                     0.0, -s, -s, 30.0, 0.0, 0.0, 0.0, 1.0]
        return FrameReconstructed(video_id=self.video_id, run_id=run, frame=frame,
                                  cam2world=cam2world,
                                  K=[500.0, 0.0, 256.0, 0.0, 500.0, 144.0, 0.0, 0.0, 1.0],
                                  model_size=list(_SIZE), resized=list(_SIZE), crop=[0, 0],
                                  artifact=self.depth)

    def _mask(self, animal: int, frame: int) -> tuple[dict[str, Any], list[float]]:
        return self.masks[(animal * 7 + frame // 25) % len(self.masks)]

    def _detected(self, run: str, frame: int) -> DetectionsRecorded:
        dets = []
        for a in range(self.size.animals):
            rle, bbox = self._mask(a, frame)
            dets.append({"det_id": a, "class_name": self.species[a],
                         "score": round(0.6 + 0.39 * ((a * 31 + frame) % 100) / 100, 6),
                         "bbox": bbox, "rle": rle})
        return DetectionsRecorded(video_id=self.video_id, run_id=run, frame=frame,
                                  detections=dets)

    def _tracked(self, run: str, seg: str, recon: str, frame: int) -> FrameTracked:
        dets = []
        for a in range(self.size.animals):
            x, y = self.xy[a, frame]
            length, width, height = _DIMS[self.species[a]]
            dets.append({"det_id": a, "n_raw": 820, "n_points": 800,
                         "centroid": [float(x), float(y), height / 2],
                         "extent": [length, width, height], "dropped": None,
                         "track_id": a + 1, "reidentified": False})
        return FrameTracked(video_id=self.video_id, run_id=run, seg_run_id=seg,
                            recon_run_id=recon, frame=frame, detections=dets)

    def _fitted(self, run: str, track_run: str, animal: int) -> BoxesFitted:
        dims = list(_DIMS[self.species[animal]])
        boxes = []
        for f in range(self.size.frames):
            x, y = self.xy[animal, f]
            half = self.yaw[animal, f] / 2
            boxes.append({"frame": f, "center": [float(x), float(y), dims[2] / 2],
                          "dims": dims, "quat": [math.cos(half), 0.0, 0.0, math.sin(half)],
                          "heading_confidence": 0.9, "n_points": 800, "confidence": 0.7,
                          "inliers": 0.85, "silhouette": 0.75})
        return BoxesFitted(video_id=self.video_id, run_id=run, track_run_id=track_run,
                           track_id=animal + 1, up="gimbal", boxes=boxes)

    def _scored(self, run: str, animal: int) -> ViewpointsScored:
        t = self.size.frames
        frames = list(range(t))
        # The flank the drone sees turns with the animal's heading.
        side = np.cos(self.yaw[animal])  # (T,): > 0 left flank toward the camera
        faces: dict[str, dict[str, list[Any]]] = {}
        for face in VIEW_FACES:
            cos = {"left": side, "right": -side, "top": np.full(t, 0.7),
                   "front": np.sin(self.yaw[animal]),
                   "back": -np.sin(self.yaw[animal])}[face]
            q = np.clip(cos, 0.0, 1.0) * 0.9
            grade_index = (3 - q * 4).astype(int).clip(0, 3)
            faces[face] = {
                "visible": (cos > 0.1).tolist(), "cos_view": np.round(cos, 6).tolist(),
                "v": np.round(np.clip(cos, 0, 1), 6).tolist(),
                "a": [0.05] * t, "d": [0.5] * t, "r": [0.8] * t,
                "q": np.round(q, 6).tolist(),
                "occlusion_pct": [0.0 if c > 0.1 else None for c in cos],
                "e": np.round(q * 0.9, 6).tolist(),
                "grade": [_GRADES[g] for g in grade_index],
                "occluder": [None] * t}
        best = {f: int(np.argmax(faces[f]["q"])) for f in VIEW_FACES}
        summary = {
            "coverage": [float(np.mean(faces[f]["visible"])) for f in VIEW_FACES],
            "diversity": 0.7, "n_covered": 5, "grade": "A",
            "covered": list(VIEW_FACES), "never_seen": [], "consistently_occluded": [],
            "mean_e_visible": 0.5, "hard_to_photograph": False, "primary_occluder": None,
            "max_q": [max(faces[f]["q"]) for f in VIEW_FACES],
            "mean_e": [float(np.mean(faces[f]["e"])) for f in VIEW_FACES],
            "best_frame": [best[f] for f in VIEW_FACES],
            "worst_frame": [int(np.argmin(faces[f]["q"])) for f in VIEW_FACES]}
        azimuth = (np.degrees(self.yaw[animal]) + 180.0) % 360.0 - 180.0
        views = {"azimuth_deg": np.round(azimuth, 4).tolist(), "elevation_deg": [45.0] * t,
                 "wildbook": [_WILDBOOK[int((a % 360) // 45)] for a in azimuth + 22.5],
                 "dominant_face": ["left" if s > 0 else "right" for s in side],
                 "occlusion_pct": [0.0] * t, "mask_overlap_pct": [0.0] * t}
        exemplars = {f: [{"frame": best[f], "q": faces[f]["q"][best[f]],
                          "e": faces[f]["e"][best[f]]}] for f in VIEW_FACES}
        return ViewpointsScored(video_id=self.video_id, run_id=run, track_id=animal + 1,
                                frames=frames, faces=faces, views=views, summary=summary,
                                exemplars=exemplars, suggestions=[])

    def _edits(self) -> Iterator[AppendBatch]:
        """``size.edits`` edits a person might make, each its own batch at its track's
        version, as the box tool appends them."""
        versions: dict[int, int] = {}
        for i in range(self.size.edits):
            animal = int(self.rng.integers(self.size.animals))
            track, frame = animal + 1, int(self.rng.integers(self.size.frames))
            x, y = self.xy[animal, frame]
            dims = list(_DIMS[self.species[animal]])
            event: DomainEvent = [
                BoxSet(video_id=self.video_id, track_id=track, frame=frame,
                       center=[float(x) + 0.1, float(y), dims[2] / 2], dims=dims,
                       quat=[1.0, 0.0, 0.0, 0.0], source="edited"),
                BoxReviewed(video_id=self.video_id, track_id=track, frame=frame,
                            verdict="accepted"),
                FacesLabelled(video_id=self.video_id, track_id=track, frame=frame,
                              front="+x", top="+z", left="+y"),
                KeyframeSet(video_id=self.video_id, track_id=track, frame=frame,
                            mode="semantic"),
            ][i % 4]
            version = versions.get(track, 0)
            versions[track] = version + 1
            yield AppendBatch(stream_id=track_stream(self.video_id, track),
                              expected_version=version,
                              events=[event.to_new_event(actor="user:archive")])
