"""The tracker's ablation on held-out simulator flights: each tracker setting and the
stitching against the paper's, scored by TrackEval under the paper's protocol (a)
(truth: the detections that show an animal, with its identity).

    .venv/bin/python benchmarks/fit_ablation.py prepare WORK --seeds 61,62 --preset realistic
    .venv/bin/python benchmarks/tracking_ablation.py WORK [--json OUT]

It reads the stores that `fit_ablation.py prepare` made (every scenario, held-out seeds),
tracks each again with every configuration on a scratch copy (the stores are only
read), fits and stitches it where the row stitches, scores the identities people would
see (`wildlift.reads.detection_identities`) and prints one Markdown table per preset.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def configurations() -> dict[str, tuple[Any, Any]]:
    """Row name -> (tracker settings, stitching settings or None): the paper's tracker,
    the three tracker changes together, each off in turn and each alone, two other
    values, then the stitching with the short pools, each part off in turn."""
    from wildlift.rt.stitch import StitchConfig
    from wildlift.rt.track import TrackerConfig

    paper = TrackerConfig.paper()
    on = {"scale_mode": "normalised", "along_ray_weight": 0.25, "birth_evidence": 1.0}
    off = {"scale_mode": "absolute", "along_ray_weight": 1.0, "birth_evidence": 0.0}
    rows = {"the paper's": paper, "all three": dataclasses.replace(paper, **on)}
    for name, key in (("normalised gates", "scale_mode"),
                      ("the along-ray weight", "along_ray_weight"),
                      ("births", "birth_evidence")):
        rows[f"without {name}"] = dataclasses.replace(paper, **{**on, key: off[key]})
    for name, key in (("normalised gates", "scale_mode"),
                      ("the along-ray weight", "along_ray_weight"),
                      ("births", "birth_evidence")):
        rows[f"{name} alone"] = dataclasses.replace(paper, **{key: on[key]})
    rows["all three, along-ray weight 0.5"] = dataclasses.replace(
        paper, **{**on, "along_ray_weight": 0.5})
    rows["all three, births at evidence 2"] = dataclasses.replace(
        paper, **{**on, "birth_evidence": 2.0})
    out: dict[str, tuple[Any, Any]] = {name: (config, None) for name, config in rows.items()}
    out["the paper's pools, stitched"] = (rows["all three"], StitchConfig())
    out["pools 10 and 1, no stitching"] = (TrackerConfig(), None)
    out["the defaults: pools 10 and 1, stitched"] = (TrackerConfig(), StitchConfig())
    out["the same without appearance"] = (TrackerConfig(),
                                          StitchConfig(appearance_weight=0.0))
    out["the same with the shared displacement"] = (TrackerConfig(), StitchConfig(group=True))
    out["the same with the shared displacement, without appearance"] = (
        TrackerConfig(), StitchConfig(group=True, appearance_weight=0.0))
    return out


def _truth(store: Path, flight: Path) -> tuple[list[tuple], int]:
    from wildlift.eval import baselines as bl
    from wildlift.eval.tracking import detection_truth_rows
    from wildlift.session import Session

    detections = bl.load_detections(store, "v")
    with Session.open(store).reading() as opened:
        size = opened.query("SELECT height, width FROM videos WHERE video_id = 'v'",
                            []).to_pylist()[0]
        rles = opened.query("SELECT rle FROM detections WHERE video_id = 'v' ORDER BY "
                            "frame, det_id", []).to_pydict()["rle"]
        frames = opened.query("SELECT count(*) AS n FROM frames WHERE video_id = 'v'",
                              []).to_pylist()[0]["n"]
    rows = detection_truth_rows(flight, detections.frame, rles,
                                (size["height"], size["width"]), detections.xyxy)
    return [tuple(r) for r in rows], int(frames)


_FITTED: dict[tuple[Path, Any], Path] = {}
"""(store, tracker settings) -> a scratch copy tracked and fitted with them, so that rows
that differ only in the stitching track and fit each flight once."""


def _fitted(store: Path, config: Any, scratch: Path) -> Path:
    from wildlift.annotate.service import fit_video
    from wildlift.eval.report import scratch_copy
    from wildlift.reads import latest_run
    from wildlift.rt.lift import LiftConfig
    from wildlift.rt.service import track_video

    if (store, config) not in _FITTED:
        run = latest_run(store, "v", "track")
        copy = scratch_copy(store, Path(tempfile.mkdtemp(dir=scratch)))
        track_video(copy, "v", tracker_config=config,
                    lift_config=LiftConfig(**run.settings["lift"]))
        fit_video(copy, "v")
        _FITTED[store, config] = copy
    return _FITTED[store, config]


def _predicted(store: Path, config: Any, stitching: Any, scratch: Path) -> list[tuple]:
    from wildlift.annotate.stitching import stitch_video
    from wildlift.eval import baselines as bl
    from wildlift.eval.report import scratch_copy
    from wildlift.reads import detection_identities

    fitted = _fitted(store, config, scratch)
    d = bl.load_detections(fitted, "v")
    ids = {(int(f), int(k)): int(t) for f, k, t in zip(d.frame, d.det_id, d.track_id,
                                                     strict=True) if t >= 0}
    if stitching is not None:
        with tempfile.TemporaryDirectory(dir=scratch) as tmp:
            copy = scratch_copy(fitted, Path(tmp))
            stitch_video(copy, "v", stitching)
            ids = detection_identities(copy, "v")
    return [(int(d.frame[i]), ids[(int(d.frame[i]), int(d.det_id[i]))], *map(float, d.xyxy[i]))
            for i in range(len(d.frame)) if (int(d.frame[i]), int(d.det_id[i])) in ids]


def score(work: Path, presets: list[str] | None = None, only: list[str] | None = None,
          extra: dict[str, Any] | None = None, per_flight: bool = False
          ) -> dict[str, dict[str, dict[str, float]]]:
    from wildlift.eval.tracking import evaluate, false_positive_ids

    stores = sorted(p for p in (work / "stores").iterdir() if (p / "done").is_file())
    out: dict[str, dict[str, dict[str, float]]] = {}
    scratch = Path(tempfile.mkdtemp(prefix="wildlift-ablation-"))
    for preset in presets or sorted({p.name.split("-")[0] for p in stores}):
        mine = [p for p in stores if p.name.startswith(preset + "-")]
        truths = {p.name: _truth(p, Path(json.loads((p / "done").read_text())["flight"]))
                  for p in mine}
        out[preset] = {}
        rows = {**configurations(), **(extra or {})}
        for name, (config, stitching) in rows.items():
            if only and not any(o in name for o in only) and name not in (extra or {}):
                continue
            began = time.perf_counter()
            predicted = {p.name: _predicted(p, config, stitching, scratch) for p in mine}
            per_seq = evaluate({k: t for k, (t, _) in truths.items()}, predicted,
                               {k: n for k, (_, n) in truths.items()})
            figures = per_seq["COMBINED_SEQ"]
            if per_flight:
                for k in sorted(predicted):
                    r = per_seq[k]
                    print(f"  {k}: IDF1 {r['IDF1']:.3f} ids {r['IDs']:.0f}/{r['GT_IDs']:.0f} "
                          f"IDSW {r['IDSW']:.0f}")
            figures["false_positive_ids"] = float(sum(
                false_positive_ids(truths[k][0], predicted[k]) for k in predicted))
            worst = min(predicted, key=lambda k: per_seq[k]["IDF1"])
            figures["worst_flight"] = worst.split("-", 1)[1]
            figures["worst_IDF1"] = per_seq[worst]["IDF1"]
            out[preset][name] = figures
            print(f"{preset} / {name}: {time.perf_counter() - began:.0f} s {figures}",
                  flush=True)
    return out


def markdown(results: dict[str, dict[str, dict[str, float]]]) -> str:
    lines = []
    for preset, rows in results.items():
        lines += [f"**{preset}**", "",
                  "| tracker | IDF1 | identities / true | of false positives only | recall | "
                  "precision | ID switches | worst flight |", "|---|---|---|---|---|---|---|---|"]
        for name, r in rows.items():
            lines.append(f"| {name} | {r['IDF1']:.3f} | {r['IDs']:.0f} / {r['GT_IDs']:.0f} | "
                         f"{r['false_positive_ids']:.0f} | {r['Recall']:.4f} | "
                         f"{r['Precision']:.4f} | {r['IDSW']:.0f} | "
                         f"{r['worst_IDF1']:.3f} ({r['worst_flight']}) |")
        lines.append("")
    return "\n".join(lines)


def _extra(specs: list[str]) -> dict[str, tuple[Any, Any]]:
    """Rows from ``NAME:KEY=V,...``: the default tracker with those settings, unstitched;
    with any ``stitch.KEY=V`` (``stitch.on=1`` for none other), stitched by the default
    stitching with those."""
    from wildlift.rt.stitch import StitchConfig
    from wildlift.rt.track import TrackerConfig

    def parsed(kind: type, key: str, value: str) -> Any:
        types = {f.name: str(f.type) for f in dataclasses.fields(kind)}
        if value == "none":
            return None
        return {"int": int, "str": str, "bool": lambda v: v == "1"}.get(types[key], float)(value)

    out = {}
    for spec in specs:
        name, _, settings = spec.partition(":")
        tracker: dict[str, Any] = {}
        stitching: dict[str, Any] | None = None
        for item in filter(None, settings.split(",")):
            key, _, value = item.partition("=")
            if key.startswith("stitch."):
                stitching = stitching or {}
                if key != "stitch.on":
                    stitching[key[7:]] = parsed(StitchConfig, key[7:], value)
            else:
                tracker[key] = parsed(TrackerConfig, key, value)
        out[name] = (TrackerConfig(**tracker),
                     None if stitching is None else StitchConfig(**stitching))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("work", type=Path)
    p.add_argument("--json", type=Path)
    p.add_argument("--preset", action="append", help="only these presets (repeatable)")
    p.add_argument("--only", action="append", help="only the rows whose name holds this")
    p.add_argument("--set", action="append", default=[], metavar="NAME:KEY=V,KEY=V",
                   help="an extra row: the defaults with these settings, stitch.KEY for the "
                        "stitching's (repeatable)")
    p.add_argument("--per-flight", action="store_true", help="print each flight's figures")
    args = p.parse_args()
    results = score(args.work, args.preset, args.only, _extra(args.set), args.per_flight)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    print(markdown(results))


if __name__ == "__main__":
    main()
