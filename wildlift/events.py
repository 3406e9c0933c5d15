"""WildLIFT's domain events: frozen, versioned, one JSON Schema per version.

Each class names its ``EVENT_TYPE`` (PascalCase, past tense) and ``SCHEMA_VERSION``;
``schemas/<EVENT_TYPE>/v<SCHEMA_VERSION>.json`` is its contract, checked by the store
on every append. A change of shape adds a version and an upcaster in ``UPCASTERS``.
"""

from __future__ import annotations

import dataclasses
import uuid
from typing import Any, ClassVar, Self

from store import NewEvent, RecordedEvent, uuid7
from wildlift.errors import InputError

EVENT_CLASSES: dict[str, type[DomainEvent]] = {}
"""``{event_type: class}`` of every domain event."""

UPCASTERS: dict[tuple[str, int], Any] = {}
"""``{(event_type, from_version): payload -> payload}``, filled beside the event classes."""


def video_stream(video_id: str) -> str:
    """The stream of a video's ingest and pipeline outputs."""
    return f"video:{video_id}"


def track_stream(video_id: str, track_id: int) -> str:
    """The stream of human edits of one track (two tracks never conflict)."""
    return f"track:{video_id}:{track_id}"


def register(cls: type[DomainEvent]) -> type[DomainEvent]:
    """Class decorator adding an event type to ``EVENT_CLASSES``."""
    if cls.EVENT_TYPE in EVENT_CLASSES:
        raise TypeError(f"event type {cls.EVENT_TYPE} registered twice")
    EVENT_CLASSES[cls.EVENT_TYPE] = cls
    return cls


@dataclasses.dataclass(frozen=True, kw_only=True)
class DomainEvent:
    """Base of domain events; fields are the payload, ``None`` fields are left out."""

    EVENT_TYPE: ClassVar[str]
    SCHEMA_VERSION: ClassVar[int]

    def payload(self) -> dict[str, Any]:
        # Shallow on purpose: asdict deep-copies and is ten times slower on big batches.
        values = ((f.name, getattr(self, f.name)) for f in dataclasses.fields(self))
        return {name: value for name, value in values if value is not None}

    def to_new_event(
        self,
        *,
        actor: str | None = None,
        correlation_id: str | None = None,
        causation_id: str | None = None,
        event_id: uuid.UUID | None = None,
    ) -> NewEvent:
        return NewEvent(
            event_type=self.EVENT_TYPE,
            schema_version=self.SCHEMA_VERSION,
            payload=self.payload(),
            event_id=event_id or uuid7(),
            actor=actor,
            correlation_id=correlation_id,
            causation_id=causation_id,
        )

    @classmethod
    def from_recorded(cls, event: RecordedEvent) -> Self:
        """The domain event of a stored (and upcast) one."""
        if event.event_type != cls.EVENT_TYPE or event.schema_version != cls.SCHEMA_VERSION:
            raise InputError(
                f"{cls.__name__} cannot read {event.event_type} v{event.schema_version}"
            )
        return cls(**event.payload)


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class NoteAdded(DomainEvent):
    """An annotator's note about a video, a track, or one frame of a track."""

    EVENT_TYPE: ClassVar[str] = "NoteAdded"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    """The video the note is about."""
    text: str
    """The note itself."""
    track_id: int | None = None
    """The track, if the note is about one."""
    frame: int | None = None
    """The frame, if the note is about one."""


# --- WildLIFT-RT: ingest, reconstruction, segmentation, lifting and tracking -------------
# Payloads are JSON-ready: lists of numbers for matrices (row-major), lists of dicts for
# per-detection rows. Every pipeline run has a ``run_id`` (also its correlation id); views
# show a video's latest run of each stage.


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class VideoRegistered(DomainEvent):
    """A video was ingested: its identity, its format and the frames sampled from it."""

    EVENT_TYPE: ClassVar[str] = "VideoRegistered"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    path: str
    sha256: str
    fps: float
    n_frames: int
    width: int
    height: int
    duration_s: float
    sample_fps: float
    species_prompt: list[str]
    frames: list[dict[str, Any]]
    """``[{frame, source_frame, t}]``: sampled frame number, index in the file, seconds."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class VideoReplaced(DomainEvent):
    """A person asked for another file under a video id the store had (``--replace``);
    the ``VideoRegistered`` after it in the same batch makes that file the video."""

    EVENT_TYPE: ClassVar[str] = "VideoReplaced"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    previous_path: str
    previous_sha256: str
    path: str
    sha256: str


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class TelemetryMatched(DomainEvent):
    """Flight telemetry was matched to the sampled frames by time."""

    EVENT_TYPE: ClassVar[str] = "TelemetryMatched"
    SCHEMA_VERSION: ClassVar[int] = 2

    video_id: str
    source: str
    sha256: str
    family: str
    n_cues: int
    n_skipped: int
    frames: list[dict[str, Any]]
    """``[{frame, cue_index, timestamp, lat, lon, rel_alt, abs_alt, focal_len, dzoom_ratio,
    gimbal_pitch, gimbal_roll, gimbal_yaw, drone_pitch, drone_roll, drone_yaw}]``, null
    where the cue has no such value or no cue matched; ``timestamp`` is the cue's clock
    (ISO 8601 without a zone: local time as DJI writes it)."""


def _telemetry_v1_v2(payload: dict[str, Any]) -> dict[str, Any]:
    return payload  # v1 did not keep the cues' clock: its frames have no timestamp (null)


UPCASTERS["TelemetryMatched", 1] = _telemetry_v1_v2


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class FrameReconstructed(DomainEvent):
    """One frame of a reconstruction run: camera, intrinsics and the depth artifact."""

    EVENT_TYPE: ClassVar[str] = "FrameReconstructed"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    frame: int
    cam2world: list[float]
    """16 numbers, row-major, OpenCV camera to the reconstruction's world."""
    K: list[float]
    """9 numbers, row-major, at model resolution."""
    model_size: list[int]
    """[width, height] of the model's image."""
    resized: list[int]
    """[width, height] the frame was resized to before the crop."""
    crop: list[int]
    """[x0, y0] of the crop in the resized frame."""
    artifact: dict[str, Any]
    """The npz artifact holding ``depth`` and ``conf`` (H', W') float32."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class ReconstructionRan(DomainEvent):
    """A reconstruction run finished; its frames precede it in the same batch."""

    EVENT_TYPE: ClassVar[str] = "ReconstructionRan"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    backend: str
    settings: dict[str, Any]
    n_frames: int


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class DetectionsRecorded(DomainEvent):
    """The instance masks a segmentation run found in one frame."""

    EVENT_TYPE: ClassVar[str] = "DetectionsRecorded"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    frame: int
    detections: list[dict[str, Any]]
    """``[{det_id, class_name, score, bbox [x1, y1, x2, y2], rle {size, counts}}]``."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class SegmentationRan(DomainEvent):
    """A segmentation run finished; its frames precede it in the same batch."""

    EVENT_TYPE: ClassVar[str] = "SegmentationRan"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    backend: str
    prompt: list[str]
    settings: dict[str, Any]
    n_frames: int
    n_detections: int


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class FrameTracked(DomainEvent):
    """One frame of a tracking run: each detection's lifted cluster and its track."""

    EVENT_TYPE: ClassVar[str] = "FrameTracked"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    seg_run_id: str
    recon_run_id: str
    frame: int
    detections: list[dict[str, Any]]
    """``[{det_id, n_raw, n_points, centroid, extent, dropped, track_id, reidentified}]``;
    centroid/extent are [x, y, z] in reconstruction units or null when dropped."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class TrackingRan(DomainEvent):
    """A lifting and tracking run finished, with the configuration it used."""

    EVENT_TYPE: ClassVar[str] = "TrackingRan"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    seg_run_id: str
    recon_run_id: str
    lift: dict[str, Any]
    tracker: dict[str, Any]
    n_tracks: int
    n_assigned: int
    n_dropped: int


# --- WildLIFT-A: fitted boxes and every human refinement --------------------------------
# Fits go on the video's stream; edits on the track's stream (track:<video>:<track>), each
# appended with the version the editor saw.


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class BoxesFitted(DomainEvent):
    """The automatic oriented boxes of one track, from one fitting run."""

    EVENT_TYPE: ClassVar[str] = "BoxesFitted"
    SCHEMA_VERSION: ClassVar[int] = 3

    video_id: str
    run_id: str
    track_run_id: str
    track_id: int
    up: str
    """"gimbal" (vertical from telemetry) or "none" (unconstrained PCA)."""
    boxes: list[dict[str, Any]]
    """``[{frame, center [3], dims [3], quat [4] wxyz, heading_confidence, n_points,
    confidence?, inliers?, silhouette?}]`` (the last three optional; None where an
    older fit did not measure them)."""


def _fitted_v1_v2(payload: dict[str, Any]) -> dict[str, Any]:
    # v1 fits were per frame: nothing measured their confidence.
    boxes = [{"confidence": None, "inliers": None, **b}
             for b in payload["boxes"]]
    return {**payload, "boxes": boxes}


def _fitted_v2_v3(payload: dict[str, Any]) -> dict[str, Any]:
    # v2 fits did not measure the silhouette's agreement.
    return {**payload, "boxes": [{"silhouette": None, **b} for b in payload["boxes"]]}


UPCASTERS["BoxesFitted", 1] = _fitted_v1_v2
UPCASTERS["BoxesFitted", 2] = _fitted_v2_v3


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class FittingRan(DomainEvent):
    """A fitting run finished; tracks it did not fit are no longer shown."""

    EVENT_TYPE: ClassVar[str] = "FittingRan"
    SCHEMA_VERSION: ClassVar[int] = 3

    video_id: str
    run_id: str
    track_run_id: str
    settings: dict[str, Any]
    n_tracks: int
    n_boxes: int
    scale: dict[str, Any] | None = None
    """``{metres_per_unit, spread, n_frames, per_frame: [{frame, metres_per_unit}]}`` from
    the telemetry's altitude (`wildlift.annotate.scale`); None when it gives none."""


def _fitting_v1_v2(payload: dict[str, Any]) -> dict[str, Any]:
    return {**payload, "scale": None}  # v1 runs measured no scale


def _fitting_v2_v3(payload: dict[str, Any]) -> dict[str, Any]:
    scale = payload.get("scale")  # v2 kept the video's scale, not each frame's
    return {**payload, "scale": scale and {"per_frame": [], **scale}}


UPCASTERS["FittingRan", 1] = _fitting_v1_v2
UPCASTERS["FittingRan", 2] = _fitting_v2_v3


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class BoxSet(DomainEvent):
    """A person (or a tool acting for one) set a track's box at a frame."""

    EVENT_TYPE: ClassVar[str] = "BoxSet"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    track_id: int
    frame: int
    center: list[float]
    dims: list[float]
    quat: list[float]
    """wxyz, box-local to world."""
    source: str
    """edited, copied, snapped, proportions or propagated."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class KeyframeSet(DomainEvent):
    """A frame of a track became a keyframe (full or semantic) or stopped being one."""

    EVENT_TYPE: ClassVar[str] = "KeyframeSet"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    track_id: int
    frame: int
    mode: str
    """full, semantic or none."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class FacesLabelled(DomainEvent):
    """A person said which faces of a frame's box are the front, top and left."""

    EVENT_TYPE: ClassVar[str] = "FacesLabelled"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    track_id: int
    frame: int
    front: str
    top: str
    left: str


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class BoxReviewed(DomainEvent):
    """A person accepted a box as it is, or rejected it (not an animal)."""

    EVENT_TYPE: ClassVar[str] = "BoxReviewed"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    track_id: int
    frame: int
    verdict: str
    """accepted or rejected."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class TrackDimsSet(DomainEvent):
    """A person set one size for the whole track (docs/architecture.md §5): every
    automatic box of the track takes ``dims``; None takes the size back to the fit's."""

    EVENT_TYPE: ClassVar[str] = "TrackDimsSet"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    track_id: int
    frame: int
    """The frame whose box the person resized."""
    dims: list[float] | None = None
    """(length, width, height) along the box's x, y, z; None (left out of the payload):
    the fit's own."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class TracksMerged(DomainEvent):
    """Two tracks are one animal: ``merged_track_id`` joins ``track_id``. A person said so,
    or the stitching pass (``evidence`` then says on what)."""

    EVENT_TYPE: ClassVar[str] = "TracksMerged"
    SCHEMA_VERSION: ClassVar[int] = 4

    video_id: str
    track_id: int
    merged_track_id: int
    prefer: str
    """Whose box joins the merged track at a frame where both tracks have one (``kept`` or
    ``merged``), unless exactly one of the two is rejected: the other box stays on
    ``merged_track_id``, so a merge never drops a box."""
    evidence: dict[str, Any] | None = None
    """The stitching pass's measurements of the link (`wildlift.rt.stitch.Link`); None
    for a person's merge."""


def _merged_v1_v2(payload: dict[str, Any]) -> dict[str, Any]:
    # v1 kept the first track's box where both had one (and lost the other): v2 keeps the
    # same winner and leaves the other box on its own track.
    return {**payload, "prefer": "kept"}


def _merged_v2_v3(payload: dict[str, Any]) -> dict[str, Any]:
    return {**payload, "evidence": None}  # before v3 only people merged


def _merged_v3_v4(payload: dict[str, Any]) -> dict[str, Any]:
    evidence = payload.get("evidence")  # v3's stitching did not look at appearance
    return {**payload, "evidence": evidence and {**evidence, "appearance_change": None}}


UPCASTERS["TracksMerged", 1] = _merged_v1_v2
UPCASTERS["TracksMerged", 2] = _merged_v2_v3
UPCASTERS["TracksMerged", 3] = _merged_v3_v4


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class StitchingRan(DomainEvent):
    """A stitching run over a fitting run's tracks finished; its links are the
    `TracksMerged` events appended with it."""

    EVENT_TYPE: ClassVar[str] = "StitchingRan"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    track_run_id: str
    fit_run_id: str
    settings: dict[str, Any]
    n_tracks: int
    """Tracks it read."""
    n_links: int


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class TrackSplit(DomainEvent):
    """A person said a track is two animals: from ``frame`` on it is ``new_track_id``."""

    EVENT_TYPE: ClassVar[str] = "TrackSplit"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    track_id: int
    frame: int
    new_track_id: int


# --- WildLIFT-V: viewpoint coverage (video stream, one run = one batch) -----------------


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class ViewpointsScored(DomainEvent):
    """One track's per-frame face scores, aggregates, exemplars and suggestions, from one
    viewpoint run (computed from the ``boxes``, ``face_labels`` and ``frames`` views)."""

    EVENT_TYPE: ClassVar[str] = "ViewpointsScored"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    track_id: int
    frames: list[int]
    """The track's scored frames (T), ascending."""
    faces: dict[str, dict[str, list[Any]]]
    """Per view face: ``{visible, cos_view, v, a, d, r, q, occlusion_pct, e, grade,
    occluder}``,
    each a list of T (occlusion_pct and occluder null where not tested / none)."""
    views: dict[str, list[Any]]
    """Per frame: ``{azimuth_deg, elevation_deg, wildbook, dominant_face,
    occlusion_pct, mask_overlap_pct}`` (T each; nulls where undefined)."""
    summary: dict[str, Any]
    """Per track: coverage, diversity, grade and the flags (see the ``coverage`` view)."""
    exemplars: dict[str, list[dict[str, Any]]]
    """Per view face: ``[{frame, q, e}]`` best first."""
    suggestions: list[dict[str, Any]]
    """Camera directions for faces never seen or not covered."""


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class ViewpointsRan(DomainEvent):
    """A viewpoint run finished; the views show this run's scores for the video."""

    EVENT_TYPE: ClassVar[str] = "ViewpointsRan"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    run_id: str
    settings: dict[str, Any]
    as_of_position: int
    """The log position the run read the boxes and face labels at."""
    n_tracks: int
    n_frames: int


# --- Interchange: tracks made elsewhere (video stream) -----------------------------------


@register
@dataclasses.dataclass(frozen=True, kw_only=True)
class TracksImported(DomainEvent):
    """Someone else's tracks of the video (a CVAT for video 1.1 file), matched box by box
    to our detections (`wildlift.interchange.cvat`); our tracks are not changed."""

    EVENT_TYPE: ClassVar[str] = "TracksImported"
    SCHEMA_VERSION: ClassVar[int] = 1

    video_id: str
    import_id: str
    """UUIDv7 of this import."""
    file: str
    """The file's name (no folder)."""
    sha256: str
    format: str
    """``cvat-video-1.1``."""
    convention: str
    """How outside boxes were read: ``cvat`` (absent from there) or ``kabr`` (a track's
    last box is a box)."""
    min_iou: float
    seg_run_id: str
    """The segmentation run whose detections were matched."""
    n_unsampled: int
    """Their boxes on video frames that are not sampled frames (not matched)."""
    n_outside: int
    """Their outside boxes read as absences."""
    tracks: list[dict[str, Any]]
    """``[{cvat_track_id, label, n_boxes, n_unmatched, unmatched_frames}]``: their tracks;
    boxes on sampled frames, those that matched no detection and their sampled frames."""
    matches: list[dict[str, Any]]
    """``[{frame, det_id, cvat_track_id, iou}]``: each detection of ours one of their boxes
    matched (sampled frame)."""
    first_frame: int | None = None
    """The first and last sampled frames with a box of theirs (None: none)."""
    last_frame: int | None = None
