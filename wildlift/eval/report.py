"""One video scored against a simulated flight's truth, and many summarised together.

`measure_video` gathers the raw material, JSON-able, from a store and the flight (no
figure is computed there, so flights can be measured in separate processes and pooled);
`summarise` turns any number of them into the paper's Figure 2 figures, per species and
for all, each by a trusted implementation: TrackEval for tracking (sequences combined the
way TrackEval combines them), scikit-learn for the viewpoint classification, our exact
3D IoU (tested against closed forms and Monte Carlo) for the boxes.

Tracking is scored by two protocols:

- ``detections`` (the paper's): the truth is every detection that shows an animal,
  labelled with its identity, so every method is judged on identities alone and recall
  1.0 means every detection was tracked;
- ``visible``: the truth is every animal's visible box, so segmentation misses and
  merges count too (IoU >= 0.5 between mask boxes).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from wildlift.errors import InputError
from wildlift.eval import baselines as bl
from wildlift.eval.effort import ACCEPT_IOU, ACCEPT_YAW_DEG, acceptable
from wildlift.reads import detection_identities
from wildlift.rt.track import SCALE_MODES, TrackerConfig

PROTOCOLS = ("detections", "visible")
OURS = "wildlift"
NN3D = "nn-3d"
ALL = "all"


UNSTITCHED = f"{OURS}:tracker"
"""Ours before the stitching pass: the tracker's own identities."""


def method_names(with_baselines: bool) -> list[str]:
    """The methods in table order: ours (as people see the identities: after the
    stitching), the tracker alone (as run, then with the other gating mode), the 3D
    ablation, each 2D baseline twice."""
    if not with_baselines:
        return [OURS, UNSTITCHED]
    return [OURS, UNSTITCHED, *(f"{OURS}:{mode}" for mode in SCALE_MODES), NN3D] + [
        f"{n}:{s}" for n in bl.TRACKERS_2D for s in bl.SETTINGS]


def _flight_truth(flight_dir: Path) -> tuple[Path, dict[int, str]]:
    gt = Path(flight_dir) / "ground_truth"
    if not gt.is_dir():
        raise InputError(f"{flight_dir}: not a simulated flight (no ground_truth/)")
    t = pq.read_table(gt / "animals.parquet", columns=["track_id", "species"]).to_pydict()
    return gt, {int(k): str(s) for k, s in zip(t["track_id"], t["species"], strict=True)}


def _query(store_path: Path, sql: str, params: Sequence[Any]) -> list[dict[str, Any]]:
    from wildlift.session import as_session

    with as_session(store_path).reading() as opened:
        return opened.query(sql, list(params)).to_pylist()


def _check_frames(store_path: Path, video_id: str) -> int:
    rows = _query(store_path, "SELECT count(*) AS n, count(*) FILTER (WHERE frame <> "
                  "source_frame) AS moved FROM frames WHERE video_id = ?", [video_id])[0]
    if not rows["n"]:
        raise InputError(f"video {video_id!r} is not in the store")
    if rows["moved"]:
        raise InputError(f"video {video_id!r} was sampled (frame != source frame); "
                         "evaluate a video ingested with every frame")
    return int(rows["n"])


class _Frames:
    """Frame f of a video as BGR, asked for in order (as a tracker does, once per frame):
    one frame in memory at a time, never the whole video."""

    def __init__(self, store_path: Path, video_id: str) -> None:
        from wildlift.reads import video as load_video
        from wildlift.rt.video import read_frames

        record = load_video(store_path, video_id)
        self._frames = iter(read_frames(record.path, record.frames))

    def __call__(self, frame: int) -> np.ndarray:
        import cv2

        got = next(self._frames, None)
        if got is None or got.frame != frame:
            raise InputError(f"frame {frame} asked for out of order")
        return cv2.cvtColor(got.rgb, cv2.COLOR_RGB2BGR)


def _tracker_config(store_path: Path, video_id: str) -> TrackerConfig:
    from wildlift.reads import latest_run

    run = latest_run(store_path, video_id, "track")
    if run is None:
        raise InputError(f"video {video_id!r} has no tracks; run `wildlift track` first")
    return TrackerConfig(**run.settings["tracker"])


def _bridged(store_path: Path, video_id: str, config: TrackerConfig) -> int:
    """The most frames our identities may bridge: the latest stitching run's ``max_gap``,
    else the tracker's ``k_miss + k_dormant`` (what the baselines are matched to)."""
    rows = _query(store_path, "SELECT payload FROM events WHERE event_type = 'StitchingRan' "
                  "AND payload ->> 'video_id' = ? ORDER BY global_position DESC LIMIT 1",
                  [video_id])
    tracker = config.k_miss + config.k_dormant
    if not rows:
        return tracker
    return max(tracker, int(json.loads(rows[0]["payload"])["settings"]["max_gap"]))


def measure_video(store_path: Path, video_id: str, flight_dir: Path, *, name: str | None = None,
                  baselines: bool = True, annotator: bool = False) -> dict[str, Any]:
    """The raw material for `summarise` (see the module). ``annotator`` runs the
    simulated annotator (`wildlift.eval.effort`) on a scratch copy of the store, so the
    store itself is only read."""
    from wildlift.eval.tracking import detection_truth_rows, truth_rows

    store_path, flight_dir = Path(store_path), Path(flight_dir)
    _, species_of = _flight_truth(flight_dir)
    n_frames = _check_frames(store_path, video_id)
    detections = bl.load_detections(store_path, video_id)
    size = _query(store_path, "SELECT height, width FROM videos WHERE video_id = ?",
                  [video_id])[0]
    rles = [r["rle"] for r in _query(store_path, "SELECT rle FROM detections WHERE "
                                     "video_id = ? ORDER BY frame, det_id", [video_id])]
    raw: dict[str, Any] = {
        "name": name or video_id, "frames": n_frames,
        "species": {str(k): v for k, v in species_of.items()},
        "truth": {"detections": detection_truth_rows(flight_dir, detections.frame, rles,
                                                     (size["height"], size["width"]),
                                                     detections.xyxy),
                  "visible": [r for r in truth_rows(flight_dir) if r[0] < n_frames]},
        "predicted": {}, "notes": []}
    config = _tracker_config(store_path, video_id)
    identities = detection_identities(store_path, video_id)
    ids = {OURS: np.array([-1 if t < 0 else identities.get((int(f), int(d)), t) for f, d, t
                           in zip(detections.frame, detections.det_id, detections.track_id,
                                  strict=True)], dtype=int),
           UNSTITCHED: detections.track_id}
    lifetime = _bridged(store_path, video_id, config)
    if baselines:
        if config.scale_mode != "absolute":
            raw["notes"].append("the 3D ablation gates at delta_max reconstruction units "
                                "(the tracker ran with normalised gates)")
        other = next(m for m in SCALE_MODES if m != config.scale_mode)
        ids[f"{OURS}:{other}"] = _retracked(store_path, video_id,
                                            dataclasses.replace(config, scale_mode=other))
        ids[NN3D] = bl.nearest_neighbour_3d(detections, gate=config.delta_max,
                                            lifetime=lifetime)
        for tracker in bl.TRACKERS_2D:
            for setting in bl.SETTINGS:
                kwargs = bl.settings_for(tracker, setting, fps=detections.fps, config=config,
                                         lifetime=lifetime)
                images = _Frames(store_path, video_id) if tracker == "botsort" else None
                ids[f"{tracker}:{setting}"] = bl.run_2d(detections, tracker, kwargs,
                                                        images=images)
    for method, method_ids in ids.items():
        keep = np.nonzero(method_ids >= 0)[0]
        raw["predicted"][method] = [
            [int(detections.frame[i]), int(method_ids[i]), *map(float, detections.xyxy[i]),
             str(detections.label[i])] for i in keep]

    from wildlift.eval.boxes import store_reconstruction_truth

    truth, why = store_reconstruction_truth(store_path, video_id, flight_dir)
    fitted = _query(store_path, "SELECT count(*) AS n FROM boxes WHERE video_id = ?",
                    [video_id])[0]["n"]
    if truth is None:
        raw["notes"].append(f"boxes not scored: {why}")
    elif not fitted:
        raw["notes"].append("boxes not scored: the video has no boxes (run `wildlift fit`)")
    else:
        raw["boxes"] = _box_material(store_path, video_id, flight_dir, truth, species_of)
    visibility = _query(store_path, "SELECT count(*) AS n FROM face_visibility WHERE "
                        "video_id = ?", [video_id])[0]["n"]
    if visibility:
        raw["viewpoints"] = _viewpoint_material(store_path, video_id, flight_dir)
    else:
        raw["notes"].append("viewpoints not scored: no viewpoint run (run `wildlift "
                            "viewpoints`)")
    if annotator and truth is not None and fitted:
        raw["effort"] = _effort(store_path, video_id, flight_dir, truth, species_of)
    elif annotator:
        raw["notes"].append("annotator not simulated: the boxes are not scored")
    return raw


def _retracked(store_path: Path, video_id: str, config: TrackerConfig) -> np.ndarray:
    """Our tracker's ids (per detection, in `load_detections` order) with ``config``,
    tracked on a scratch copy of the store."""
    from wildlift.reads import latest_run
    from wildlift.rt.lift import LiftConfig
    from wildlift.rt.service import track_video

    run = latest_run(store_path, video_id, "track")
    assert run is not None  # _tracker_config refused a video without tracks

    with tempfile.TemporaryDirectory(prefix="wildlift-retrack-") as tmp:
        copy = scratch_copy(store_path, Path(tmp))
        track_video(copy, video_id, tracker_config=config,
                    lift_config=LiftConfig(**run.settings["lift"]))
        return bl.load_detections(copy, video_id).track_id


def _box_material(store_path: Path, video_id: str, flight_dir: Path, truth: Any,
                  species_of: Mapping[int, str]) -> dict[str, list]:
    from wildlift.eval.boxes import score_video

    scores = score_video(store_path, video_id, flight_dir, truth=truth)
    out = {"species": [species_of[int(k)] for k in scores.true_track_id],
           "iou": scores.iou.tolist(), "yaw_deg": scores.yaw_deg.tolist(),
           "dot_raw": scores.dot_raw.tolist(), "dot_fitted": scores.dot_fitted.tolist(),
           "unmatched": scores.unmatched}
    if scores.iou_recon is not None:
        out["iou_recon"] = scores.iou_recon.tolist()
        out["yaw_recon_deg"] = scores.yaw_recon_deg.tolist()
    return out


def _viewpoint_material(store_path: Path, video_id: str, flight_dir: Path
                        ) -> dict[str, Any]:
    from wildlift.eval.viewpoints import score_against_truth, true_box_occlusion

    s = score_against_truth(store_path, video_id, flight_dir)
    pairs = true_box_occlusion(flight_dir)
    return {"species": s.species.tolist(), "face": s.face.tolist(), "frame": s.frame.tolist(),
            "track": s.track_id.tolist(), "visible": s.visible.tolist(),
            "true_cos": s.true_cos.tolist(), "cos": s.cos_view.tolist(),
            "occlusion": {"pipeline": [s.occlusion.ours.tolist(), s.occlusion.truth.tolist()],
                          "true_boxes": [pairs.ours.tolist(), pairs.truth.tolist()]}}


def scratch_copy(store_path: Path, into: Path) -> Path:
    """A copy of the store to edit without touching it: its log and views copied, its
    (read-only) artifacts linked."""
    from wildlift.session import as_session

    with as_session(store_path).reading():
        pass  # catch the views up before copying them
    copy = Path(into) / "store"
    shutil.copytree(store_path, copy, ignore=shutil.ignore_patterns("artifacts", "*.lock"))
    (copy / "artifacts").symlink_to(Path(store_path).resolve() / "artifacts")
    return copy


def _effort(store_path: Path, video_id: str, flight_dir: Path, truth: Any,
            species_of: Mapping[int, str]) -> list[dict[str, Any]]:
    from dataclasses import asdict

    from wildlift.eval.effort import RULES, simulate_annotator

    efforts = []
    for rule in RULES:
        with tempfile.TemporaryDirectory(prefix="wildlift-annotator-") as tmp:
            copy = scratch_copy(store_path, Path(tmp))
            efforts += simulate_annotator(copy, video_id, flight_dir, truth=truth,
                                          species=dict(species_of), rule=rule)
    return [asdict(e) for e in efforts]


# --- summaries ------------------------------------------------------------------------------


def _tracking(raws: Sequence[Mapping[str, Any]], methods: Sequence[str], protocol: str
              ) -> dict[str, dict[str, dict[str, float]]]:
    """{group (species or all): {method: TrackEval figures, combined over flights}}."""
    from wildlift.eval.tracking import evaluate, false_positive_ids

    groups: dict[str, list[tuple[str, Mapping[str, Any], str | None]]] = {}
    for raw in raws:
        for sp in sorted(set(raw["species"].values())):
            groups.setdefault(sp, []).append((f"{raw['name']}-{sp}", raw, sp))
        groups.setdefault(ALL, []).append((raw["name"], raw, None))
    out: dict[str, dict[str, dict[str, float]]] = {}
    for group, seqs in groups.items():
        truth = {}
        lengths = {}
        for seq, raw, sp in seqs:
            truth[seq] = [tuple(r) for r in raw["truth"][protocol]
                          if sp is None or raw["species"][str(r[1])] == sp]
            lengths[seq] = raw["frames"]
        out[group] = {}
        for method in methods:
            predicted = {seq: [tuple(r[:6]) for r in raw["predicted"][method]
                               if sp is None or r[6] == sp] for seq, raw, sp in seqs}
            out[group][method] = evaluate(truth, predicted, lengths)[
                "COMBINED_SEQ" if len(seqs) > 1 else seqs[0][0]]
            if protocol == "detections":
                out[group][method]["false_positive_ids"] = sum(
                    false_positive_ids(truth[seq], predicted[seq]) for seq, _, _ in seqs)
    return out


def _boxes(raws: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    by: dict[str, dict[str, list]] = {}
    for raw in raws:
        b = raw.get("boxes")
        if not b:
            continue
        recon = "iou_recon" in b
        for i, sp in enumerate(b["species"]):
            for group in (sp, ALL):
                g = by.setdefault(group, {k: [] for k in ("iou", "yaw", "raw", "fitted",
                                                          "iou_recon", "yaw_recon")})
                g["iou"].append(b["iou"][i])
                g["yaw"].append(b["yaw_deg"][i])
                g["raw"].append(b["dot_raw"][i])
                g["fitted"].append(b["dot_fitted"][i])
                # NaN where a flight records no bodies: counted as not scored, not as 0.
                g["iou_recon"].append(b["iou_recon"][i] if recon else np.nan)
                g["yaw_recon"].append(b["yaw_recon_deg"][i] if recon else np.nan)
    out = {}
    for group, g in by.items():
        iou, yaw = np.array(g["iou"]), np.array(g["yaw"])
        ok = acceptable(iou, yaw)
        iou_r, yaw_r = np.array(g["iou_recon"]), np.array(g["yaw_recon"])
        scored = ~np.isnan(iou_r)
        ok_r = acceptable(iou_r[scored], yaw_r[scored])
        out[group] = {"boxes": len(iou), "accepted": int(ok.sum()), "acceptance": float(ok.mean()),
                      "recon_scored": int(scored.sum()), "accepted_recon": int(ok_r.sum()),
                      "acceptance_recon": float(ok_r.mean()) if scored.any() else None,
                      "median_iou_recon": (float(np.median(iou_r[scored])) if scored.any()
                                           else None),
                      "iou_ge_0.5": float(np.mean(iou >= ACCEPT_IOU)),
                      "iou_ge_0.25": float(np.mean(iou >= 0.25)),
                      "yaw_ok": float(np.mean(yaw <= ACCEPT_YAW_DEG)),
                      "median_iou": float(np.median(iou)),
                      "flips": int(np.sum(np.array(g["fitted"]) < 0)),
                      "flip_rate": float(np.mean(np.array(g["fitted"]) < 0)),
                      "flip_rate_pca": float(np.mean(np.array(g["raw"]) < 0))}
    return out


def _viewpoints(raws: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    from wildlift.eval.viewpoints import OcclusionPairs, ViewpointScores, classification

    pooled: dict[str, dict[str, list]] = {}
    keys = ("species", "face", "frame", "track", "visible", "true_cos", "cos")
    for n, raw in enumerate(raws):
        v = raw.get("viewpoints")
        if not v:
            continue
        for i, sp in enumerate(v["species"]):
            for group in (sp, ALL):
                g = pooled.setdefault(group, {k: [] for k in keys})
                for k in keys:
                    # a sample is (flight, frame, track): number the tracks per flight
                    g[k].append(v[k][i] + 1_000_000 * n if k == "track" else v[k][i])
    out = {}
    empty = OcclusionPairs(*(np.zeros(0) for _ in range(4)))
    for group, g in pooled.items():
        scores = ViewpointScores(np.array(g["species"]), np.array(g["face"]),
                                 np.array(g["visible"], dtype=bool),
                                 np.array(g["true_cos"], dtype=float) > 0,
                                 np.array(g["cos"], dtype=float),
                                 np.array(g["true_cos"], dtype=float), empty, 0,
                                 np.array(g["frame"], dtype=int), np.array(g["track"], dtype=int))
        out[group] = classification(scores)
    occ: dict[str, list[float]] = {"pipeline_ours": [], "pipeline_truth": [],
                                   "true_ours": [], "true_truth": []}
    for raw in raws:
        v = raw.get("viewpoints")
        if v:
            occ["pipeline_ours"] += v["occlusion"]["pipeline"][0]
            occ["pipeline_truth"] += v["occlusion"]["pipeline"][1]
            occ["true_ours"] += v["occlusion"]["true_boxes"][0]
            occ["true_truth"] += v["occlusion"]["true_boxes"][1]
    if pooled:
        out["occlusion"] = {
            "pipeline_pairs": len(occ["pipeline_ours"]),
            "pipeline_mae": _mae(occ["pipeline_ours"], occ["pipeline_truth"]),
            "true_box_pairs": len(occ["true_ours"]),
            "true_box_mae": _mae(occ["true_ours"], occ["true_truth"])}
    return out


def _mae(a: Sequence[float], b: Sequence[float]) -> float | None:
    return float(np.mean(np.abs(np.array(a) - np.array(b)))) if len(a) else None


def _effort_summary(raws: Sequence[Mapping[str, Any]], rule: str = "worst"
                    ) -> dict[str, dict[str, float]]:
    """The annotator's figures per group under ``rule`` (results from before the rules
    were two are the oracle's, "worst")."""
    by: dict[str, list[Mapping[str, Any]]] = {}
    for raw in raws:
        for e in raw.get("effort", []):
            if e.get("rule", "worst") != rule:
                continue
            by.setdefault(e["species"], []).append(e)
            by.setdefault(ALL, []).append(e)
    out = {}
    for group, es in by.items():
        frames = sum(e["frames"] for e in es)
        keyframes = sum(e["keyframes"] for e in es)
        out[group] = {"tracks": len(es), "frames": frames, "keyframes": keyframes,
                      "edits": sum(e["edits"] for e in es),
                      "looked": sum(e.get("looked", e["keyframes"]) for e in es),
                      "keyframe_ratio": keyframes / frames if frames else 0.0,
                      "accepted_before": sum(e["accepted_before"] for e in es) / frames
                      if frames else 0.0,
                      "finished": all(e["accepted_after"] == e["frames"] for e in es)}
    return out


def summarise(raws: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The figures of any number of `measure_video` results (see the module)."""
    raws = list(raws)
    if not raws:
        raise InputError("nothing to summarise")
    methods = [m for m in method_names(True) if all(m in r["predicted"] for r in raws)]
    return {
        "flights": [r["name"] for r in raws],
        "frames": sum(r["frames"] for r in raws),
        "tracking": {p: _tracking(raws, methods, p) for p in PROTOCOLS},
        "boxes": _boxes(raws),
        "viewpoints": _viewpoints(raws),
        "effort": _effort_summary(raws),
        "effort_confidence": _effort_summary(raws, "confidence"),
        "thresholds": {"accept_iou": ACCEPT_IOU, "accept_yaw_deg": ACCEPT_YAW_DEG,
                       "visibility": 0.1, "tracking_iou": 0.5},
        "notes": sorted({n for r in raws for n in r["notes"]}),
    }
