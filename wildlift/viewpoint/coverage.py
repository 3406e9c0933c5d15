"""Per-track aggregates of the per-frame face scores: exemplars, coverage, diversity, grades.

Inputs are one track's arrays over its T frames and the five view faces (VIEW_FACES order):
``q (T, 5)`` quality, ``visible (T, 5)``, ``occlusion_pct (T, 5)`` (NaN where not tested),
``e (T, 5)`` effective visibility. All pure.

Default thresholds (`GradeSettings`), chosen on the simulator where a clean, head-on,
well-sized view of a flank scores Q 0.7-0.85 and a grazing one 0.3-0.4:

- a frame's face grade: A if visible with Q >= 0.6 and at most 10 % occluded; B with
  Q >= 0.45 and at most 25 %; C with Q >= 0.3 and at most 50 %; else F (F also when not
  visible), so "frames with left flank grade A" is one SELECT;
- a face is covered when some frame has Q >= 0.5 (the paper's "at least one high-quality
  frame"), never seen when no frame reaches Q 0.3;
- the track's grade counts covered faces: A all 5, B 4, C 3, F fewer (the paper's rule);
- hard to photograph: mean effective visibility over the track's visible faces below 0.5
  (the paper's 50 %); a face is consistently occluded when more than half of its visible
  frames are over 50 % occluded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wildlift.errors import InputError

N_FACES = 5


@dataclass(frozen=True)
class GradeSettings:
    """Thresholds of the grades and flags (see the module docstring for the defaults)."""

    frame_q: tuple[float, float, float] = (0.6, 0.45, 0.3)
    """Least Q for a frame's face grade A, B, C."""
    frame_occlusion: tuple[float, float, float] = (10.0, 25.0, 50.0)
    """Most occlusion (%) for A, B, C."""
    covered_q: float = 0.5
    never_seen_q: float = 0.3
    track_grades: tuple[int, int, int] = (5, 4, 3)
    """Least covered faces for the track's A, B, C."""
    hard_to_photograph: float = 0.5
    consistently_occluded_pct: float = 50.0
    exemplars: int = 5
    """Exemplars kept per face."""
    min_separation: int = 10
    """Least frame distance between two exemplars of one face."""

    def __post_init__(self) -> None:
        if not (list(self.frame_q) == sorted(self.frame_q, reverse=True)
                and list(self.frame_occlusion) == sorted(self.frame_occlusion)):
            raise InputError("grade thresholds must be ordered: Q falling, occlusion rising "
                             "from A to C")
        if self.exemplars < 0 or self.min_separation < 0:
            raise InputError("exemplars and min_separation must be >= 0")
        if not self.never_seen_q <= self.covered_q:
            raise InputError("never_seen_q must not exceed covered_q")


def _faces(name: str, a: np.ndarray, t: int | None = None) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 2 or a.shape[1] != N_FACES or (t is not None and a.shape[0] != t):
        raise InputError(f"{name} must be (T, {N_FACES}){'' if t is None else f' with T={t}'}, "
                         f"got {a.shape}")
    return a


def frame_grades(q: np.ndarray, visible: np.ndarray, occlusion_pct: np.ndarray,
                 settings: GradeSettings | None = None) -> np.ndarray:
    """Letter (T, 5) per frame and face: 'A', 'B', 'C' or 'F'. Untested occlusion (NaN)
    counts as none."""
    s = settings or GradeSettings()
    q = _faces("q", q)
    visible = _faces("visible", visible, len(q)).astype(bool)
    occ = np.nan_to_num(_faces("occlusion_pct", occlusion_pct, len(q)).astype(float))
    grade = np.full(q.shape, "F", dtype="<U1")
    for letter, least_q, most_occ in reversed(list(zip("ABC", s.frame_q, s.frame_occlusion,
                                                       strict=True))):
        grade[visible & (q >= least_q) & (occ <= most_occ)] = letter
    return grade


def exemplar_frames(frames: np.ndarray, score: np.ndarray, *, k: int, min_separation: int,
                    least: float = 0.0) -> list[int]:
    """Temporal non-maximum suppression: indices into ``frames (T,)`` of up to ``k``
    frames by falling ``score (T,)``, each at least ``min_separation`` frames from those
    already taken; scores below ``least`` (or NaN) are never taken. Ties go to the earlier
    frame."""
    frames = np.asarray(frames)
    score = np.asarray(score, dtype=float)
    if frames.shape != score.shape or frames.ndim != 1:
        raise InputError(f"frames {frames.shape} and score {score.shape} must be equal (T,)")
    order = np.lexsort((frames, -np.nan_to_num(score, nan=-np.inf)))
    taken: list[int] = []
    for i in order:
        if len(taken) >= k or not score[i] >= least:
            break
        if all(abs(int(frames[i]) - int(frames[j])) >= min_separation for j in taken):
            taken.append(int(i))
    return taken


def coverage_vector(visible: np.ndarray) -> np.ndarray:
    """C (5,): the share of the track's frames in which each face is visible (Equation 7).
    A track with no frames covers nothing."""
    visible = _faces("visible", visible).astype(bool)
    return visible.mean(axis=0) if len(visible) else np.zeros(N_FACES)


def diversity(coverage: np.ndarray) -> float:
    """Normalised Shannon entropy H in [0, 1] of p_f = C_f / sum C (Equation 8); 0 when
    nothing is covered (no distribution) or one face holds it all."""
    c = np.asarray(coverage, dtype=float)
    if c.shape != (N_FACES,) or np.any(c < 0) or not np.all(np.isfinite(c)):
        raise InputError(f"coverage must be ({N_FACES},) non-negative, got {c}")
    total = c.sum()
    if total <= 0:
        return 0.0
    p = c[c > 0] / total
    return float(max(0.0, -np.sum(p * np.log(p)) / np.log(N_FACES)))


def track_grade(n_covered: int, settings: GradeSettings | None = None) -> str:
    s = settings or GradeSettings()
    for letter, least in zip("ABC", s.track_grades, strict=True):
        if n_covered >= least:
            return letter
    return "F"


@dataclass(frozen=True)
class TrackCoverage:
    """One track's aggregates; per-face arrays are (5,), VIEW_FACES order."""

    coverage: np.ndarray
    diversity: float
    max_q: np.ndarray
    covered: np.ndarray
    never_seen: np.ndarray
    n_covered: int
    grade: str
    mean_e: np.ndarray
    """Mean effective visibility per face over the frames where it is visible (NaN never)."""
    mean_e_visible: float
    """Mean of E over all visible (frame, face) pairs of the track; NaN if none."""
    hard_to_photograph: bool
    consistently_occluded: np.ndarray
    best_frame: np.ndarray
    """Frame (5,) of the highest E per face, -1 when never visible."""
    worst_frame: np.ndarray
    """Frame (5,) of the lowest E among the visible frames, -1 when never visible."""
    exemplars: list[list[int]]
    """Per face, the exemplar frames (not indices), best first."""


def summarise_track(frames: np.ndarray, q: np.ndarray, visible: np.ndarray,
                    occlusion_pct: np.ndarray, e: np.ndarray,
                    settings: GradeSettings | None = None) -> TrackCoverage:
    """Aggregates of one track over its frames (T,). Exemplars rank frames by
    Q x (1 - O / 100): the paper ranks by Q alone, which picks a head-on view half hidden
    behind a neighbour as readily as a clean one."""
    s = settings or GradeSettings()
    frames = np.asarray(frames)
    t = len(frames)
    q = _faces("q", q, t).astype(float)
    visible = _faces("visible", visible, t).astype(bool)
    occ = _faces("occlusion_pct", occlusion_pct, t).astype(float)
    e = _faces("e", e, t).astype(float)
    cov = coverage_vector(visible)
    max_q = q.max(axis=0) if t else np.zeros(N_FACES)
    covered = max_q >= s.covered_q
    never = max_q < s.never_seen_q
    with np.errstate(invalid="ignore"):
        n_vis = visible.sum(axis=0)
        mean_e = np.where(n_vis > 0, np.where(visible, e, 0.0).sum(axis=0)
                          / np.maximum(n_vis, 1), np.nan)
        mean_all = float(e[visible].mean()) if visible.any() else float("nan")
        heavy = (np.nan_to_num(occ) > s.consistently_occluded_pct) & visible
        consistently = (n_vis > 0) & (heavy.sum(axis=0) * 2 > n_vis)
    best = np.full(N_FACES, -1)
    worst = np.full(N_FACES, -1)
    exemplars: list[list[int]] = []
    rank_score = q * (1.0 - np.nan_to_num(occ) / 100.0)
    for f in range(N_FACES):
        if n_vis[f]:
            e_f = np.where(visible[:, f], e[:, f], np.nan)
            best[f] = frames[int(np.nanargmax(e_f))]
            worst[f] = frames[int(np.nanargmin(e_f))]
        score = np.where(visible[:, f], rank_score[:, f], np.nan)
        picked = exemplar_frames(frames, score, k=s.exemplars, min_separation=s.min_separation,
                                 least=s.never_seen_q)
        exemplars.append([int(frames[i]) for i in picked])
    n_covered = int(covered.sum())
    return TrackCoverage(
        coverage=cov, diversity=diversity(cov), max_q=max_q, covered=covered, never_seen=never,
        n_covered=n_covered, grade=track_grade(n_covered, s), mean_e=mean_e,
        mean_e_visible=mean_all,
        hard_to_photograph=bool(np.isfinite(mean_all) and mean_all < s.hard_to_photograph),
        consistently_occluded=consistently, best_frame=best, worst_frame=worst,
        exemplars=exemplars)
