"""Bilateral completeness: does each animal have a good picture of both flanks?

Re-identifying an animal by its coat (stripes, spots, ear notches) needs its left and its
right flank: a left flank only ever matches left flanks (Wildbook filters candidates by
viewpoint). An individual is *complete* when some frame shows its left face at grade A or
B, and some frame its right face (the face grades of ``face_visibility``, docs/architecture
.md §4.4). For a flank that is missing, the capture suggestion says where to fly: the
viewpoint run's own suggestion for that face (``viewpoint_suggestions``) when the face was
never covered, else what kept the best frame below B (another animal in front, or a view
too oblique, far or off-centre).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from wildlift.reads import track_classes
from wildlift.session import SessionLike, as_session
from wildlift.viewpoint.coverage import GradeSettings
from wildlift.viewpoint.directions import by_compass, on_the_animal

FLANKS = ("left", "right")
GOOD = ("A", "B")
_ORDER = {"A": 0, "B": 1, "C": 2, "F": 3}


@dataclass(frozen=True)
class Flank:
    """One flank of one animal: its best frame and, unless that is A or B, what to fly."""

    face: str
    grade: str | None
    """The best grade over the frames considered; None when no frame scored it."""
    frame: int | None
    q: float | None
    occlusion_pct: float | None
    suggestion: str | None
    """Where to fly for it; None when it is covered (A or B)."""

    @property
    def good(self) -> bool:
        return self.grade in GOOD


@dataclass(frozen=True)
class Bilateral:
    video_id: str
    track_id: int
    species: str | None
    left: Flank
    right: Flank

    @property
    def complete(self) -> bool:
        return self.left.good and self.right.good

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(f.face for f in (self.left, self.right) if not f.good)

    def line(self) -> str:
        """One line for a person: ``track 3 (zebra): complete, left A at frame 12, ...``."""
        name = f"track {self.track_id}" + (f" ({self.species})" if self.species else "")
        seen = ", ".join(_seen(f) for f in (self.left, self.right))
        if self.complete:
            return f"{name}: complete; {seen}"
        fixes = "; ".join(f"{f.face}: {f.suggestion}" for f in (self.left, self.right)
                          if not f.good)
        return f"{name}: missing {' and '.join(self.missing)}; {seen}; {fixes}"


def _seen(f: Flank) -> str:
    if f.grade is None:
        return f"{f.face} never scored"
    if f.grade == "F":
        return f"{f.face} F"  # no frame shows it at all: naming one would mislead
    return f"{f.face} {f.grade} at frame {f.frame}"


_B_OCCLUSION = GradeSettings().frame_occlusion[1]


def flank(face: str, rows: Sequence[Mapping[str, Any]],
          suggestion: Mapping[str, Any] | None, *,
          occluded_pct: float = _B_OCCLUSION) -> Flank:
    """``face``'s flank from its ``face_visibility`` rows (``frame``, ``grade``, ``q``,
    ``occlusion_pct``) and the run's suggestion row for it, if any. The best row is the
    best grade, then the highest Q. ``occluded_pct``: above it, the suggestion blames the
    occluder (by default the most occlusion grade B allows)."""
    scored = [r for r in rows if r["grade"] is not None]
    if not scored:
        return Flank(face, None, None, None, None,
                     _from_run(suggestion) if suggestion else "never scored: run "
                     "`wildlift viewpoints` first")
    best = min(scored, key=lambda r: (_ORDER[r["grade"]], -(r["q"] or 0.0), r["frame"]))
    grade = best["grade"]
    text = None
    if grade not in GOOD:
        if suggestion is not None:
            text = _from_run(suggestion)
        elif grade == "F":
            text = (f"not seen in the frames considered: fly on its {face} side, the "
                    "animal centred")
        elif (best["occlusion_pct"] or 0.0) > occluded_pct:
            text = (f"another animal hides {best['occlusion_pct']:.0f}% of it at its best "
                    f"frame {best['frame']}: fly on its {face} side while it stands clear")
        else:
            text = (f"seen only obliquely, far or off-centre (best Q {best['q']:.2f} at frame "
                    f"{best['frame']}): fly on its {face} side, nearer, with the animal "
                    "centred")
    return Flank(face, grade, int(best["frame"]), best["q"], best["occlusion_pct"], text)


def _from_run(s: Mapping[str, Any]) -> str:
    where = on_the_animal(s["azimuth_deg"], s["elevation_deg"])
    compass = by_compass(s["bearing_deg"], s["elevation_world_deg"])
    why = "never seen" if s["reason"] == "never_seen" else "never seen well"
    return f"{why}: fly {where}; by the compass {compass} (heading at frame {s['frame']})"


def bilateral(store: SessionLike, video_ids: Sequence[str] = (), *,
              frames: Mapping[tuple[str, int], Collection[int]] | None = None
              ) -> list[Bilateral]:
    """Every scored track's flanks, by video and track; with ``frames`` ((video, track) ->
    frames), only those tracks and frames count (an export's selection)."""
    session = as_session(store)
    where = "" if not video_ids else (
        " AND video_id IN (" + ", ".join("?" * len(video_ids)) + ")")
    with session.reading():
        rows = session.rows(
            "SELECT video_id, track_id, frame, face, grade, q, occlusion_pct FROM "
            f"face_visibility WHERE face IN ('left', 'right'){where} "
            "ORDER BY video_id, track_id, frame", list(video_ids))
        suggestions = session.rows(
            "SELECT * FROM viewpoint_suggestions WHERE face IN ('left', 'right')"
            f"{where}", list(video_ids))
        species = {(video, track): name
                   for video in sorted({r["video_id"] for r in rows})
                   for track, name in track_classes(session, video).items()}
    by_track: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in rows:
        key = (r["video_id"], r["track_id"])
        if frames is not None and r["frame"] not in frames.get(key, ()):
            continue
        by_track.setdefault(key, []).append(r)
    advice = {(s["video_id"], s["track_id"], s["face"]): s for s in suggestions}
    out = []
    for (video, track), mine in sorted(by_track.items()):
        sides = {face: flank(face, [r for r in mine if r["face"] == face],
                             advice.get((video, track, face))) for face in FLANKS}
        out.append(Bilateral(video, track, species.get((video, track)), sides["left"],
                             sides["right"]))
    return out
