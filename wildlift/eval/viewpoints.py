"""Scoring WildLIFT-V against a simulated flight's truth.

- `true_box_occlusion`: our ray-vs-box occlusion on the *true* boxes next to the
  renderer's measurement on the real bodies (``ground_truth/faces.parquet``): the error of
  standing a box in for an animal.
- `score_against_truth`: each (frame, track, face) row of a store's ``face_visibility``
  matched to its true animal (by mask overlap) and face: our visibility decision and
  occlusion next to the truth's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from wildlift.errors import InputError
from wildlift.eval.boxes import match_detections_to_truth
from wildlift.geometry import OrientedBoxes
from wildlift.session import as_session
from wildlift.viewpoint.occlusion import face_occlusion
from wildlift.viewpoint.visibility import VIEW_FACES


def _faces_truth(gt: Path) -> dict[tuple[int, int, str], dict]:
    t = pq.read_table(gt / "faces.parquet").to_pylist()
    return {(r["frame"], r["track_id"], r["face"]): r for r in t}


@dataclass(frozen=True)
class OcclusionPairs:
    """Matched (ours, truth) pairs (M,): occlusion in percent and effective visibility."""

    ours: np.ndarray
    truth: np.ndarray
    e_ours: np.ndarray
    e_truth: np.ndarray

    def mae(self) -> float:
        return float(np.mean(np.abs(self.ours - self.truth))) if len(self.ours) else np.nan


def true_box_occlusion(flight_dir: Path) -> OcclusionPairs:
    """Ours on the true boxes against the renderer, over the faces of animals in view that
    face the camera and lie wholly in the frame (the renderer tests only those samples)."""
    gt = Path(flight_dir) / "ground_truth"
    if not gt.is_dir():
        raise InputError(f"{flight_dir}: not a simulated flight (no ground_truth/)")
    cams = pq.read_table(gt / "cameras.parquet", columns=["cam2world"]).to_pydict()["cam2world"]
    names = ["frame", "track_id", "in_view", "cx", "cy", "cz", "l", "w", "h",
             "qw", "qx", "qy", "qz"]
    animals = pq.read_table(gt / "animals.parquet", columns=names).to_pydict()
    faces = _faces_truth(gt)
    frames = np.array(animals["frame"])
    values = {k: np.array(animals[k]) for k in names}
    out: dict[str, list[float]] = {"ours": [], "truth": [], "e_ours": [], "e_truth": []}
    for frame in np.unique(frames):
        rows = np.nonzero(frames == frame)[0]
        eye = np.array(cams[frame]).reshape(4, 4)[:3, 3]
        boxes = OrientedBoxes(np.column_stack([values[k][rows] for k in ("cx", "cy", "cz")]),
                              np.column_stack([values[k][rows] for k in ("l", "w", "h")]),
                              np.column_stack([values[k][rows] for k in ("qw", "qx", "qy",
                                                                         "qz")]))
        result = face_occlusion(eye, boxes)
        to_eye = eye - boxes.center
        cos = np.einsum("nfi,ni->nf", boxes.face_normals(),
                        to_eye / np.linalg.norm(to_eye, axis=1)[:, None])
        for k, row in enumerate(rows):
            if not values["in_view"][row]:
                continue
            for f, name in enumerate(VIEW_FACES):
                t = faces[(int(frame), int(values["track_id"][row]), name)]
                if not (t["facing"] and t["in_frame"] == 1.0 and np.isfinite(result.pct[k, f])):
                    continue
                out["ours"].append(float(result.pct[k, f]))
                out["truth"].append(100.0 * t["occluded_by_animals"])
                out["e_ours"].append(float(max(cos[k, f], 0.0) * (1 - result.pct[k, f] / 100)))
                out["e_truth"].append(t["cos_view"] * (1 - t["occluded_by_animals"]))
    return OcclusionPairs(*(np.array(out[k]) for k in ("ours", "truth", "e_ours", "e_truth")))


@dataclass(frozen=True)
class ViewpointScores:
    """Per matched (frame, track, face) row (N,): ``species`` of the true animal, ``face``,
    ``visible`` ours, ``facing`` the truth's (the true box's face turned to the camera),
    ``cos_view`` ours and ``true_cos`` the true box's n . v_hat (to its face centre);
    ``occlusion`` the (ours, truth) pairs where both say visible and the face lies wholly
    in the frame; ``unmatched`` rows whose mask shows no animal."""

    species: np.ndarray
    face: np.ndarray
    visible: np.ndarray
    facing: np.ndarray
    cos_view: np.ndarray
    true_cos: np.ndarray
    occlusion: OcclusionPairs
    unmatched: int
    frame: np.ndarray
    """(N,) the store's frame."""
    track_id: np.ndarray
    """(N,) the store's track: a (frame, track) pair's five faces are one sample of the
    multi-label scores."""


def score_against_truth(store_path: Path, video_id: str, flight_dir: Path) -> ViewpointScores:
    """The latest viewpoint run of ``video_id`` against the flight's truth."""
    gt = Path(flight_dir) / "ground_truth"
    with as_session(store_path).reading() as opened:
        rows = opened.query("""
            SELECT fv.frame, fv.track_id, fv.face, fv.visible, fv.cos_view, fv.occlusion_pct,
                   fv.e, d.rle
            FROM face_visibility fv
            JOIN boxes b USING (video_id, track_id, frame)
            JOIN detections d ON d.video_id = fv.video_id AND d.frame = fv.frame
                 AND d.track_id = b.det_track_id AND d.dropped IS NULL
            WHERE fv.video_id = ? ORDER BY fv.frame, fv.track_id, fv.face""",
                            [video_id]).to_pylist()
        size = opened.query("SELECT height, width FROM videos WHERE video_id = ?",
                            [video_id]).to_pylist()
    if not rows or not size:
        raise InputError(f"video {video_id!r} has no viewpoint run to score")
    faces = _faces_truth(gt)
    species = dict(zip(*pq.read_table(gt / "animals.parquet", columns=["track_id", "species"]
                                      ).to_pydict().values(), strict=True))
    keys = sorted({(r["frame"], r["track_id"]) for r in rows})
    rle = {(r["frame"], r["track_id"]): r["rle"] for r in rows}
    matches = match_detections_to_truth(flight_dir, [
        {"frame": f, "rle": rle[(f, t)], "size": [size[0]["height"], size[0]["width"]]}
        for f, t in keys])
    true_track = {k: m.track_id for k, m in zip(keys, matches, strict=True)}
    kept: dict[str, list] = {k: [] for k in ("species", "face", "visible", "facing", "cos",
                                             "true_cos", "frame", "track")}
    occ: dict[str, list[float]] = {"ours": [], "truth": [], "e_ours": [], "e_truth": []}
    unmatched = 0
    for r in rows:
        animal = true_track[(r["frame"], r["track_id"])]
        if animal is None:
            unmatched += 1
            continue
        t = faces[(r["frame"], animal, r["face"])]
        for key, value in (("species", species[animal]), ("face", r["face"]),
                           ("visible", bool(r["visible"])), ("facing", bool(t["facing"])),
                           ("cos", r["cos_view"]), ("true_cos", t["cos_view"]),
                           ("frame", r["frame"]), ("track", r["track_id"])):
            kept[key].append(value)
        if (r["visible"] and t["facing"] and t["in_frame"] == 1.0
                and r["occlusion_pct"] is not None):
            occ["ours"].append(r["occlusion_pct"])
            occ["truth"].append(100.0 * t["occluded_by_animals"])
            occ["e_ours"].append(r["e"])
            occ["e_truth"].append(max(t["cos_view"], 0.0) * (1 - t["occluded_by_animals"]))
    return ViewpointScores(
        np.array(kept["species"]), np.array(kept["face"]), np.array(kept["visible"]),
        np.array(kept["facing"]), np.array(kept["cos"], dtype=float),
        np.array(kept["true_cos"], dtype=float), OcclusionPairs(*(np.array(occ[k], dtype=float)
                         for k in ("ours", "truth", "e_ours", "e_truth"))), unmatched,
        np.array(kept["frame"], dtype=int), np.array(kept["track"], dtype=int))


THRESHOLD = 0.1
"""The paper's visibility threshold on n . v_hat, for the truth as for us."""


def classification(scores: ViewpointScores, *, threshold: float = THRESHOLD
                   ) -> dict[str, object]:
    """The paper's Figure 2c figures by scikit-learn: ``n`` decisions, ``accuracy``,
    ``subset_accuracy`` and ``mean_iou`` over (frame, track) samples of all five faces,
    ``macro_f1`` over the faces that are ever truly visible, ``f1`` and ``auc`` (ROC AUC
    of our cos_view against the truth) per face (None where undefined), ``auc_all``,
    ``precision`` and ``recall``. Truth is the true box's n . v_hat above ``threshold``."""
    try:
        from sklearn import metrics
    except ImportError:
        raise InputError("viewpoint metrics need scikit-learn: pip install 'wildlift[eval]'"
                         ) from None
    truth = scores.true_cos > threshold
    ours = scores.visible.astype(bool)
    out: dict[str, object] = {"n": int(len(truth))}
    if not len(truth):
        raise InputError("no viewpoint decisions to score")
    out["accuracy"] = float(metrics.accuracy_score(truth, ours))
    out["precision"] = float(metrics.precision_score(truth, ours, zero_division=0))
    out["recall"] = float(metrics.recall_score(truth, ours, zero_division=0))
    out["auc_all"] = (float(metrics.roc_auc_score(truth, scores.cos_view))
                      if 0 < truth.sum() < len(truth) else None)
    samples: dict[tuple[int, int], dict[str, tuple[bool, bool]]] = {}
    for f, k, face, t, o in zip(scores.frame, scores.track_id, scores.face, truth, ours,
                                strict=True):
        samples.setdefault((int(f), int(k)), {})[str(face)] = (bool(t), bool(o))
    complete = [s for s in samples.values() if set(s) == set(VIEW_FACES)]
    f1: dict[str, float | None] = {}
    auc: dict[str, float | None] = {}
    for face in VIEW_FACES:
        rows = scores.face == face
        t, o = truth[rows], ours[rows]
        f1[face] = float(metrics.f1_score(t, o, zero_division=0)) if t.any() else None
        auc[face] = (float(metrics.roc_auc_score(t, scores.cos_view[rows]))
                     if 0 < t.sum() < len(t) else None)
    out["f1"], out["auc"] = f1, auc
    defined = [v for v in f1.values() if v is not None]
    out["macro_f1"] = float(np.mean(defined)) if defined else None
    if complete:
        y_true = np.array([[s[face][0] for face in VIEW_FACES] for s in complete])
        y_pred = np.array([[s[face][1] for face in VIEW_FACES] for s in complete])
        out["samples"] = len(complete)
        out["subset_accuracy"] = float(metrics.accuracy_score(y_true, y_pred))
        out["mean_iou"] = float(metrics.jaccard_score(y_true, y_pred, average="samples",
                                                      zero_division=1))
    else:
        out["samples"], out["subset_accuracy"], out["mean_iou"] = 0, None, None
    return out
