"""2D tracking metrics (MOTA, IDF1, HOTA, ...) computed by TrackEval, not by us.

Tracks are compared as MOTChallenge boxes: each detection's mask box and track id
against each true animal's visible-mask box and identity. TrackEval is installed without
its dependencies (`pip install --no-deps trackeval`), because it asks for the GUI build
of OpenCV that would displace the headless one.
"""

from __future__ import annotations

import contextlib
import io
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from wildlift.errors import InputError

Row = tuple[int, int, float, float, float, float]  # frame (from 0), id, x1, y1, x2, y2


def truth_rows(flight: Path) -> list[Row]:
    """The true visible boxes of a simulated flight (ground_truth/masks.parquet)."""
    t = pq.read_table(Path(flight) / "ground_truth" / "masks.parquet",
                      columns=["frame", "track_id", "x1", "y1", "x2", "y2"]).to_pydict()
    return list(zip(t["frame"], t["track_id"], t["x1"], t["y1"], t["x2"], t["y2"], strict=True))


def _write(path: Path, rows: Sequence[Row], *, truth: bool) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    for frame, ident, x1, y1, x2, y2 in sorted(rows):
        # MOTChallenge: 1-based frames; GT rows are "consider, pedestrian, visible".
        tail = "1,1,1" if truth else "1,-1,-1,-1"
        lines.append(f"{frame + 1},{ident},{x1:.2f},{y1:.2f},{x2 - x1:.2f},{y2 - y1:.2f},{tail}")
    path.write_text("\n".join(lines) + ("\n" if lines else ""))


def evaluate(truth: Mapping[str, Sequence[Row]], predicted: Mapping[str, Sequence[Row]],
             lengths: Mapping[str, int]) -> dict[str, dict[str, float]]:
    """TrackEval's CLEAR, Identity, HOTA and Count for each sequence and for all of them
    ("COMBINED_SEQ", TrackEval's name): ``{sequence: {"MOTA", "IDF1", "HOTA", "IDSW",
    "Frag", "Recall", "Precision", "GT_IDs", "IDs"}}``."""
    try:
        import trackeval
    except ImportError:
        raise InputError("tracking metrics need TrackEval: pip install --no-deps "
                         "trackeval==1.3.0 tabulate") from None
    if set(truth) != set(predicted) or set(truth) != set(lengths):
        raise InputError("truth, predictions and lengths must name the same sequences")
    with tempfile.TemporaryDirectory(prefix="wildlift-trackeval-") as tmp:
        root = Path(tmp)
        for seq in truth:
            _write(root / "gt" / seq / "gt" / "gt.txt", truth[seq], truth=True)
            _write(root / "trackers" / "wildlift" / "data" / f"{seq}.txt", predicted[seq],
                   truth=False)
        config = trackeval.Evaluator.get_default_eval_config()
        config.update(PRINT_RESULTS=False, PRINT_CONFIG=False, TIME_PROGRESS=False,
                      OUTPUT_SUMMARY=False, OUTPUT_DETAILED=False, PLOT_CURVES=False,
                      OUTPUT_EMPTY_CLASSES=False, USE_PARALLEL=False, DISPLAY_LESS_PROGRESS=True)
        dataset_config = trackeval.datasets.MotChallenge2DBox.get_default_dataset_config()
        dataset_config.update(GT_FOLDER=str(root / "gt"), TRACKERS_FOLDER=str(root / "trackers"),
                              OUTPUT_FOLDER=str(root / "out"), TRACKERS_TO_EVAL=["wildlift"],
                              SEQ_INFO=dict(lengths), SKIP_SPLIT_FOL=True, DO_PREPROC=False,
                              PRINT_CONFIG=False)
        quiet = {"PRINT_CONFIG": False}
        # TrackEval prints its progress whatever it is told; keep our stdout clean.
        with contextlib.redirect_stdout(io.StringIO()):
            evaluator = trackeval.Evaluator(config)
            metrics = [trackeval.metrics.HOTA(quiet), trackeval.metrics.CLEAR(quiet),
                       trackeval.metrics.Identity(quiet)]  # the evaluator adds Count
            dataset = trackeval.datasets.MotChallenge2DBox(dataset_config)
            results, _ = evaluator.evaluate([dataset], metrics)
    per_seq = results["MotChallenge2DBox"]["wildlift"]
    out = {}
    for seq, by_class in per_seq.items():
        r = by_class["pedestrian"]
        out[seq] = {
            "MOTA": float(r["CLEAR"]["MOTA"]), "IDF1": float(r["Identity"]["IDF1"]),
            "HOTA": float(np.mean(r["HOTA"]["HOTA"])), "IDSW": float(r["CLEAR"]["IDSW"]),
            "Frag": float(r["CLEAR"]["Frag"]), "Recall": float(r["CLEAR"]["CLR_Re"]),
            "Precision": float(r["CLEAR"]["CLR_Pr"]),
            "GT_IDs": float(r["Count"]["GT_IDs"]), "IDs": float(r["Count"]["IDs"]),
        }
    return out


def false_positive_ids(truth: Sequence[tuple], predicted: Sequence[tuple]) -> int:
    """Predicted identities none of whose boxes is a true one (tracks of detections that
    show no animal): under the detections protocol, boxes are compared exactly."""
    true_boxes = {(r[0], *r[2:6]) for r in truth}
    hits: dict[int, bool] = {}
    for r in predicted:
        hits[r[1]] = hits.get(r[1], False) or (r[0], *r[2:6]) in true_boxes
    return sum(1 for hit in hits.values() if not hit)


def predicted_rows(store: Path, video_id: str) -> list[Row]:
    """The tracked detections of a video in the store: mask box and track id per frame
    (detections without a track are left out, as a tracker would not report them)."""
    from wildlift.session import as_session

    with as_session(store).reading() as opened:
        t = opened.query("SELECT frame, track_id, x1, y1, x2, y2 FROM detections WHERE "
                         "video_id = ? AND track_id IS NOT NULL", [video_id]).to_pydict()
    return list(zip(t["frame"], t["track_id"], t["x1"], t["y1"], t["x2"], t["y2"], strict=True))


def detection_truth_rows(flight: Path, frames: Sequence[int], rles: Sequence[str],
                         size: tuple[int, int], xyxy: np.ndarray) -> list[Row]:
    """Ground truth by the paper's protocol (its truth is the detections, annotated with
    identities): each detection whose mask shows a true animal, with that animal's id and
    the detection's own box. Where two detections show one animal in a frame, the one
    overlapping it most is its truth; the other is a false positive for every tracker.
    ``frames`` (N,), ``rles`` (N,) COCO counts at ``size`` (H, W), ``xyxy`` (N, 4)."""
    from wildlift.eval.boxes import match_detections_to_truth

    matches = match_detections_to_truth(flight, [
        {"frame": f, "rle": r, "size": list(size)} for f, r in zip(frames, rles, strict=True)])
    best: dict[tuple[int, int], tuple[int, int]] = {}  # (frame, animal) -> (overlap, row)
    for i, (f, m) in enumerate(zip(frames, matches, strict=True)):
        if m.track_id is None:
            continue
        key = (int(f), int(m.track_id))
        if key not in best or m.overlap > best[key][0]:
            best[key] = (m.overlap, i)
    return sorted((f, k, *map(float, xyxy[i])) for (f, k), (_, i) in best.items())
