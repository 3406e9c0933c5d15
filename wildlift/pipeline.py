"""One call from a video to viewpoint coverage: ingest, reconstruct, segment, track, fit,
stitch and viewpoints, each skipped when the store already holds its output for the same inputs
and configuration.

Resumability. Every stage has a fingerprint: the sha256 of the canonical JSON of its
inputs (the video's and telemetry's sha256, the run ids of the upstream stages it reads)
and its configuration (backend name and ``describe()``, prompt, lift and tracker
settings, fit options and depth median, viewpoint settings). The events' schemas have no
place for the fingerprint, so it is not stored: it is recomputed from what each run
already records (its settings, its upstream run ids, its log position) and compared with
the fingerprint of what is asked now. A stage is skipped when its latest run matches;
a stage that runs (forced, changed, or never run) makes every stage after it run.

Where each stage's stored inputs come from:

- ingest: the latest ``VideoRegistered`` of the video (sha256, sample rate) and the
  ``TelemetryMatched`` after it (sha256); the ingest run is their correlation id.
- reconstruct, segment: the latest ``ReconstructionRan`` / ``SegmentationRan``
  (backend, settings, prompt); their ingest run is the latest ingest before them (a new
  ingest clears the video's frames and detections, so a run before it is stale).
- track: the latest ``TrackingRan`` (lift, tracker, seg_run_id, recon_run_id).
- fit: the latest ``FittingRan`` (fit options, lift with depth median, track_run_id).
- stitch: the latest ``StitchingRan`` (settings, fit_run_id); off (``stitch`` None in
  `PipelineSettings`) it is skipped and its earlier links stay.
- viewpoints: the latest ``ViewpointsRan`` (settings); the fit run and the last edit of
  the video's track streams at its ``as_of_position``, so an edit made after it
  (a box moved, faces labelled) makes the viewpoints run again.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import time
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rich.console
import rich.markup
import rich.progress
import rich.table

from store import Store
from wildlift.annotate.service import DEPTH_MEDIAN, fit_settings
from wildlift.annotate.track_fit import FitSettings
from wildlift.errors import InputError
from wildlift.rt.lift import LiftConfig
from wildlift.rt.stitch import StitchConfig
from wildlift.rt.track import TrackerConfig
from wildlift.session import Session, SessionLike, as_session, init_store
from wildlift.viewpoint.service import ViewpointSettings

STAGES = ("ingest", "reconstruct", "segment", "track", "fit", "stitch", "viewpoints")

_RUN_EVENTS = ("VideoRegistered", "TelemetryMatched", "ReconstructionRan", "SegmentationRan",
               "TrackingRan", "FittingRan", "StitchingRan", "ViewpointsRan")


@dataclass(frozen=True)
class StageReport:
    stage: str
    status: str
    """``"ran"`` or ``"skipped"``."""
    seconds: float
    run_id: str | None
    """The new run, or the existing run that made the stage's work unnecessary."""
    detail: str
    """What the run made ("1,066 boxes on 7 tracks"), or why it was skipped."""
    warnings: tuple[str, ...] = ()
    """What the stage accepted but the user should know (one line each)."""


@dataclass(frozen=True)
class RunReport:
    video_id: str
    stages: list[StageReport]

    @property
    def warnings(self) -> list[str]:
        """Every stage's warnings, in order."""
        return [w for s in self.stages for w in s.warnings]

    def stage(self, name: str) -> StageReport:
        """The report of one stage."""
        for report in self.stages:
            if report.stage == name:
                return report
        raise KeyError(name)

    @property
    def ran(self) -> list[str]:
        """The stages that ran, in order."""
        return [s.stage for s in self.stages if s.status == "ran"]

    def table(self) -> rich.table.Table:
        """The stage summary: one row per stage."""
        table = rich.table.Table(title=f"wildlift run: {self.video_id}", title_justify="left")
        table.add_column("stage")
        table.add_column("status")
        table.add_column("seconds", justify="right")
        table.add_column("run")
        table.add_column("detail")
        for s in self.stages:
            status = "[green]ran[/]" if s.status == "ran" else "[dim]skipped[/]"
            table.add_row(s.stage, status, f"{s.seconds:.2f}", s.run_id or "",
                          rich.markup.escape(s.detail))
        return table


@dataclass(frozen=True)
class PipelineSettings:
    """The configuration of the stages after segmentation (part of their fingerprints)."""

    lift: LiftConfig = field(default_factory=LiftConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    fit: FitSettings = field(default_factory=FitSettings)
    depth_median: int = DEPTH_MEDIAN
    stitch: StitchConfig | None = field(default_factory=StitchConfig)
    """None: no stitching pass."""
    viewpoints: ViewpointSettings = field(default_factory=ViewpointSettings)


def fingerprint(value: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of ``value`` (sorted keys, no spaces)."""
    return hashlib.sha256(_canonical(value).encode()).hexdigest()


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str,
                      ensure_ascii=False)


def _plain(value: Any) -> Any:
    """``value`` as it reads back from a stored payload: tuples as lists, paths as str."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    return json.loads(_canonical(value))


@dataclass(frozen=True)
class _Decision:
    run: bool
    reason: str
    """Why it runs ("" for a first run), or the skip detail."""
    existing: str | None = None


class _Log:
    """The run-level events of one video, read once."""

    def __init__(self, store: Store, video_id: str) -> None:
        from wildlift.events import video_stream

        self.store = store
        self.video_id = video_id
        self.events = store.read(stream_id=video_stream(video_id), event_types=_RUN_EVENTS)

    def latest(self, event_type: str, *, before: int | None = None) -> Any:
        for event in reversed(self.events):
            if event.event_type == event_type and (before is None
                                                   or event.global_position < before):
                return event
        return None

    def ingest_run(self, *, before: int | None = None) -> str | None:
        registered = self.latest("VideoRegistered", before=before)
        return None if registered is None else _run_of(registered)

    def last_edit(self, *, until: int | None = None) -> int:
        """Position of the latest event on the video's track streams (human edits)."""
        sql = ("SELECT coalesce(max(global_position), 0) AS p FROM events "
               "WHERE starts_with(stream_id, ?)")
        params: list[Any] = [f"track:{self.video_id}:"]
        if until is not None:
            sql += " AND global_position <= ?"
            params.append(until)
        return int(self.store.query(sql, params).to_pylist()[0]["p"])


def _run_of(event: Any) -> str:
    return event.payload.get("run_id") or event.correlation_id or str(event.event_id)


def _compare(wanted: Mapping[str, Any], stored: Mapping[str, Any] | None,
             stored_run: str | None, same: str) -> _Decision:
    if stored is None:
        return _Decision(True, "")
    if fingerprint(wanted) == fingerprint(stored):
        return _Decision(False, f"{same} as run {stored_run}", stored_run)
    changed = [k for k in wanted if _canonical(wanted[k]) != _canonical(stored.get(k))]
    return _Decision(True, f"{', '.join(changed)} changed since run {stored_run}")


def _backend_config(backend: Any) -> dict[str, Any]:
    return {"backend": backend.name, "backend settings": _plain(backend.describe())}


_PATH_OPTIONS = ("input_dir", "cut3r_src", "checkpoint", "models")


_SELECTED_BY = {
    # stage: [(backend, the option of the stage's factory that only that backend takes)]
    "reconstruct": [("precomputed", "input_dir"), ("cut3r", "checkpoint"), ("cut3r", "cut3r_src")],
    "segment": [("precomputed", "input_dir"), ("grounded-sam2", "models")],
}
_WAYS = {
    "reconstruct": ("its reconstruction", "--reconstruct cut3r --cut3r-src CHECKOUT "
                    "--checkpoint FILE, or --reconstruct precomputed --reconstruct-input "
                    "CUT3R_OUTPUT"),
    "segment": ("its masks", "--segment grounded-sam2 --models DIR, or --segment precomputed "
                "--segment-input GSAM2_OUTPUT"),
}
_RECORDED = {"input": "input_dir", "index": "index", "seed": "seed", "cut3r_src": "cut3r_src",
             "checkpoint": "checkpoint", "models": "models", "tile": "tile"}
"""A backend's recorded settings (its ``describe()``) that are its factory's options."""


def choose_backend(stage: str, options: Mapping[str, Any], video: Path,
                   previous: Mapping[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
    """The backend of ``stage`` (``reconstruct`` or ``segment``) and its options when none
    is named: the one whose input is given (an input folder: precomputed, or the emulator
    when it is a `wildlift sim` flight; model files: the model), else the emulator when the
    video is a simulated flight's (``scene.json`` beside it), else the backend and options
    of the video's ``previous`` run of the stage (an ``rt_runs`` row: ``backend``,
    ``settings`` JSON), so that a rerun needs no options again; else an `InputError` that
    says what to pass."""
    for backend, key in _SELECTED_BY[stage]:
        given = options.get(key)
        if given is not None:
            # An input folder is a CUT3R / Grounded-SAM-2 output, or a simulated flight.
            simulated = key == "input_dir" and (Path(given) / "scene.json").is_file()
            return ("synthetic" if simulated else backend), dict(options)
    if (Path(video).parent / "scene.json").is_file():
        return "synthetic", dict(options)
    if previous is not None:
        recorded = json.loads(previous["settings"] or "{}")
        return previous["backend"], {**options, **{
            _RECORDED[k]: v for k, v in recorded.items() if k in _RECORDED and v is not None}}
    what, ways = _WAYS[stage]
    raise InputError(f"{video} is not a `wildlift sim` flight, so say where {what} come "
                     f"from: {ways}")


def _previous_runs(session: Session, video_id: str | None) -> dict[str, dict[str, Any]]:
    """``{stage: rt_runs row}`` of the video's latest reconstruct and segment runs."""
    if video_id is None or not session.exists():
        return {}
    with session.reading() as opened:
        rows = opened.query("SELECT stage, backend, settings FROM rt_runs WHERE video_id = ? "
                            "AND stage IN ('reconstruct', 'segment') QUALIFY row_number() "
                            "OVER (PARTITION BY stage ORDER BY global_position DESC) = 1",
                            [video_id]).to_pylist()
    return {r["stage"]: r for r in rows}


def _options(options: Mapping[str, Any], backend: str, video: Path) -> dict[str, Any]:
    """Factory keyword arguments with paths made absolute (they are part of the settings
    the run records, so the same folder reached from elsewhere stays the same); the
    simulator's emulators default to the video's own `wildlift sim` folder."""
    resolved = {k: Path(v).resolve() if k in _PATH_OPTIONS and v is not None else v
                for k, v in options.items()}
    if backend == "synthetic" and resolved.get("input_dir") is None:
        resolved["input_dir"] = video.parent
    return resolved


@contextlib.contextmanager
def _held(session: Session) -> Iterator[Session]:
    """``session`` if it is held (a server's), else its store held for the run."""
    if session.held:
        yield session
        return
    with Session.hold(session.path) as held:
        yield held


def _progress(console: rich.console.Console) -> rich.progress.Progress:
    return rich.progress.Progress(
        rich.progress.SpinnerColumn(finished_text="[green]✓[/]"),
        rich.progress.TextColumn("{task.description:<12}"),
        rich.progress.TextColumn("{task.fields[detail]}"),
        rich.progress.TimeElapsedColumn(),
        console=console)


def run_video(store: SessionLike, video: Path, *, prompt: Sequence[str],
              telemetry: Path | None = None, video_id: str | None = None,
              fps: float | None = None, reconstruct: str | None = None,
              reconstruct_options: Mapping[str, Any] = {},  # noqa: B006 - read only
              segment: str | None = None,
              segment_options: Mapping[str, Any] = {},  # noqa: B006 - read only
              force: Collection[str] = (), progress: bool = False,
              console: rich.console.Console | None = None,
              settings: PipelineSettings | None = None,
              partial_telemetry: bool = False) -> RunReport:
    """Run every stage of ``video`` into ``store`` (made when missing; held for the run),
    skipping each stage whose latest run had the same inputs and configuration.

    ``reconstruct`` / ``segment`` name the backends (None: `choose_backend` picks one from
    the input); ``reconstruct_options`` / ``segment_options`` are the keyword arguments of
    `reconstruction_backend` / `segmentation_backend` (``input_dir`` defaults to the
    video's folder for the synthetic backends). ``force`` names stages to run again
    as new runs (every later stage then runs too; a forced ingest may replace another file
    under the video id). ``settings`` configures tracking, fitting and viewpoints (default:
    the commands' defaults). ``partial_telemetry`` accepts a log that covers only part of
    the video (`wildlift.rt.service.ingest`).
    """
    from wildlift.rt.backends import reconstruction_backend, segmentation_backend
    from wildlift.rt.service import choose_video_id

    unknown = sorted(set(force) - set(STAGES))
    if unknown:
        raise InputError(f"unknown stage {', '.join(map(repr, unknown))} to force; the stages "
                         f"are {', '.join(STAGES)}")
    classes = [p.strip() for p in prompt if p.strip()]
    if not classes:
        raise InputError("a prompt is needed: the species to look for (e.g. zebra)")
    video = Path(video).resolve()
    if not video.is_file():
        raise InputError(f"{video}: no such video file")
    if telemetry is not None:
        telemetry = Path(telemetry).resolve()
        if not telemetry.is_file():
            raise InputError(f"{telemetry}: no such telemetry file")
    settings = settings or PipelineSettings()
    given = as_session(store)
    store_path = given.path
    known = given.exists()
    vid = video_id or (choose_video_id(given, video) if known else None)
    previous = _previous_runs(given, vid)
    if reconstruct is None:
        reconstruct, reconstruct_options = choose_backend(
            "reconstruct", reconstruct_options, video, previous.get("reconstruct"))
    if segment is None:
        segment, segment_options = choose_backend("segment", segment_options, video,
                                                  previous.get("segment"))
    recon_backend = reconstruction_backend(
        reconstruct, **_options(reconstruct_options, reconstruct, video))
    seg_backend = segmentation_backend(segment, **_options(segment_options, segment, video))
    if not store_path.exists() or (store_path.is_dir() and not any(store_path.iterdir())):
        init_store(store_path)
    vid = vid or choose_video_id(given, video)

    console = console or rich.console.Console(stderr=True)
    reports: list[StageReport] = []
    with _held(given) as session, (_progress(console) if progress
                                   else contextlib.nullcontext()) as bar:
        plan = _Plan(session, vid, video, telemetry, fps, classes, recon_backend, seg_backend,
                     settings, frozenset(force), partial_telemetry)
        tasks = {s: bar.add_task(s, total=1, start=False, detail="[dim]waiting[/]") for s in STAGES
                 } if bar else {}
        for stage in STAGES:
            if bar:
                bar.start_task(tasks[stage])
                bar.update(tasks[stage], detail="[dim]running[/]")
            report = plan.stage(stage)
            reports.append(report)
            if bar:
                colour = "green" if report.status == "ran" else "dim"
                bar.update(tasks[stage], completed=1,
                           detail=f"[{colour}]{report.status}[/]: "
                                  f"{rich.markup.escape(report.detail)}")
    return RunReport(vid, reports)


class _Plan:
    """The stages of one run, deciding and running in order."""

    def __init__(self, session: Session, video_id: str, video: Path, telemetry: Path | None,
                 fps: float | None, prompt: list[str], recon_backend: Any, seg_backend: Any,
                 settings: PipelineSettings, force: frozenset[str],
                 partial_telemetry: bool) -> None:
        self.session = session
        self.video_id = video_id
        self.video = video
        self.telemetry = telemetry
        self.fps = fps
        self.prompt = prompt
        self.recon_backend = recon_backend
        self.seg_backend = seg_backend
        self.settings = settings
        self.force = force
        self.partial_telemetry = partial_telemetry
        self.current: dict[str, str | None] = {}
        """Each finished stage's run (new or reused): the inputs of the stages after it."""
        self.ran: list[str] = []

    def stage(self, stage: str) -> StageReport:
        started = time.perf_counter()
        with self.session.reading() as store:
            log = _Log(store, self.video_id)
            decision = self._decide(stage, log)
        if not decision.run:
            self.current[stage] = decision.existing
            return StageReport(stage, "skipped", time.perf_counter() - started,
                               decision.existing, decision.reason)
        run_id, detail, warnings = STAGE[stage].run(self, self.session)
        self.current[stage] = run_id
        self.ran.append(stage)
        if decision.reason:
            detail = f"{detail} ({decision.reason})"
        return StageReport(stage, "ran", time.perf_counter() - started, run_id, detail,
                           warnings)

    # -- deciding --------------------------------------------------------------------------

    def _decide(self, stage: str, log: _Log) -> _Decision:
        if stage == "stitch" and self.settings.stitch is None:
            return _Decision(False, "off")
        if stage == "ingest":
            # Decided even when forced: a different file under the same id is refused.
            decision = self.decide_ingest(log)
        elif self.ran:
            # The fingerprint would differ anyway (new upstream runs); say why plainly,
            # unless the stage never ran before.
            first = log.latest(STAGE[stage].finished_by) is None
            decision = _Decision(True, "" if first else f"{self.ran[-1]} ran")
        else:
            decision = STAGE[stage].decide(self, log)
        if stage in self.force:
            return _Decision(True, "forced")
        return decision

    def decide_ingest(self, log: _Log) -> _Decision:
        from wildlift.rt.video import sha256_of

        registered = log.latest("VideoRegistered")
        if registered is None:
            return _Decision(True, "")
        p = registered.payload
        sha = sha256_of(self.video)
        if p["sha256"] != sha and "ingest" not in self.force:
            raise InputError(
                f"video id {self.video_id!r} is {p['path']} (sha256 {p['sha256'][:12]}), not "
                f"{self.video} (sha256 {sha[:12]}); pass another --video-id, or --force "
                "ingest to replace it")
        if not Path(p["path"]).is_file():
            return _Decision(True, f"{p['path']} is gone")
        matched = log.latest("TelemetryMatched")
        if matched is not None and matched.global_position < registered.global_position:
            matched = None
        sample_fps = self.fps if self.fps and self.fps < p["fps"] else p["fps"]
        wanted = {"video sha256": sha, "sample rate": sample_fps,
                  "telemetry": None if self.telemetry is None else sha256_of(self.telemetry)}
        stored = {"video sha256": p["sha256"], "sample rate": p["sample_fps"],
                  "telemetry": None if matched is None else matched.payload["sha256"]}
        return _compare(wanted, stored, _run_of(registered),
                        "same video file, sample rate and telemetry")

    def _decide_backend_stage(self, log: _Log, event_type: str, backend: Any,
                              extra: Mapping[str, Any], same: str) -> _Decision:
        wanted = {"ingest run": self.current["ingest"], **_backend_config(backend), **extra}
        ran = log.latest(event_type)
        if ran is None:
            return _Decision(True, "")
        p = ran.payload
        stored = {"ingest run": log.ingest_run(before=ran.global_position),
                  "backend": p["backend"], "backend settings": p["settings"]}
        if "prompt" in extra:
            stored["prompt"] = p["prompt"]
        return _compare(wanted, stored, _run_of(ran), same)

    def decide_reconstruct(self, log: _Log) -> _Decision:
        return self._decide_backend_stage(log, "ReconstructionRan", self.recon_backend, {},
                                          "same video and backend settings")

    def decide_segment(self, log: _Log) -> _Decision:
        return self._decide_backend_stage(log, "SegmentationRan", self.seg_backend,
                                          {"prompt": self.prompt},
                                          "same video, prompt and backend settings")

    def decide_track(self, log: _Log) -> _Decision:
        wanted = {"reconstruction run": self.current["reconstruct"],
                  "segmentation run": self.current["segment"],
                  "lift settings": _plain(self.settings.lift),
                  "tracker settings": _plain(self.settings.tracker.to_dict())}
        ran = log.latest("TrackingRan")
        if ran is None:
            return _Decision(True, "")
        p = ran.payload
        stored = {"reconstruction run": p["recon_run_id"], "segmentation run": p["seg_run_id"],
                  "lift settings": p["lift"], "tracker settings": p["tracker"]}
        return _compare(wanted, stored, _run_of(ran),
                        "same reconstruction, segmentation and tracker settings")

    def _fit_settings(self) -> dict[str, Any]:
        lift = dataclasses.replace(self.settings.lift, depth_median=self.settings.depth_median)
        return _plain(fit_settings(lift, self.settings.fit))

    def decide_fit(self, log: _Log) -> _Decision:
        wanted = {"tracking run": self.current["track"], "fit settings": self._fit_settings()}
        ran = log.latest("FittingRan")
        if ran is None:
            return _Decision(True, "")
        p = ran.payload
        stored = {"tracking run": p["track_run_id"], "fit settings": p["settings"]}
        return _compare(wanted, stored, _run_of(ran), "same tracks and fit settings")

    def decide_stitch(self, log: _Log) -> _Decision:
        assert self.settings.stitch is not None  # `_decide` skips the stage when off
        wanted = {"fit run": self.current["fit"],
                  "stitch settings": _plain(self.settings.stitch.to_dict())}
        ran = log.latest("StitchingRan")
        if ran is None:
            return _Decision(True, "")
        p = ran.payload
        stored = {"fit run": p["fit_run_id"], "stitch settings": p["settings"]}
        return _compare(wanted, stored, _run_of(ran), "same fit and stitch settings")

    def decide_viewpoints(self, log: _Log) -> _Decision:
        wanted = {"fit run": self.current["fit"], "box edits": log.last_edit(),
                  "viewpoint settings": _plain(self.settings.viewpoints.to_json())}
        ran = log.latest("ViewpointsRan")
        if ran is None:
            return _Decision(True, "")
        p = ran.payload
        as_of = int(p["as_of_position"])
        fitted = log.latest("FittingRan", before=as_of + 1)
        stored = {"fit run": None if fitted is None else _run_of(fitted),
                  "box edits": log.last_edit(until=as_of), "viewpoint settings": p["settings"]}
        return _compare(wanted, stored, _run_of(ran), "same boxes, edits and settings")


# --- the stages ------------------------------------------------------------------------------

StageRun = tuple[str, str, tuple[str, ...]]
"""What a stage's run made: its run id, a line for the report, and its warnings."""


@dataclass(frozen=True)
class Stage:
    """One stage of `run_video`: the event that finishes its run, how it decides whether
    its latest run had the same inputs (`_Decision`), and how it runs on the session."""

    name: str
    finished_by: str
    decide: Callable[[_Plan, _Log], _Decision]
    run: Callable[[_Plan, Session], StageRun]


def _run_ingest(plan: _Plan, session: Session) -> StageRun:
    from wildlift.rt import service as rt

    r = rt.ingest(session, plan.video, telemetry=plan.telemetry, prompt=plan.prompt,
                  # decide_ingest refused another file unless forced, and what follows an
                  # ingest runs again here.
                  fps=plan.fps, video_id=plan.video_id, replace=True,
                  partial_telemetry=plan.partial_telemetry)
    c = r.counts
    detail = f"{c['frames']:,} frames"
    if "matched" in c:
        detail += f", {c['matched']:,} matched to telemetry"
    return r.run_id, detail, r.warnings


def _run_reconstruct(plan: _Plan, session: Session) -> StageRun:
    from wildlift.rt import service as rt

    r = rt.reconstruct(session, plan.video_id, plan.recon_backend)
    return r.run_id, f"{r.counts['frames']:,} frames ({plan.recon_backend.name})", ()


def _run_segment(plan: _Plan, session: Session) -> StageRun:
    from wildlift.rt import service as rt

    r = rt.segment(session, plan.video_id, plan.seg_backend, plan.prompt)
    return r.run_id, (f"{r.counts['detections']:,} detections in "
                      f"{r.counts['frames']:,} frames ({plan.seg_backend.name})"), ()


def _run_track(plan: _Plan, session: Session) -> StageRun:
    from wildlift.rt import service as rt

    r = rt.track_video(session, plan.video_id, lift_config=plan.settings.lift,
                       tracker_config=plan.settings.tracker)
    c = r.counts
    return r.run_id, (f"{c['tracks']:,} tracks, {c['assigned']:,} detections assigned, "
                      f"{c['dropped']:,} dropped"), ()


def _run_fit(plan: _Plan, session: Session) -> StageRun:
    from wildlift.annotate.service import fit_video

    f = fit_video(session, plan.video_id, fit=plan.settings.fit,
                  depth_median=plan.settings.depth_median)
    scale = "" if f.scale is None else f", {f.scale.metres_per_unit:.3g} m per unit"
    return f.run_id, f"{f.n_boxes:,} boxes on {f.n_tracks:,} tracks{scale}", f.warnings


def _run_stitch(plan: _Plan, session: Session) -> StageRun:
    from wildlift.annotate.stitching import stitch_video

    s = stitch_video(session, plan.video_id, plan.settings.stitch)
    return s.run_id, f"{len(s.links):,} links among {s.n_tracks:,} tracks", s.warnings


def _run_viewpoints(plan: _Plan, session: Session) -> StageRun:
    from wildlift.viewpoint.service import compute_viewpoints

    v = compute_viewpoints(session, plan.video_id, plan.settings.viewpoints)
    grades = " ".join(f"{t}:{g}" for t, g in sorted(v.grades.items()))
    return v.run_id, (f"{v.n_tracks:,} tracks over {v.n_frames:,} frames"
                      + (f", grades {grades}" if grades else "")), ()


PIPELINE = (
    Stage("ingest", "VideoRegistered", _Plan.decide_ingest, _run_ingest),
    Stage("reconstruct", "ReconstructionRan", _Plan.decide_reconstruct, _run_reconstruct),
    Stage("segment", "SegmentationRan", _Plan.decide_segment, _run_segment),
    Stage("track", "TrackingRan", _Plan.decide_track, _run_track),
    Stage("fit", "FittingRan", _Plan.decide_fit, _run_fit),
    Stage("stitch", "StitchingRan", _Plan.decide_stitch, _run_stitch),
    Stage("viewpoints", "ViewpointsRan", _Plan.decide_viewpoints, _run_viewpoints),
)
"""The stages of `run_video`, in order."""

STAGE = {stage.name: stage for stage in PIPELINE}
assert tuple(STAGE) == STAGES
