"""``wildlift batch``: many videos from a CSV manifest, in parallel, into one store.

The scheme, and why. A store has one writer (DuckDB); other processes may only write
inbox segments, and a process that writes to the inbox cannot read its own writes until
the writer ingests them. Every stage reads the views the stage before it wrote
(reconstruct and segment read the ingested frames, track reads both, fit reads the
tracks, viewpoints the boxes), so a worker running a video's pipeline against a store held
by the parent would stall or read stale views. Hence:

1. The parent process holds the main store (`wildlift.session.Session.hold`) for the whole
   batch; nothing else writes its database meanwhile (other processes' appends arrive
   through the inbox, which the held store ingests as usual).
2. A video the main store does not know yet (no ``VideoRegistered`` for its video id) goes
   to a worker, which runs `process_video` (that is, `wildlift.pipeline.run_video`, every
   stage, fully) into a fresh store of its own under a scratch folder beside the main
   store. Workers share nothing, so they run truly in parallel.
3. When a worker finishes, the parent imports that video: first the artifact files
   (content-addressed, so copying one that is already there is a no-op; each is
   hash-checked and published atomically), then every event of the worker's store in
   log order, in ONE atomic append (all or nothing, across the video's streams), keeping
   each event's id, type, schema version, payload, actor, correlation and causation id.
   Each stream's expected version is the main store's version of it, so a concurrent
   writer of the same video makes the import fail instead of interleaving. The worker's
   store holds only that video, its positions are 1..n, and the import appends them as
   one contiguous run after the main store's head ``h`` (the store's background ingest is
   paused for the append), so the one payload field that is a log position
   (``ViewpointsRan.as_of_position``) is rewritten from ``p`` to ``h + p``: the view
   and run_video's resume checks then read exactly what they read in the worker.
   ``recorded_at`` is the import's commit time. The scratch store is then deleted.
4. A video the main store already knows runs in the parent, in place, with `run_video`
   and its own resume (each stage skipped when its latest run had the same inputs and
   settings, later stages rerun after a change, box edits honoured). These are serial,
   but they are usually nothing but skips.

What resuming means: rerunning a manifest reruns nothing that is up to date. A video that
was imported (or run by ``wildlift run``) is checked in place and every stage is skipped,
so the log head does not move; a video whose worker run failed was never imported (a
failure imports nothing, even when early stages had succeeded) and runs again from
scratch; a video whose row changed (prompt, backend, seed) reruns from the first stage
that changed, in place. A failing video is reported and does not stop the others; a worker
process that dies outright (segfault, out of memory) breaks the local pool and fails the
rows still pending, which the next rerun picks up.

Engines: ``local`` runs workers in a process pool (spawned, not forked: the parent holds
an open database and a background thread); ``ray`` runs the same `process_video` as Ray
tasks on a local Ray (``ray.init(num_cpus=workers)``), asking for a GPU for rows whose
backend is a model (cut3r, grounded-sam2). Both need the scratch folder to be visible to
the parent, i.e. one machine (or a shared file system).
"""

from __future__ import annotations

import codecs
import csv
import dataclasses
import hashlib
import math
import multiprocessing
import re
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rich.markup
import rich.table

from store import Store
from wildlift.errors import InputError, shown
from wildlift.session import Session, SessionLike, as_session, init_store

ENGINES = ("local", "ray")
RECONSTRUCT_BACKENDS = ("precomputed", "synthetic", "cut3r")
SEGMENT_BACKENDS = ("precomputed", "synthetic", "grounded-sam2")
MODEL_BACKENDS = frozenset({"cut3r", "grounded-sam2"})
"""Backends that run a model, for which a Ray task asks for a GPU."""

REQUIRED_COLUMNS = ("path", "prompt")
OPTIONAL_COLUMNS = ("telemetry", "video_id", "reconstruct", "reconstruct_input", "segment",
                    "segment_input", "seed", "fps", "cut3r_src", "checkpoint", "models", "tile")
_PATH_COLUMNS = ("path", "telemetry", "reconstruct_input", "segment_input", "cut3r_src",
                 "checkpoint", "models")


@dataclass(frozen=True)
class ManifestRow:
    """One video of a manifest, its paths resolved against the manifest's folder."""

    row: int
    """1-based number of the data row (the header is row 0)."""
    path: Path
    prompt: tuple[str, ...]
    video_id: str
    telemetry: Path | None = None
    fps: float | None = None
    reconstruct: str = "synthetic"
    reconstruct_input: Path | None = None
    segment: str = "synthetic"
    segment_input: Path | None = None
    seed: int = 0
    cut3r_src: Path | None = None
    checkpoint: Path | None = None
    models: Path | None = None
    tile: int | None = None

    @property
    def uses_model(self) -> bool:
        """Whether a backend of this row runs a model (and wants a GPU)."""
        return self.reconstruct in MODEL_BACKENDS or self.segment in MODEL_BACKENDS

    def run_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of `run_video` for this row (as ``wildlift run`` passes)."""
        return {
            "prompt": list(self.prompt), "telemetry": self.telemetry, "video_id": self.video_id,
            "fps": self.fps, "reconstruct": self.reconstruct,
            "reconstruct_options": {"input_dir": self.reconstruct_input,
                                    "cut3r_src": self.cut3r_src,
                                    "checkpoint": self.checkpoint, "seed": self.seed},
            "segment": self.segment,
            "segment_options": {"input_dir": self.segment_input, "models": self.models,
                                "tile": self.tile, "seed": self.seed},
        }


@dataclass(frozen=True)
class VideoOutcome:
    """What processing one row did."""

    row: int
    video_id: str
    status: str
    """``"ok"`` or ``"failed"``."""
    error: str = ""
    """The failure in one line ("" when ok)."""
    stages: dict[str, str] = field(default_factory=dict)
    """Each stage that was decided: ``"ran"`` or ``"skipped"``."""
    seconds: float = 0.0
    store: str = ""
    """The store the video ran in (a scratch store for a worker)."""
    imported: int = 0
    """Events imported into the main store (0 for a video run in place)."""

    @property
    def ran(self) -> list[str]:
        return [s for s, status in self.stages.items() if status == "ran"]


@dataclass(frozen=True)
class BatchReport:
    manifest: Path
    store: Path
    rows: list[ManifestRow]
    outcomes: list[VideoOutcome]
    """One per row, in manifest order."""
    seconds: float = 0.0

    @property
    def failed(self) -> list[VideoOutcome]:
        return [o for o in self.outcomes if o.status != "ok"]

    def outcome(self, video_id: str) -> VideoOutcome:
        for o in self.outcomes:
            if o.video_id == video_id:
                return o
        raise KeyError(video_id)

    def table(self) -> rich.table.Table:
        """One line per video: status, what ran, seconds, the error."""
        ok = len(self.outcomes) - len(self.failed)
        table = rich.table.Table(
            title=f"wildlift batch: {ok}/{len(self.outcomes)} ok in {self.seconds:.1f} s",
            title_justify="left")
        for name, justify in (("row", "right"), ("video", "left"), ("status", "left"),
                              ("stages", "left"), ("seconds", "right"), ("error", "left")):
            table.add_column(name, justify=justify)  # type: ignore[arg-type]
        for o in self.outcomes:
            status = "[green]ok[/]" if o.status == "ok" else "[red]failed[/]"
            if not o.stages:
                stages = ""
            elif len(o.ran) == len(o.stages):
                stages = "all ran"
            elif o.ran:
                stages = "ran " + ", ".join(o.ran)
            else:
                stages = "[dim]all skipped[/]"
            table.add_row(str(o.row), rich.markup.escape(o.video_id), status, stages,
                          f"{o.seconds:.1f}", rich.markup.escape(o.error))
        return table


# --- the manifest ------------------------------------------------------------------------


# The event schemas' video_id pattern (schemas/*/v1.json); `fullmatch`, as JSON Schema's
# `$`, does not let a trailing newline through.
_VIDEO_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def _split_prompt(value: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in value.replace(";", ",").split(",") if p.strip())


def read_manifest(manifest: Path) -> list[ManifestRow]:
    """The rows of a manifest; anything malformed is an `InputError` naming the file and
    the row (the line, where the file is not even CSV text)."""
    from wildlift.rt.video import default_video_id

    manifest = Path(manifest)
    try:
        text = _manifest_text(manifest, manifest.read_bytes())
        folder = manifest.resolve().parent
    except OSError as error:
        raise InputError(f"{manifest}: cannot read ({error.strerror or error})") from None
    lines = text.splitlines()
    reader = csv.DictReader(lines)
    try:
        return _manifest_rows(manifest, reader, folder, default_video_id)
    except csv.Error as error:  # e.g. a field over csv's 128 KiB limit
        # The inner reader's count: DictReader's own is only updated after a good row.
        line = min(reader.reader.line_num, len(lines)) or 1
        raise InputError(f"{manifest} line {line}: not CSV ({error})") from None


def _manifest_text(manifest: Path, data: bytes) -> str:
    """The manifest's text: UTF-8 (a BOM is dropped), no NUL byte, else an `InputError`
    naming the line."""
    data = data.removeprefix(codecs.BOM_UTF8)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        line = data.count(b"\n", 0, error.start) + 1
        raise InputError(f"{manifest} line {line}: not UTF-8 text (byte "
                         f"0x{data[error.start]:02x})") from None
    # No file name holds a NUL, and pathlib refuses one with a ValueError.
    if "\0" in text:
        line = text.count("\n", 0, text.index("\0")) + 1
        raise InputError(f"{manifest} line {line}: has a NUL byte")
    return text


def _manifest_rows(manifest: Path, reader: csv.DictReader, folder: Path,
                   default_video_id: Any) -> list[ManifestRow]:
    header = [(h or "").strip() for h in (reader.fieldnames or [])]
    if not any(header):
        raise InputError(f"{manifest}: empty manifest; it needs a header with path and prompt")
    for column in REQUIRED_COLUMNS:
        if column not in header:
            raise InputError(f"{manifest}: no {column!r} column (the header has "
                             f"{', '.join(h for h in header if h) or 'nothing'})")
    unknown = [h for h in header if h and h not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    if unknown:
        raise InputError(f"{manifest}: unknown column {', '.join(map(repr, unknown))}; the "
                         f"columns are {', '.join(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)}")
    reader.fieldnames = header
    rows: list[ManifestRow] = []
    seen: dict[str, int] = {}
    for number, record in enumerate(reader, start=1):
        where = f"{manifest} row {number}"
        if None in record:
            raise InputError(f"{where}: more fields than the header has columns")
        cells = {k: (v or "").strip() for k, v in record.items() if k}
        if not any(cells.values()):
            continue
        row = _row(cells, number, where, folder, default_video_id)
        if row.video_id in seen:
            raise InputError(f"{where}: video id {row.video_id!r} is also row "
                             f"{seen[row.video_id]}'s; give each row its own video_id")
        seen[row.video_id] = number
        rows.append(row)
    if not rows:
        raise InputError(f"{manifest}: no rows")
    return rows


def _row(cells: dict[str, str], number: int, where: str, folder: Path,
         default_video_id: Any) -> ManifestRow:
    def path(column: str) -> Path | None:
        value = cells.get(column)
        if not value:
            return None
        try:
            return (folder / Path(value).expanduser()).resolve()
        # RuntimeError: `~nosuchuser/...` (no such home) or a symlink loop; OSError and
        # ValueError: whatever else the system refuses in a name.
        except (OSError, RuntimeError, ValueError) as error:
            raise InputError(f"{where}: {column} {shown(value)} is not a usable path "
                             f"({error})") from None

    def number_of(column: str, kind: type, minimum: float | None = None) -> Any:
        value = cells.get(column)
        if not value:
            return None
        try:
            parsed = kind(value)
        except ValueError:
            parsed = None
        # float() reads "inf" and "nan"; neither is a frame rate (NaN fails the minimum).
        if isinstance(parsed, float) and not math.isfinite(parsed):
            parsed = None
        if parsed is None or (minimum is not None and not parsed > minimum):
            what = "an integer" if kind is int else "a number"
            bound = "" if minimum is None else f" above {minimum:g}"
            raise InputError(f"{where}: {column} {value!r} is not {what}{bound}")
        return parsed

    video = path("path")
    if video is None:
        raise InputError(f"{where}: no path")
    prompt = _split_prompt(cells.get("prompt", ""))
    if not prompt:
        raise InputError(f"{where}: no prompt (the species to look for, e.g. zebra;giraffe)")
    backends = {}
    for column, choices in (("reconstruct", RECONSTRUCT_BACKENDS),
                            ("segment", SEGMENT_BACKENDS)):
        backend = cells.get(column) or "synthetic"
        if backend not in choices:
            raise InputError(f"{where}: {column} {backend!r} is not one of {', '.join(choices)}")
        if backend == "precomputed" and not cells.get(f"{column}_input"):
            raise InputError(f"{where}: the precomputed {column} backend needs {column}_input")
        backends[column] = backend
    video_id = cells.get("video_id") or default_video_id(video)
    if not _VIDEO_ID.fullmatch(video_id):
        raise InputError(f"{where}: video_id {shown(video_id)} is not letters, digits, '_', "
                         "'.' and '-' starting with a letter or digit")
    seed = number_of("seed", int)
    return ManifestRow(
        row=number, path=video, prompt=prompt, video_id=video_id, telemetry=path("telemetry"),
        fps=number_of("fps", float, 0.0), reconstruct=backends["reconstruct"],
        reconstruct_input=path("reconstruct_input"), segment=backends["segment"],
        segment_input=path("segment_input"), seed=0 if seed is None else seed,
        cut3r_src=path("cut3r_src"), checkpoint=path("checkpoint"), models=path("models"),
        tile=number_of("tile", int, 0))


# --- one video -----------------------------------------------------------------------------


def _one_line(error: BaseException) -> str:
    from wildlift.errors import USER_ERRORS

    text = " ".join(str(error).split())
    if isinstance(error, USER_ERRORS):
        return text or type(error).__name__
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def process_video(row: ManifestRow, store: SessionLike) -> VideoOutcome:
    """Run one row through every stage into ``store`` (`run_video`, with its skipping);
    never raises: a failure is an outcome with a one-line error."""
    from wildlift.pipeline import run_video

    started = time.perf_counter()
    store_path = as_session(store).path
    try:
        report = run_video(store, row.path, **row.run_kwargs())
    except Exception as error:  # noqa: BLE001 - reported per video, the batch goes on
        return VideoOutcome(row.row, row.video_id, "failed", _one_line(error),
                            seconds=time.perf_counter() - started, store=str(store_path))
    return VideoOutcome(row.row, row.video_id, "ok",
                        stages={s.stage: s.status for s in report.stages},
                        seconds=time.perf_counter() - started, store=str(store_path))


# --- importing a worker's store -------------------------------------------------------------


def _copy_artifacts(source: Path, target: Path) -> int:
    """Copy the artifact files missing from ``target``, hash-checked; returns how many."""
    from store import ArtifactStore
    from store.fsutil import atomic_writer

    copied = 0
    destination = ArtifactStore(target / "artifacts")
    for sha, path in ArtifactStore(source / "artifacts"):
        final = destination.path(sha, path.suffix[1:])
        if final.exists():
            continue
        data = path.read_bytes()
        if hashlib.sha256(data).hexdigest() != sha:
            raise InputError(f"artifact {sha} of the worker's store is corrupt")
        try:
            with atomic_writer(final, exclusive=True) as handle:
                handle.write(data)
        except FileExistsError:
            pass
        copied += 1
    return copied


def _imported_events(events: Sequence[Any], base: int) -> list[Any]:
    """The worker's events as one batch per run of one stream, in log order, positions in
    payloads moved by ``base``; expected versions filled in by the caller."""
    from store import NewEvent

    runs: list[tuple[str, list[Any]]] = []
    for event in events:
        payload = dict(event.payload)
        if event.event_type == "ViewpointsRan" and "as_of_position" in payload:
            payload["as_of_position"] = int(payload["as_of_position"]) + base
        new = NewEvent(event_type=event.event_type, schema_version=event.schema_version,
                       payload=payload, event_id=event.event_id, actor=event.actor,
                       correlation_id=event.correlation_id, causation_id=event.causation_id)
        if runs and runs[-1][0] == event.stream_id:
            runs[-1][1].append(new)
        else:
            runs.append((event.stream_id, [new]))
    return runs


def import_store(main: Store, source: Path) -> int:
    """Append every event of the store at ``source`` (one video, fresh) to the held store
    ``main`` in one atomic append, after its artifacts; returns the number of events."""
    from store import AppendBatch, Store
    from wildlift.registry import schema_registry

    with Store.open(source, schema_registry(), read_only=True) as opened:
        events = opened.read(upcast=False)
    if not events:
        return 0
    positions = [e.global_position for e in events]
    if positions != list(range(1, len(events) + 1)):
        raise InputError(f"{source}: not a fresh store of one run (positions "
                         f"{positions[0]}..{positions[-1]} with gaps)")
    _copy_artifacts(source, Path(main.root))
    # The background ingest may not commit between reading the head and appending.
    main.stop_background()
    try:
        base = main.head_position()
        runs = _imported_events(events, base)
        versions = {stream: main.stream_version(stream) for stream, _ in runs}
        batches = []
        for stream, new in runs:
            batches.append(AppendBatch(stream_id=stream, events=new,
                                       expected_version=versions[stream]))
            versions[stream] += len(new)
        results = main.append_batches(batches)
        if results[0].first_position != base + 1:  # pragma: no cover - one writer
            raise InputError(f"{source}: the import did not land right after the head")
    finally:
        main.start_background()
    return len(events)


# --- the batch ------------------------------------------------------------------------------


def _known(main: Store, video_id: str) -> bool:
    from wildlift.events import video_stream

    return bool(main.read(stream_id=video_stream(video_id), event_types=("VideoRegistered",),
                          limit=1))


class _Engine:
    """Runs `process_video` on rows elsewhere; yields the outcomes as they finish."""

    def submit(self, row: ManifestRow, store_path: Path) -> None:
        raise NotImplementedError

    def finished(self) -> Iterator[tuple[ManifestRow, VideoOutcome]]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the workers."""


class _LocalEngine(_Engine):
    def __init__(self, workers: int) -> None:
        self.pool = ProcessPoolExecutor(max_workers=workers,
                                        mp_context=multiprocessing.get_context("spawn"))
        self.futures: dict[Future[VideoOutcome], ManifestRow] = {}

    def submit(self, row: ManifestRow, store_path: Path) -> None:
        self.futures[self.pool.submit(process_video, row, store_path)] = row

    def finished(self) -> Iterator[tuple[ManifestRow, VideoOutcome]]:
        from concurrent.futures import as_completed

        for future in as_completed(list(self.futures)):
            row = self.futures[future]
            try:
                yield row, future.result()
            except BrokenProcessPool:
                yield row, VideoOutcome(row.row, row.video_id, "failed",
                                        "a worker process died (killed, or out of memory)")
            except Exception as error:  # noqa: BLE001 - e.g. an outcome that cannot pickle
                yield row, VideoOutcome(row.row, row.video_id, "failed", _one_line(error))

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class _RayEngine(_Engine):
    def __init__(self, workers: int) -> None:
        try:
            import ray
        except ImportError:
            raise InputError("install the ray extra: pip install -e '.[ray]'") from None
        self.ray = ray
        self.started = not ray.is_initialized()
        if self.started:
            # Loopback as the node's address; Ray 2.61's own gRPC servers still listen on
            # every interface (RELIABILITY.md), so shared networks want the local engine.
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     _node_ip_address="127.0.0.1")
        self.cpu = ray.remote(num_cpus=1)(process_video)
        self.gpu = ray.remote(num_cpus=1, num_gpus=1)(process_video)
        self.refs: dict[Any, ManifestRow] = {}

    def submit(self, row: ManifestRow, store_path: Path) -> None:
        task = self.gpu if row.uses_model else self.cpu
        self.refs[task.remote(row, store_path)] = row

    def finished(self) -> Iterator[tuple[ManifestRow, VideoOutcome]]:
        pending = list(self.refs)
        while pending:
            done, pending = self.ray.wait(pending, num_returns=1)
            row = self.refs[done[0]]
            try:
                yield row, self.ray.get(done[0])
            except Exception as error:  # noqa: BLE001 - a task that died (RayTaskError)
                yield row, VideoOutcome(row.row, row.video_id, "failed", _one_line(error))

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()


def run_batch(manifest: Path, store_path: Path, *, engine: str = "local", workers: int = 2,
              scratch: Path | None = None) -> BatchReport:
    """Run every row of ``manifest`` into the store at ``store_path`` (made when missing),
    videos new to the store in ``workers`` parallel workers, the others in place (see the
    module's docstring); a failing video is reported in its outcome, the others go on.

    ``scratch`` is where the workers' stores go (default: a temporary folder beside the
    store, removed at the end).
    """
    if engine not in ENGINES:
        raise InputError(f"engine {engine!r} is not one of {', '.join(ENGINES)}")
    if workers < 1:
        raise InputError(f"--workers {workers}: at least 1")
    started = time.perf_counter()
    rows = read_manifest(manifest)
    store_path = Path(store_path)
    if not store_path.exists() or (store_path.is_dir() and not any(store_path.iterdir())):
        init_store(store_path)
    outcomes: dict[int, VideoOutcome] = {}
    with Session.hold(store_path) as main:
        with main.reading() as store:
            fresh = [row for row in rows if not _known(store, row.video_id)]
        in_place = [row for row in rows if row not in fresh]
        runner: _Engine | None = None
        if fresh:
            runner = _RayEngine(workers) if engine == "ray" else _LocalEngine(workers)
        if scratch is not None:
            Path(scratch).mkdir(parents=True, exist_ok=True)
        folder = Path(tempfile.mkdtemp(prefix=f".{store_path.resolve().name}-batch-",
                                       dir=scratch or store_path.resolve().parent))
        try:
            for row in fresh:
                assert runner is not None
                runner.submit(row, folder / f"row-{row.row}")
            for row in in_place:
                outcomes[row.row] = process_video(row, main)
            if runner is not None:
                for row, outcome in runner.finished():
                    outcomes[row.row] = _imported(main, outcome)
        finally:
            if runner is not None:
                runner.close()
            shutil.rmtree(folder, ignore_errors=True)
        main.ingest_inbox()
    return BatchReport(Path(manifest), store_path, rows, [outcomes[r.row] for r in rows],
                       time.perf_counter() - started)


def _imported(main: Session, outcome: VideoOutcome) -> VideoOutcome:
    """The worker's outcome after importing its store into ``main`` (failed if that did)."""
    if outcome.status != "ok":
        return outcome
    started = time.perf_counter()
    try:
        with main.writing() as store:
            n = import_store(store, Path(outcome.store))
    except Exception as error:  # noqa: BLE001 - reported per video, the batch goes on
        return dataclasses.replace(outcome, status="failed",
                                   error=f"import into the store failed: {_one_line(error)}",
                                   seconds=outcome.seconds + time.perf_counter() - started)
    return dataclasses.replace(outcome, imported=n,
                               seconds=outcome.seconds + time.perf_counter() - started)
