"""The recorder contract, run against the memory and the DuckDB backends alike."""

from __future__ import annotations

import datetime as dt
import tempfile
import threading
import time
import uuid
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.events import counter, message, messages

from store import (
    AppendBatch,
    ConcurrencyError,
    DuckDBRecorder,
    DuplicateEventError,
    MemoryRecorder,
    NewEvent,
    SchemaError,
)
from store.base import prepare_batch


def test_append_assigns_positions_versions_and_envelope(recorder):
    result = recorder.append("chat:a", messages(3), expected_version=0)
    assert (result.first_position, result.last_position, result.stream_version) == (1, 3, 3)
    recorder.append("chat:b", messages(2, "b"))
    events = recorder.read()
    assert [e.global_position for e in events] == [1, 2, 3, 4, 5]
    assert [(e.stream_id, e.stream_version) for e in events] == [
        ("chat:a", 1),
        ("chat:a", 2),
        ("chat:a", 3),
        ("chat:b", 1),
        ("chat:b", 2),
    ]
    first = events[0]
    assert first.payload == {"text": "m0", "seq": 0}
    assert first.actor == "system"
    assert first.recorded_at.utcoffset() == dt.timedelta(0)
    assert recorder.stream_version("chat:a") == 3
    assert recorder.stream_version("chat:none") == 0
    assert recorder.head_position() == 5


def test_actor_correlation_and_causation_are_kept(recorder):
    cause = message("cause")
    recorder.append("chat:a", [cause])
    effect = NewEvent(
        event_type="MessagePosted",
        schema_version=1,
        payload={"text": "x"},
        actor="user:ana",
        correlation_id="run-7",
        causation_id=str(cause.event_id),
    )
    recorder.append("chat:a", [effect])
    stored = recorder.read()[-1]
    assert (stored.actor, stored.correlation_id, stored.causation_id) == (
        "user:ana",
        "run-7",
        str(cause.event_id),
    )
    assert stored.event_id == effect.event_id


def test_same_batch_twice_is_a_noop(recorder):
    batch = messages(4)
    first = recorder.append("chat:a", batch, expected_version=0)
    again = recorder.append("chat:a", batch, expected_version=0)  # a retry after a timeout
    assert again.duplicate and not first.duplicate
    assert (again.first_position, again.last_position, again.stream_version) == (1, 4, 4)
    assert len(recorder.read()) == 4


def test_multiple_idempotent_writes_then_new_event(recorder):
    batch = messages(2)
    for _ in range(3):
        recorder.append("chat:a", batch)
    recorder.append("chat:a", [message("new")], expected_version=2)
    assert [e.payload["text"] for e in recorder.read()] == ["m0", "m1", "new"]


def test_partial_retry_is_refused_and_writes_nothing(recorder):
    stored = messages(2)
    recorder.append("chat:a", stored)
    with pytest.raises(DuplicateEventError, match="whole batch"):
        recorder.append("chat:a", [stored[0], message("fresh")])
    assert recorder.head_position() == 2


def test_reused_event_id_for_other_content_is_refused(recorder):
    event = message("original")
    recorder.append("chat:a", [event])
    forged = NewEvent(
        event_type="MessagePosted",
        schema_version=1,
        payload={"text": "other"},
        event_id=event.event_id,
    )
    with pytest.raises(DuplicateEventError, match="different event"):
        recorder.append("chat:a", [forged])
    with pytest.raises(DuplicateEventError, match="different event"):
        recorder.append("chat:b", [event])  # same event, other stream
    with pytest.raises(DuplicateEventError, match="twice"):
        recorder.append("chat:c", [message("x", seq=1)] * 2)
    assert recorder.head_position() == 1


def test_expected_version_mismatch_raises_and_writes_nothing(recorder):
    recorder.append("chat:a", messages(2), expected_version=0)
    with pytest.raises(ConcurrencyError) as info:
        recorder.append("chat:a", [message()], expected_version=1)
    assert (info.value.expected, info.value.actual) == (1, 2)
    with pytest.raises(ConcurrencyError):
        recorder.append("chat:new", [message()], expected_version=3)
    assert recorder.head_position() == 2
    assert recorder.stream_version("chat:new") == 0
    recorder.append("chat:a", [message()], expected_version=2)
    recorder.append("chat:a", [message()])  # no expectation: any version
    assert recorder.stream_version("chat:a") == 4


def test_empty_batch_still_checks_the_version(recorder):
    assert recorder.append("chat:a", [], expected_version=0).stream_version == 0
    with pytest.raises(ConcurrencyError):
        recorder.append("chat:a", [], expected_version=1)


def test_batches_commit_together_or_not_at_all(recorder):
    good = AppendBatch(stream_id="chat:a", events=messages(3), expected_version=0)
    stale = AppendBatch(stream_id="chat:b", events=messages(1), expected_version=5)
    with pytest.raises(ConcurrencyError):
        recorder.append_batches([good, stale])
    bad_payload = AppendBatch(
        stream_id="chat:b",
        events=[NewEvent(event_type="MessagePosted", schema_version=1, payload={"text": 3})],
    )
    with pytest.raises(SchemaError):
        recorder.append_batches([good, bad_payload])
    assert recorder.head_position() == 0
    results = recorder.append_batches(
        [good, AppendBatch(stream_id="chat:a", events=messages(1, "z"), expected_version=3)]
    )
    assert [r.stream_version for r in results] == [3, 4]


@pytest.mark.parametrize(
    ("event", "message_part"),
    [
        (NewEvent(event_type="MessagePosted", schema_version=1, payload={}), "text"),
        (
            NewEvent(event_type="MessagePosted", schema_version=1, payload={"text": "x", "no": 1}),
            "Additional properties",
        ),
        (
            NewEvent(
                event_type="MessagePosted", schema_version=1, payload={"text": "x", "seq": -1}
            ),
            "minimum",
        ),
        (NewEvent(event_type="Unheard", schema_version=1, payload={}), "unknown event type"),
        (
            NewEvent(event_type="MessagePosted", schema_version=9, payload={"text": "x"}),
            "newer than this program knows",
        ),
        (
            NewEvent(
                event_type="CounterIncremented",
                schema_version=1,
                payload={"counter": "c", "by": float("nan")},
            ),
            "not of type",
        ),
    ],
)
def test_invalid_payloads_raise_schema_error_and_write_nothing(recorder, event, message_part):
    recorder.append("chat:a", [message()])
    with pytest.raises(SchemaError, match=message_part):
        recorder.append("chat:a", [message("ok"), event])
    assert recorder.head_position() == 1


def test_numpy_values_are_stored_as_plain_json(recorder):
    np = pytest.importorskip("numpy")
    recorder.append(
        "chat:a",
        [
            NewEvent(
                event_type="MessagePosted",
                schema_version=1,
                payload={"text": "x", "seq": np.int64(7)},
            )
        ],
    )
    assert recorder.read()[0].payload == {"text": "x", "seq": 7}


def test_old_versions_are_upcast_on_read_and_kept_as_written(recorder):
    recorder.append("count:a", [counter(1, version=1), counter(2, version=2)])
    upcast = recorder.read()
    assert [e.schema_version for e in upcast] == [2, 2]
    assert upcast[0].payload == {"counter": "c", "by": 1, "unit": "count"}
    raw = recorder.read(upcast=False)
    assert [e.schema_version for e in raw] == [1, 2]
    assert raw[0].payload == {"counter": "c", "by": 1}


def test_read_filters_and_time_travel(recorder):
    recorder.append("chat:a", messages(2))
    time.sleep(0.01)
    middle = dt.datetime.now(dt.UTC)
    time.sleep(0.01)
    recorder.append("chat:b", messages(2, "b"))
    recorder.append("count:a", [counter(1)])
    assert [e.global_position for e in recorder.read(until=3)] == [1, 2, 3]
    assert [e.global_position for e in recorder.read(until_time=middle)] == [1, 2]
    assert recorder.position_at(middle) == 2
    assert [e.global_position for e in recorder.read(after=2, limit=2)] == [3, 4]
    assert [e.stream_id for e in recorder.read(stream_id="chat:b")] == ["chat:b"] * 2
    assert [e.event_type for e in recorder.read(event_types=["CounterIncremented"])] == [
        "CounterIncremented"
    ]


def test_concurrent_writers_get_contiguous_positions_in_commit_order(recorder):
    n_threads, n_appends = 8, 25
    errors: list[BaseException] = []

    def write(worker: int) -> None:
        try:
            for i in range(n_appends):
                recorder.append(
                    f"chat:w{worker}", messages(3, f"{worker}-{i}-"), expected_version=3 * i
                )
        except BaseException as error:  # pragma: no cover - reported below
            errors.append(error)

    threads = [threading.Thread(target=write, args=(w,)) for w in range(n_threads)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    events = recorder.read()
    assert [e.global_position for e in events] == list(range(1, n_threads * n_appends * 3 + 1))
    times = [e.recorded_at for e in events]
    assert times == sorted(times)  # positions follow commit order
    for worker in range(n_threads):
        mine = [e for e in events if e.stream_id == f"chat:w{worker}"]
        assert [e.stream_version for e in mine] == list(range(1, n_appends * 3 + 1))
        assert [e.payload["text"] for e in mine] == [
            f"{worker}-{i}-{j}" for i in range(n_appends) for j in range(3)
        ]


def _in_flight(recorder, stream: str) -> tuple[threading.Thread, threading.Event]:
    """Start a one-event append to ``stream`` and hold it inside its transaction (positions
    assigned, not committed) until the returned event is set."""
    paused, release = threading.Event(), threading.Event()

    def pause() -> None:
        recorder._test_pause_before_commit = None
        paused.set()
        assert release.wait(10)

    recorder._test_pause_before_commit = pause
    writer = threading.Thread(target=lambda: recorder.append(stream, messages(1)))
    writer.start()
    assert paused.wait(10)
    return writer, release


def test_in_flight_commit_never_lets_a_reader_skip_a_position(recorder):
    """Marten Bug_4953: an open transaction holding position n while n+1.. commit."""
    recorder.append("chat:a", messages(8))  # positions 1..8
    # The slow append has positions assigned, not yet committed.
    slow, release = _in_flight(recorder, "chat:slow")
    fast_done = threading.Event()
    fast = threading.Thread(
        target=lambda: (recorder.append("chat:fast", messages(3)), fast_done.set())
    )
    fast.start()

    # A catch-up reader polling while the slow commit is in flight.
    mark, seen = 8, []
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline:
        for event in recorder.read(after=mark):
            seen.append(event.global_position)
            mark = event.global_position
        time.sleep(0.01)
    assert seen == []  # nothing past the in-flight position became visible
    assert not fast_done.is_set()  # the later writer waits for the commit order
    release.set()
    slow.join()
    fast.join()
    for event in recorder.read(after=mark):
        seen.append(event.global_position)
    assert seen == [9, 10, 11, 12]
    assert [e.stream_id for e in recorder.read(after=8)] == ["chat:slow"] + ["chat:fast"] * 3


_ops = st.lists(
    st.tuples(
        st.sampled_from(["chat:a", "chat:b", "count:c"]),
        st.integers(min_value=0, max_value=3),  # events in the batch
        st.one_of(st.none(), st.integers(min_value=0, max_value=6)),  # expected version
        st.booleans(),  # retry the previous batch instead
    ),
    max_size=25,
)


@settings(max_examples=40, deadline=None)
@given(ops=_ops)
def test_duckdb_agrees_with_the_memory_reference(registry, ops):
    """Any sequence of appends, retries and stale versions: same outcomes, same log."""
    with tempfile.TemporaryDirectory() as folder:
        duck = DuckDBRecorder(Path(folder) / "events.duckdb", registry)
        try:
            _compare(MemoryRecorder(registry), duck, ops)
        finally:
            duck.close()


def _compare(reference, recorder, ops) -> None:
    previous: tuple[str, list[NewEvent], int | None] | None = None
    for stream, n, expected, retry in ops:
        if retry and previous is not None:
            stream, events, expected = previous
        else:
            events = [message(f"{stream}{uuid.uuid4().hex[:6]}", seq=i) for i in range(n)]
        outcomes = []
        for target in (reference, recorder):
            try:
                r = target.append(stream, events, expected_version=expected)
                outcomes.append(("ok", r.stream_version, r.n_events, r.duplicate))
            except (ConcurrencyError, DuplicateEventError) as error:
                outcomes.append((type(error).__name__,))
        assert outcomes[0] == outcomes[1]
        previous = (stream, events, expected)

    def log(target):
        return [
            (e.global_position, e.stream_id, e.stream_version, e.event_id, e.payload)
            for e in target.read()
        ]

    assert log(recorder) == log(reference)


# --- group commit --------------------------------------------------------------------------


def _grouped(recorder, calls):
    """Hold one commit in flight, queue ``calls`` (functions of the recorder) behind it one
    after another, release: returns each call's outcome (results or the error) and the
    transactions the queued calls took."""
    first, release = _in_flight(recorder, "chat:first")
    outcomes: list = [None] * len(calls)

    def run(i: int) -> None:
        try:
            outcomes[i] = calls[i](recorder)
        except Exception as error:  # noqa: BLE001 - compared below
            outcomes[i] = error

    threads = []
    for i in range(len(calls)):  # queued one by one: arrival order is the list's order
        threads.append(threading.Thread(target=run, args=(i,)))
        threads[-1].start()
        deadline = time.monotonic() + 10
        while recorder.waiting() < i + 1:
            assert time.monotonic() < deadline, "an append did not queue"
            time.sleep(0.002)
    before = list(recorder.commit_counts)
    release.set()
    first.join()
    for t in threads:
        t.join()
    transactions = recorder.commit_counts[0] - before[0] - 1  # less the first one's
    return outcomes, transactions


def test_appends_waiting_for_a_commit_share_the_next_one(recorder):
    calls = [lambda r, i=i: r.append(f"chat:w{i}", messages(2, f"w{i}-")) for i in range(5)]
    outcomes, transactions = _grouped(recorder, calls)
    assert transactions == 1
    # Each caller learns its own positions: contiguous, in arrival order, after the first.
    assert [(o.first_position, o.last_position) for o in outcomes] == [
        (2, 3), (4, 5), (6, 7), (8, 9), (10, 11)]
    assert all(o.stream_version == 2 for o in outcomes)
    events = recorder.read()
    assert [e.global_position for e in events] == list(range(1, 12))
    assert [e.stream_id for e in events] == ["chat:first", *[f"chat:w{i}" for i in range(5)
                                                             for _ in range(2)]]


def test_a_conflicting_append_fails_alone_in_its_group(recorder):
    recorder.append("chat:x", messages(1, "x"))
    calls = [
        lambda r: r.append("chat:a", messages(1, "a"), expected_version=0),
        lambda r: r.append("chat:x", messages(1, "stale"), expected_version=0),  # x is at 1
        lambda r: r.append("chat:b", messages(1, "b")),
    ]
    outcomes, transactions = _grouped(recorder, calls)
    assert transactions == 1
    assert isinstance(outcomes[1], ConcurrencyError)
    assert (outcomes[0].first_position, outcomes[2].first_position) == (3, 4)
    texts = [e.payload["text"] for e in recorder.read()]
    assert texts == ["x0", "m0", "a0", "b0"]  # positions stay contiguous past the refusal


def test_versions_chain_within_a_group_and_a_retry_in_it_is_a_noop(recorder):
    batch = messages(2, "r")
    calls = [
        lambda r: r.append("chat:a", batch, expected_version=0),
        lambda r: r.append("chat:a", messages(1, "next"), expected_version=2),  # after it
        lambda r: r.append("chat:a", batch, expected_version=0),  # the first one, again
    ]
    outcomes, transactions = _grouped(recorder, calls)
    assert transactions == 1
    assert not outcomes[0].duplicate and outcomes[1].stream_version == 3
    assert outcomes[2].duplicate
    assert (outcomes[2].first_position, outcomes[2].last_position) == (
        outcomes[0].first_position, outcomes[0].last_position)
    assert [e.payload["text"] for e in recorder.read(stream_id="chat:a")] == ["r0", "r1", "next0"]


def test_a_batch_whose_commit_fails_fails_alone_in_its_group(recorder):
    def failing(r):
        def hook(con, results):
            raise RuntimeError("bookkeeping failed")

        prepared = [prepare_batch(AppendBatch(stream_id="chat:bad", events=messages(1, "bad")),
                                  r.schemas, r.default_actor)]
        return r.commit(prepared, hook=hook)

    calls = [
        lambda r: r.append("chat:a", messages(1, "a")),
        failing,
        lambda r: r.append("chat:b", messages(1, "b")),
    ]
    outcomes, _ = _grouped(recorder, calls)
    assert isinstance(outcomes[1], RuntimeError)
    assert [e.payload["text"] for e in recorder.read()] == ["m0", "a0", "b0"]
    assert [e.global_position for e in recorder.read()] == [1, 2, 3]


def test_a_commit_inside_the_write_lock_is_committed_alone(recorder):
    """Check-then-commit: no other caller's events come between the check and the commit."""
    other = threading.Thread(target=lambda: recorder.append("chat:other", messages(1, "o")))
    with recorder.write_lock:
        other.start()
        deadline = time.monotonic() + 10
        while recorder.waiting() < 1:
            assert time.monotonic() < deadline
            time.sleep(0.002)
        result = recorder.append("chat:a", messages(1, "a"))
        assert (result.first_position, recorder.head_position()) == (1, 1)
    other.join()
    assert [e.stream_id for e in recorder.read()] == ["chat:a", "chat:other"]


@pytest.mark.parametrize("n", [1, 300])
def test_small_and_large_commits_store_the_same_rows(recorder, n):
    """The DuckDB backend binds a few rows as parameters and inserts many through Arrow."""
    cause = message("cause")
    recorder.append("chat:a", [cause])
    events = [NewEvent(event_type="MessagePosted", schema_version=1, payload={"text": f"{i}"},
                       actor="user:ana@tab-1", correlation_id="run-1",
                       causation_id=str(cause.event_id) if i % 2 else None) for i in range(n)]
    recorder.append_batches([AppendBatch(stream_id="chat:b", events=events[: n // 2]),
                             AppendBatch(stream_id="chat:a", events=events[n // 2:])])
    stored = recorder.read(after=1)
    assert [e.global_position for e in stored] == list(range(2, n + 2))
    assert [e.event_id for e in stored] == [e.event_id for e in events]
    assert [e.payload["text"] for e in stored] == [f"{i}" for i in range(n)]
    assert {e.actor for e in stored} == {"user:ana@tab-1"}
    assert [e.causation_id for e in stored] == [e.causation_id for e in events]
    assert len({e.recorded_at for e in stored}) == 1
    assert recorder.stream_version("chat:a") == 1 + n - n // 2
    assert recorder.stream_version("chat:b") == n // 2
