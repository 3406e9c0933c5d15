"""Faults: kill -9 in every pipeline stage and mid-edit, a full disk during appends.

After each fault the store must verify, a rerun must finish the work, and the log must
hold exactly what an undisturbed run writes: no acknowledged event lost, none twice,
no batch in part.
"""

from __future__ import annotations

import collections
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from support.reliability import record

from wildlift import service
from wildlift.cli import main
from wildlift.pipeline import run_video
from wildlift.sim import simulate

pytestmark = pytest.mark.slow
SUPPORT = Path(__file__).parents[1] / "support"
WILDLIFT = Path(sys.executable).parent / "wildlift"
FAILPOINTS = ("append.before-commit", "append.after-commit")


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight") / "f"
    simulate(out, "zebra-crossing", 0, frames=8, size=(256, 144))
    return out


def _run_args(store: Path, flight: Path) -> list[str]:
    return ["run", "--store", str(store), str(flight / "video.mp4"), "--telemetry",
            str(flight / "video.SRT"), "--prompt", "zebra", "--video-id", "v"]


def _rerun(store: Path, flight: Path):  # noqa: ANN202 (a RunReport)
    return run_video(store, flight / "video.mp4", prompt=["zebra"],
                     telemetry=flight / "video.SRT", video_id="v")


def _log(store: Path) -> collections.Counter:
    """(stream, event type) -> count: what the log holds, whatever the ids and times."""
    with service.open_for_reading(store) as opened:
        rows = opened.query("SELECT stream_id, event_type, count(*) AS n FROM events "
                            "GROUP BY ALL").to_pylist()
    return collections.Counter({(r["stream_id"], r["event_type"]): r["n"] for r in rows})


def _verified(store: Path) -> None:
    result = CliRunner().invoke(main, ["store", "verify", "--store", str(store)])
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def reference(tmp_path_factory, flight):
    """The log of an undisturbed run."""
    store = tmp_path_factory.mktemp("reference") / "s"
    report = _rerun(store, flight)
    assert all(s.status == "ran" for s in report.stages)
    return _log(store)


def test_kill_9_at_every_commit_of_every_stage(tmp_path, flight, reference):
    env = dict(os.environ)
    survived = collections.Counter()
    for point in FAILPOINTS:
        for nth in range(1, 50):
            store = tmp_path / f"{point}-{nth}"
            env["STORE_FAILPOINTS"] = f"{point}@{nth}"
            killed = subprocess.run([str(WILDLIFT), *_run_args(store, flight)], env=env,
                                    capture_output=True, text=True, timeout=300, check=False)
            if killed.returncode == 0:  # past the run's last commit: every one was tried
                assert _log(store) == reference
                break
            assert killed.returncode == -signal.SIGKILL, killed.stderr[-2000:]
            _verified(store)
            report = _rerun(store, flight)
            resumed = next(s.stage for s in report.stages if s.status == "ran") if any(
                s.status == "ran" for s in report.stages) else "none"
            survived[(point, resumed)] += 1
            _verified(store)
            assert _log(store) == reference, f"{point}@{nth}"
            shutil.rmtree(store)
        else:
            pytest.fail(f"{point}: the run never finished")
    stages = {stage for (_, stage) in survived}
    # every stage was interrupted before its commit (and rerun from there)
    assert {"ingest", "reconstruct", "segment", "track", "fit", "stitch", "viewpoints"} <= stages
    record("faults", "kill -9 at each commit of each pipeline stage, then rerun",
           injected=sum(survived.values()), survived=sum(survived.values()), events_lost=0,
           duplicates=0, by_stage=sorted(f"{p} / rerun from {s}" for p, s in survived))


def test_kill_9_mid_artifact_write_and_at_random_moments(tmp_path, flight, reference):
    store = tmp_path / "s"
    env = dict(os.environ, STORE_FAILPOINTS="atomic-write.before-publish@3")
    killed = subprocess.run([str(WILDLIFT), *_run_args(store, flight)], env=env,
                            capture_output=True, text=True, timeout=300, check=False)
    assert killed.returncode == -signal.SIGKILL
    assert list((store / "artifacts").glob("??/.tmp-*")), "the kill left no temp file"
    _verified(store)  # an unpublished temp file is not damage
    rng = random.Random(20261215)
    kills = 1
    for _ in range(4):  # then kill -9 at random moments, resuming each time
        process = subprocess.Popen([str(WILDLIFT), *_run_args(store, flight)],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(1.0, 6.0))
        if process.poll() is None:
            os.kill(process.pid, signal.SIGKILL)
            kills += 1
        process.wait()
        _verified(store)
    _rerun(store, flight)
    _verified(store)
    assert _log(store) == reference
    record("faults", "kill -9 mid artifact write, then at random moments, then rerun",
           injected=kills, survived=kills, events_lost=0, duplicates=0)


def _edit_and_kill(store: Path, first: int, targets: list[str], wait_s: float) -> set[int]:
    editor = subprocess.Popen([sys.executable, str(SUPPORT / "crash_editor.py"), str(store),
                               "v", str(first), *targets], stdout=subprocess.PIPE, text=True)
    acked: set[int] = set()
    ready = threading.Event()

    def collect() -> None:
        for line in editor.stdout:
            if line.startswith("ready"):
                ready.set()
            elif line.startswith("ack"):
                acked.add(int(line.split()[1]))

    reader = threading.Thread(target=collect)
    reader.start()
    assert ready.wait(60), "the editor did not start"
    time.sleep(wait_s)
    os.kill(editor.pid, signal.SIGKILL)
    editor.wait()
    reader.join()
    return acked


def test_the_edit_server_killed_mid_edit_keeps_every_acknowledged_edit(tmp_path, flight):
    from support.sim import fitted_store

    store = tmp_path / "s"
    fitted_store(flight, store, "v")
    with service.open_for_reading(store) as opened:
        targets = [f"{r['track_id']}:{r['frame']}" for r in opened.query(
            "SELECT track_id, frame FROM boxes ORDER BY track_id, frame LIMIT 6").to_pylist()]
    rng = random.Random(7)
    acked: set[int] = set()
    first = 0
    cycles = 6
    for _ in range(cycles):
        got = _edit_and_kill(store, first, targets, rng.uniform(0.5, 2.5))
        acked |= got
        first = max(acked | {first}) + 1000  # sequence numbers never reused across runs
        _verified(store)
    with service.open_for_reading(store) as opened:
        rows = opened.query("SELECT payload FROM events WHERE event_type = 'BoxSet'"
                            ).to_pylist()
    stored = collections.Counter(int(json.loads(r["payload"])["center"][0]) for r in rows)
    assert acked, "no edit was acknowledged"
    assert acked <= set(stored), f"lost: {sorted(acked - set(stored))[:10]}"
    assert max(stored.values()) == 1, "an edit was stored twice"
    record("faults", "annotation edits (held store) killed mid-edit", injected=cycles,
           survived=cycles, acknowledged=len(acked), lost=len(acked - set(stored)),
           duplicates=sum(n - 1 for n in stored.values()),
           unacknowledged_but_stored=len(set(stored) - acked))


def test_a_full_disk_commits_nothing_in_part(tmp_path):
    store = tmp_path / "s"
    service.init_store(store)
    limit = 6 * 1024 * 1024
    out = subprocess.run([sys.executable, str(SUPPORT / "disk_filler.py"), str(store),
                          str(limit)], capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.splitlines()
    acked = sum(1 for line in lines if line.startswith("ack"))
    refused = next(line for line in lines if line.startswith("refused"))
    head = int(next(line for line in lines if line.startswith("head")).split()[1])
    assert "cannot write" in refused and "nothing was committed" in refused, refused
    assert len(refused) < 400
    assert head == acked > 0
    _verified(store)
    with service.open_store(store) as opened:  # room again: the store carries on
        from wildlift.events import NoteAdded, video_stream

        opened.append(video_stream("v1"), [NoteAdded(video_id="v1", text="after").to_new_event()])
        assert opened.head_position() == head + 1
    _verified(store)
    record("faults", "disk full during appends (file-size limit)", injected=1, survived=1,
           acknowledged=acked, committed=head, half_committed=0,
           error=refused.split(":", 1)[0])


def test_an_edit_queued_for_a_holder_killed_before_it_ingests_is_applied_once_later(
        tmp_path, flight):
    from support.sim import fitted_store

    store = tmp_path / "s"
    fitted_store(flight, store, "v")
    with service.open_for_reading(store) as opened:
        track, frame = opened.query("SELECT track_id, frame FROM boxes ORDER BY 1, 2 LIMIT 1"
                                    ).to_pylist()[0].values()
    # A holder that never takes the inbox: it dies (kill -9) before it can.
    code = (f"from pathlib import Path\nfrom wildlift import service\n"
            f"held = service.open_store(Path({str(store)!r}))\nprint('held', flush=True)\n"
            "import time\ntime.sleep(600)\n")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        assert holder.stdout.readline().strip() == "held"
        result = CliRunner().invoke(main, ["edit", "accept", "--store", str(store), "v",
                                           str(track), str(frame)])
        assert result.exit_code == 0, result.output
        assert f"queued for process {holder.pid}" in result.stdout
        assert "`wildlift store ingest` does" in result.stdout
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    first = CliRunner().invoke(main, ["store", "ingest", "--store", str(store)])
    again = CliRunner().invoke(main, ["store", "ingest", "--store", str(store)])
    assert first.stdout.startswith("ingested 1 segments (1 events)"), first.output
    assert again.stdout.startswith("ingested 0 segments"), again.output
    _verified(store)
    with service.open_for_reading(store) as opened:
        rows = opened.query("SELECT frame, reviewed FROM boxes WHERE track_id = ? AND "
                            "reviewed IS NOT NULL", [track]).to_pylist()
    assert rows == [{"frame": frame, "reviewed": "accepted"}]
    record("faults", "holder killed while a CLI edit waited on its inbox segment",
           injected=1, survived=1, applied=1, duplicates=0)
