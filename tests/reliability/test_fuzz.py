"""Fuzzing every parser of outside input: on anything at all, each one returns or raises a
`WildliftError` (which the CLI prints as one line), never another exception (a traceback).

One test per parser runs an inner Hypothesis function a stated number of times
(`max_examples`), counts what was accepted and what was refused, and records the figures
for RELIABILITY.md. The inputs: random text and bytes, random JSON values, and mutations
(insertions, deletions, bit flips, duplicated and very long lines) of real or valid files.
"""

from __future__ import annotations

import json
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support.reliability import record

from wildlift.batch import read_manifest
from wildlift.errors import WildliftError
from wildlift.io import gsam2, rle
from wildlift.io.telemetry import parse_airdata, parse_srt, read_telemetry
from wildlift.service import read_jsonl

DATA = Path(__file__).parents[1] / "data" / "telemetry"
SRT_SAMPLES = sorted(p for p in DATA.iterdir() if p.suffix.lower() == ".srt")
CSV_SAMPLES = sorted(DATA.glob("airdata_*.csv"))
VIDEO_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")  # the event schemas' video_id pattern

# Generated inputs are large by design and a parse may take a while on a busy machine.
FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                  HealthCheck.data_too_large,
                                                  HealthCheck.large_base_example])


class Tally:
    """What one parser did with its cases; a non-`WildliftError` fails the example."""

    def __init__(self, parser: str) -> None:
        self.parser = parser
        self.cases = self.rejected = self.accepted = 0

    def check(self, call: Callable[[], object], shown: object) -> object:
        """What ``call`` returned; None when it raised a `WildliftError`."""
        self.cases += 1
        try:
            result = call()
        except WildliftError as error:
            assert "\n" not in str(error), f"{self.parser}: a multi-line message: {error}"
            self.rejected += 1
            return None
        except Exception as error:  # the crash this file exists to catch
            raise AssertionError(f"{self.parser} crashed with {type(error).__name__}: "
                                 f"{str(error)[:200]} on input {_show(shown)}") from error
        self.accepted += 1
        return result

    def text_or_file(self, case: tuple[str, str | bytes], parse_text: Callable[[str], object],
                     folder: Path, name: str) -> None:
        """A ("text", str) case through the text parser, a ("bytes", data) one written to
        ``folder / name`` and read back by `read_telemetry`, as a user's file would be."""
        kind, value = case
        if kind == "text":
            self.check(lambda: parse_text(value), value)
        else:
            path = _write(folder, name, value)
            self.check(lambda: read_telemetry(path), value)

    def record(self) -> None:
        # Every case either returned or raised a WildliftError, or the test failed above.
        assert self.cases and self.cases == self.rejected + self.accepted
        record("fuzzing", self.parser, cases=self.cases, rejected=self.rejected,
               accepted=self.accepted, crashes=0)


def _show(value: object, width: int = 300) -> str:
    try:
        text = repr(value)
    except ValueError:  # an int of over 4300 digits
        text = f"<{type(value).__name__}>"
    return text if len(text) <= width else f"{text[:width]}… ({len(text)} chars)"


# --- inputs ------------------------------------------------------------------------------

# Units of the very long lines: plain runs, blanks, and the pieces the parsers' regular
# expressions look for (a long run of them is where backtracking would show).
LONG_UNITS = ["a", "1", " ", "\t", ":", ",", "[", "]", "(", "GPS(", "1,", "a: ", "-->",
              "2020-01-01 ", '"', "é", "\x00", "\ufeff"]


@st.composite
def long_line(draw: st.DrawFn) -> bytes:
    """A line of 10^3 to 2 * 10^5 characters, past csv's 128 KiB field limit at the top."""
    unit = draw(st.sampled_from(LONG_UNITS))
    length = draw(st.sampled_from([1_000, 20_000, 140_000, 200_000]))
    return (unit * (length // len(unit) + 1))[:length].encode("utf-8")


@st.composite
def mutated(draw: st.DrawFn, base: bytes, max_mutations: int = 6) -> bytes:
    """``base`` after 1..max_mutations insertions, deletions, bit flips, duplicated lines
    or inserted very long lines."""
    data = bytearray(base)
    for _ in range(draw(st.integers(1, max_mutations))):
        kind = draw(st.sampled_from(["insert", "delete", "flip", "duplicate", "long"]))
        at = draw(st.integers(0, len(data)))
        if kind == "insert":
            data[at:at] = draw(st.binary(max_size=12) | st.text(
                "0123456789:,.-+[]()<> \n\r\"°Mxe", max_size=12).map(str.encode))
        elif kind == "delete":
            del data[at:at + draw(st.integers(1, 64))]
        elif kind == "flip" and data:
            data[min(at, len(data) - 1)] ^= 1 << draw(st.integers(0, 7))
        elif kind == "duplicate":
            lines = bytes(data).split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            lines[i:i] = [lines[i]] * draw(st.integers(1, 3))
            data = bytearray(b"\n".join(lines))
        elif kind == "long":
            data[at:at] = b"\n" + draw(long_line()) + b"\n"
    return bytes(data)


def json_values(max_leaves: int = 20) -> st.SearchStrategy:
    """Any JSON-ish value: None, bools, ints (big ones too), floats with inf and NaN,
    text, and lists and objects of them."""
    scalars = (st.none() | st.booleans() | st.integers() | st.integers(-2**70, 2**70)
               | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=20))
    return st.recursive(scalars, lambda inner: st.lists(inner, max_size=5)
                        | st.dictionaries(st.text(max_size=10), inner, max_size=5),
                        max_leaves=max_leaves)


def deeply_nested() -> st.SearchStrategy[bytes]:
    """JSON arrays or objects nested past the interpreter's recursion limit."""
    return st.builds(lambda n, obj: (('{"a":' * n + "1" + "}" * n) if obj
                                     else ("[" * n + "]" * n)).encode(),
                     st.sampled_from([10, 1_000, 5_000, 100_000]), st.booleans())


def _write(folder: Path, name: str, data: bytes) -> Path:
    path = folder / name
    path.write_bytes(data)
    return path


# --- 1. DJI SRT ----------------------------------------------------------------------------


def test_srt_parser_never_crashes():
    tally = Tally("DJI SRT parser")
    samples = [p.read_bytes() for p in SRT_SAMPLES]
    assert samples, "no SRT sample in tests/data/telemetry"
    srt_input = st.one_of(
        st.text(max_size=2000).map(lambda t: ("text", t)),
        st.binary(max_size=2000).map(lambda b: ("bytes", b)),
        st.sampled_from(samples).flatmap(mutated).map(lambda b: ("bytes", b)),
        st.sampled_from(samples).flatmap(mutated).map(
            lambda b: ("text", b.decode("utf-8", "replace"))),
    )
    with tempfile.TemporaryDirectory() as folder:

        @settings(max_examples=500, **FUZZ)
        @given(srt_input)
        def fuzz(case: tuple[str, str | bytes]) -> None:
            tally.text_or_file(case, lambda t: parse_srt(t, "fuzz.SRT"), Path(folder),
                               "fuzz.SRT")

        fuzz()
    tally.record()


# --- 2. AirData CSV ------------------------------------------------------------------------


def test_airdata_parser_never_crashes():
    tally = Tally("AirData CSV parser")
    samples = [p.read_bytes() for p in CSV_SAMPLES]
    assert samples, "no AirData sample in tests/data/telemetry"
    header = samples[0].split(b"\n", 1)[0] + b"\n"
    cells = st.sampled_from(["", "0", "1", "-1", "1.5", "nan", "inf", "-1e999", "1e400",
                             "2024-01-01 10:00:00", "2024-13-45", '"', '""', "x", " ",
                             "1" * 5000, "é"])
    rows = st.lists(st.lists(cells, max_size=50).map(",".join), max_size=20).map(
        lambda lines: header + "\n".join(lines).encode())
    airdata_input = st.one_of(
        st.text(max_size=2000).map(lambda t: ("text", t)),
        st.binary(max_size=2000).map(lambda b: ("bytes", header + b)),
        rows.map(lambda b: ("bytes", b)),
        st.sampled_from(samples).flatmap(mutated).map(lambda b: ("bytes", b)),
    )
    with tempfile.TemporaryDirectory() as folder:

        @settings(max_examples=300, **FUZZ)
        @given(airdata_input)
        def fuzz(case: tuple[str, str | bytes]) -> None:
            tally.text_or_file(case, lambda t: parse_airdata(t, "fuzz.csv"), Path(folder),
                               "fuzz.csv")

        fuzz()
    tally.record()


# --- 3. Grounded-SAM-2 results -------------------------------------------------------------


def _valid_results(folder: Path) -> bytes:
    """A results file as the demo writes it, made the way test_gsam2.py makes one."""
    mask = np.zeros((36, 64), dtype=bool)
    mask[10:20, 5:30] = True
    detections = (gsam2.Detection("zebra", (5.0, 10.0, 30.0, 20.0), rle.encode(mask), 0.91),
                  gsam2.Detection("giraffe", (0.0, 0.0, 64.0, 36.0),
                                  rle.encode(np.ones((36, 64), bool)), 0.5))
    path = folder / "valid_results.json"
    gsam2.write_results(path, gsam2.FrameResults("frames/000007.jpg", 64, 36, detections))
    return path.read_bytes()


def _replaced(document: object, steps: list[int], value: object, delete: bool) -> object:
    """``document`` with the node that ``steps`` pick (an index into each level's keys or
    items) replaced by ``value``, or deleted."""
    if not steps or not isinstance(document, dict | list) or not document:
        return value
    keys = list(document) if isinstance(document, dict) else list(range(len(document)))
    key = keys[steps[0] % len(keys)]
    out = dict(document) if isinstance(document, dict) else list(document)
    if delete and len(steps) == 1:
        del out[key]
    else:
        out[key] = _replaced(out[key], steps[1:], value, delete)
    return out


# Where the results file holds numbers, by key path.
NUMBER_FIELDS = [("img_width",), ("img_height",)] + [
    ("annotations", i, *keys) for i in (0, 1) for keys in (
        ("bbox", 0), ("bbox", 1), ("bbox", 2), ("bbox", 3), ("score",),
        ("segmentation", "size", 0), ("segmentation", "size", 1))]


def _at(document: object, keys: tuple, value: object) -> object:
    """A copy of ``document`` with ``value`` at the key path ``keys``."""
    out = json.loads(json.dumps(document))
    node = out
    for key in keys[:-1]:
        node = node[key]
    node[keys[-1]] = value
    return out


def test_gsam2_reader_never_crashes():
    tally = Tally("Grounded-SAM-2 results reader")
    with tempfile.TemporaryDirectory() as folder:
        valid = _valid_results(Path(folder))
        document = json.loads(valid)
        # A field of the valid file swapped for any JSON value (or dropped), or numbers
        # written as JSON cannot hold them (1e999, NaN, a 5000-digit int).
        swapped = st.builds(
            lambda steps, value, delete: json.dumps(
                _replaced(document, steps, value, delete)).encode(),
            st.lists(st.integers(0, 10), min_size=1, max_size=5), json_values(), st.booleans())
        odd_numbers = st.builds(
            lambda keys, number: json.dumps(_at(document, keys, "<n>")).replace(
                '"<n>"', number, 1).encode(),
            st.sampled_from(NUMBER_FIELDS),
            st.sampled_from(["1e999", "-1e999", "NaN", "Infinity", "-Infinity", "1" * 5000,
                             "-0", "1e-999", "0.5", "-3", "true", "null", '"7"', "[]"]))
        gsam2_input = st.one_of(
            json_values(max_leaves=30).map(lambda v: json.dumps(v).encode()),
            swapped,
            odd_numbers,
            mutated(valid),
            deeply_nested(),
            st.binary(max_size=1000),
        )

        @settings(max_examples=300, **FUZZ)
        @given(gsam2_input)
        def fuzz(data: bytes) -> None:
            path = _write(Path(folder), "fuzz_results.json", data)

            def read() -> gsam2.FrameResults:
                results = gsam2.read_results(path)
                for detection in results.detections:  # what a caller does next
                    detection.mask()
                return results

            results = tally.check(read, data)
            if results is not None:  # what is accepted is usable: no NaN or inf slips in
                assert all(np.isfinite([*d.bbox, d.score]).all() for d in results.detections), (
                    f"non-finite bbox or score accepted from {_show(data)}")

        fuzz()
    tally.record()


# --- 4. JSONL events -----------------------------------------------------------------------


def test_jsonl_event_reader_never_crashes():
    tally = Tally("JSONL event reader")
    event_like = st.fixed_dictionaries(
        {"event_type": st.sampled_from(["NoteAdded", "noteAdded", ""]) | json_values(3),
         "schema_version": st.sampled_from([1, 0, -1, True, 2**70]) | json_values(3),
         "payload": st.dictionaries(st.text(max_size=5), json_values(3), max_size=3)
         | json_values(3)},
        optional={"event_id": st.uuids().map(str) | json_values(3),
                  "actor": json_values(3), "correlation_id": json_values(3),
                  "causation_id": json_values(3), "extra": json_values(3)})
    line = st.one_of(
        st.text(max_size=200),
        json_values().map(json.dumps),
        event_like.map(json.dumps),
    )
    jsonl_input = st.one_of(
        st.lists(line, max_size=10).map(lambda lines: "\n".join(lines).encode()),
        st.lists(event_like.map(json.dumps), min_size=1, max_size=5).map(
            lambda lines: "\n".join(lines).encode()),
        st.binary(max_size=1000),
        deeply_nested(),
    )
    with tempfile.TemporaryDirectory() as folder:

        @settings(max_examples=300, **FUZZ)
        @given(jsonl_input)
        def fuzz(data: bytes) -> None:
            path = _write(Path(folder), "events.jsonl", data)
            tally.check(lambda: read_jsonl(path), data)

        fuzz()
    tally.record()


# --- 5. RLE --------------------------------------------------------------------------------


def test_rle_decoder_never_crashes():
    tally = Tally("COCO RLE decoder")
    ints = st.integers() | st.integers(-2**70, 2**70) | st.sampled_from(
        [0, 1, -1, 2**28, 2**28 + 1, 100_000, 2**31, 2**63, 2**64])
    size = st.one_of(
        st.lists(ints, max_size=3),
        st.tuples(ints, ints),
        st.tuples(st.integers(0, 40), st.integers(0, 40)).map(list),  # a plausible size
        json_values(5),
    )
    counts = st.one_of(
        st.text(max_size=50),
        st.text("0123456789:;<=>?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_`abcdefghijklmno",
                max_size=50),  # the compressed alphabet
        st.binary(max_size=50),
        st.lists(ints, max_size=20),
        st.lists(st.integers(0, 400), max_size=20),
        ints,
        json_values(5),
    )
    rle_like = st.fixed_dictionaries({"size": size, "counts": counts},
                                     optional={"extra": json_values(3)})
    # Real masks' codes with their counts damaged, so the decoder is reached, not just
    # the checks in front of it.
    encoded = st.builds(
        lambda h, w, seed: rle.encode(np.random.default_rng(seed).random((h, w)) < 0.5),
        st.integers(0, 30), st.integers(0, 30), st.integers(0, 2**32))
    damaged = st.builds(lambda code, counts: {**code, "counts": counts}, encoded,
                        st.builds(lambda c, at, s: c[:at] + s + c[at + 1:],
                                  encoded.map(lambda c: c["counts"]), st.integers(0, 40),
                                  st.text(max_size=3)))
    # Consistent codes of masks too big to hold (2**40 pixels and up): refused by size, they
    # would otherwise be a MemoryError (or, under overcommit, the machine's memory).
    huge = st.builds(lambda side, cut: {"size": [side, side],
                                         "counts": [side * side - cut, cut]},
                     st.sampled_from([2**20, 2**24, 2**31]), st.integers(0, 10))
    rle_input = st.one_of(rle_like, encoded, damaged, huge, json_values(10),
                          st.dictionaries(st.sampled_from(["size", "counts", "x"]),
                                          json_values(3)))

    @settings(max_examples=300, **FUZZ)
    @given(rle_input)
    def fuzz(value: object) -> None:
        def decode() -> None:
            mask = rle.decode(value)
            assert mask.dtype == np.bool_ and mask.ndim == 2
            rle.area(value)
            rle.bbox_xyxy(value)

        tally.check(decode, value)

    fuzz()
    tally.record()


# --- 6. Batch manifest ---------------------------------------------------------------------


def test_batch_manifest_reader_never_crashes():
    tally = Tally("batch manifest reader")
    header = b"path,prompt,video_id,fps,seed,tile,telemetry,reconstruct,segment\n"
    cells = st.sampled_from(["", "v.mp4", "a/b c.MP4", "/abs/x.mp4", "~/v.mp4",
                             "~nosuchuser/v.mp4", "../../v.mp4", "zebra", "zebra;giraffe",
                             "../../x", "v1", ".hidden", "a:b", "1", "0", "-1", "2.5", "inf",
                             "nan", "1e999", "1" * 5000, "x" * 5000, "synthetic", "cut3r",
                             "precomputed", '"', '"a,b"', "é", "\ufeff"])
    rows = st.lists(st.lists(cells, min_size=1, max_size=11).map(",".join), max_size=8).map(
        lambda lines: header + "\n".join(lines).encode())
    # Rows mostly well formed column by column, so the checks of single values are reached.
    column_values = {
        "path": ["v.mp4", "a/b c.MP4", "/abs/x.mp4", "~/v.mp4", "~nosuchuser/v.mp4",
                 "../../v.mp4", "", "x" * 5000, "é.mp4", "a\x00.mp4"],
        "prompt": ["zebra", "zebra;giraffe", "", " ; "],
        "video_id": ["", "v1", "a.b-c_d", "../../x", ".hidden", "-x", "a:b", "a b", "é",
                     "x" * 300],
        "fps": ["", "2.5", "30", "inf", "-inf", "nan", "1e999", "-1", "0", "x"],
        "seed": ["", "1", "-1", "1" * 5000, "1.5"],
        "tile": ["", "1", "0", "256", "inf"],
        "telemetry": ["", "t.SRT", "~nosuchuser/t.SRT"],
        "reconstruct": ["", "synthetic", "cut3r", "precomputed", "bogus"],
        "segment": ["", "synthetic", "grounded-sam2", "precomputed", "bogus"],
    }
    row = st.tuples(*(st.sampled_from(v) for v in column_values.values())).map(",".join)
    columns = ",".join(column_values).encode() + b"\n"
    good_rows = st.lists(row, min_size=1, max_size=4).map(
        lambda lines: columns + "\n".join(lines).encode())
    manifest_input = st.one_of(
        st.text(max_size=1000).map(str.encode),
        st.binary(max_size=1000),
        st.binary(max_size=200).map(lambda b: header + b),
        rows,
        good_rows,
        good_rows,  # twice: the likeliest to reach the deepest checks
        rows.flatmap(lambda b: mutated(b, max_mutations=3)),
    )
    with tempfile.TemporaryDirectory() as folder:

        @settings(max_examples=300, **FUZZ)
        @given(manifest_input)
        def fuzz(data: bytes) -> None:
            path = _write(Path(folder), "manifest.csv", data)
            rows = tally.check(lambda: read_manifest(path), data)
            for row in rows or ():  # accepted rows hold no inf fps nor a path-like video id
                assert row.fps is None or np.isfinite(row.fps), _show(data)
                assert VIDEO_ID.fullmatch(row.video_id), _show(data)

        fuzz()
    tally.record()
