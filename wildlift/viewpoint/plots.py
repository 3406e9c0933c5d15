"""Pictures of WildLIFT-V's results: filmstrip, quality and occlusion heatmaps, unfolded box
and coverage pie.

Pure drawing over plain numpy arrays: nothing here reads a store or a file. Every figure is a
``matplotlib.figure.Figure`` on its own Agg canvas, never ``pyplot``, so no global state or GUI is
touched and pictures can be drawn from several threads at once. Each plotting function takes
``out`` without a suffix, writes ``out.png`` and ``out.pdf`` and returns ``[png, pdf]``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Colormap, Normalize, to_rgb
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.patches import Circle, Patch, Rectangle
from matplotlib.textpath import text_to_path
from matplotlib.ticker import MaxNLocator
from PIL import Image

from wildlift.errors import InputError

DPI = 110

FACE_COLOURS: dict[str, str] = {
    "front": "#E69F00",  # Okabe-Ito orange
    "back": "#56B4E9",  # sky blue
    "left": "#009E73",  # bluish green
    "right": "#CC79A7",  # reddish purple
    "top": "#0072B2",  # blue
}
"""One colour-blind-safe (Okabe-Ito) colour per box face, the same in every picture."""

_SPARE_COLOURS = ("#D55E00", "#F0E442", "#000000", "#999999")
NONE_COLOUR = "#E0E0E0"
"""Timeline colour of a frame where no face is visible."""
NOT_SEEN_GREY = "#BDBDBD"
"""Fill of a face that was never captured (filmstrip cell, unfolded box cell)."""
ABSENT_GREY = "#D9D9D9"
"""Occlusion heatmap colour where the track is absent."""
QUALITY_CMAP = "viridis"
OCCLUSION_CMAP = "plasma"  # no neutral greys, so the absent grey stands out

NET_CELLS: dict[str, tuple[int, int]] = {
    "top": (1, 1),
    "front": (1, 2),
    "back": (1, 0),
    "left": (0, 1),
    "right": (2, 1),
}
"""Lower-left corner (x, y) of each face's unit cell in the unfolded box's data coordinates:
the box seen from above with its front up; the bottom is never seen from a drone and is left out."""

_NET_GAP = 0.04

TIMELINE_CAPTION = (
    "Timeline: one column per frame of the track, in order (frames without the animal are "
    "left out),\ncoloured by the face seen best in that frame (the highest Q); light grey: "
    "no face visible."
)
"""What the filmstrip's timeline strip shows, printed under it."""

# Filmstrip geometry, inches: a crop is letterboxed into a cell, its caption under it.
_CELL_W, _CELL_H, _CELL_GAP, _CAPTION_H = 1.6, 1.2, 0.2, 0.42
_LABEL_W, _RIGHT_PAD = 1.05, 0.25


# ----------------------------------------------------------------------------- public pictures


def face_colours(faces: Iterable[str]) -> list[str]:
    """The colour of each face in ``faces``: ``FACE_COLOURS`` for the five box faces, spare
    Okabe-Ito colours in turn for any other name."""
    names = list(faces)
    spare = iter(_SPARE_COLOURS * (1 + len(names) // len(_SPARE_COLOURS)))
    return [FACE_COLOURS[name] if name in FACE_COLOURS else next(spare) for name in names]


def filmstrip(
    out: Path,
    *,
    title: str,
    faces: Sequence[str],
    exemplars: Mapping[str, Sequence[tuple[int, float, np.ndarray]]],
    timeline_frames: np.ndarray,
    timeline_dominant: np.ndarray,
    missing: Sequence[str],
    elsewhere: Mapping[str, Sequence[tuple[int, float, str]]] | None = None,
) -> list[Path]:
    """One row of exemplar crops per face, a dominant-face timeline, and the missing viewpoints.

    exemplars: face -> [(frame, Q in [0, 1], crop HxWx3 uint8 RGB)]; faces left out or with no
    exemplars (and nothing ``elsewhere``) get a grey cell: "not captured" for the ``missing``
    faces, "no clear frame" for the others (seen, but hidden or poor in every frame, so no
    frame ranks as an exemplar). elsewhere: face ->
    [(frame, Q of this face, the face whose row shows that frame's crop)], exemplars of this
    face drawn once, under another face: a text cell here, and the crop's caption names this
    face. timeline_frames (T,) int, strictly increasing; timeline_dominant (T,) int, an index
    into ``faces`` or -1 where no face is visible.
    """
    paths = _outputs(out)
    fig = _filmstrip_figure(
        title=title,
        faces=faces,
        exemplars=exemplars,
        timeline_frames=timeline_frames,
        timeline_dominant=timeline_dominant,
        missing=missing,
        elsewhere=elsewhere,
    )
    return _save(fig, paths)


def quality_heatmap(
    out: Path, *, title: str, faces: Sequence[str], frames: np.ndarray, quality: np.ndarray
) -> list[Path]:
    """Faces x frames heatmap of quality. frames (T,) int, strictly increasing (gaps allowed);
    quality (T, F) in [0, 1], NaN where the face is not visible (drawn black)."""
    paths = _outputs(out)
    fig = _quality_heatmap_figure(title=title, faces=faces, frames=frames, quality=quality)
    return _save(fig, paths)


def unfolded_box(
    out: Path, *, title: str, faces: Sequence[str], quality: np.ndarray
) -> list[Path]:
    """The box net seen from above (top centre, front up, back down, left left, right right),
    each face coloured by its aggregate Q. faces: names from ``NET_CELLS``; quality (F,) in
    [0, 1], NaN for a face never seen (hatched grey, "N/A")."""
    paths = _outputs(out)
    fig = _unfolded_box_figure(title=title, faces=faces, quality=quality)
    return _save(fig, paths)


def coverage_pie(
    out: Path, *, title: str, faces: Sequence[str], coverage: np.ndarray
) -> list[Path]:
    """Pie of the coverage proportions p_f = C_f / sum(C). coverage (F,) in [0, 1]; zero faces
    get no wedge but are listed in the legend; all zero draws an empty circle."""
    paths = _outputs(out)
    fig = _coverage_pie_figure(title=title, faces=faces, coverage=coverage)
    return _save(fig, paths)


def occlusion_heatmap(
    out: Path,
    *,
    title: str,
    track_labels: Sequence[str],
    frames: np.ndarray,
    occlusion: np.ndarray,
) -> list[Path]:
    """Tracks x frames heatmap of occlusion. track_labels (K,); frames (T,) int, strictly
    increasing; occlusion (K, T) percent in [0, 100], NaN where the track is absent (light grey)."""
    paths = _outputs(out)
    fig = _occlusion_heatmap_figure(
        title=title, track_labels=track_labels, frames=frames, occlusion=occlusion
    )
    return _save(fig, paths)


# ----------------------------------------------------------------------------- figures


def _filmstrip_figure(
    *,
    title: str,
    faces: Sequence[str],
    exemplars: Mapping[str, Sequence[tuple[int, float, np.ndarray]]],
    timeline_frames: np.ndarray,
    timeline_dominant: np.ndarray,
    missing: Sequence[str],
    elsewhere: Mapping[str, Sequence[tuple[int, float, str]]] | None = None,
) -> Figure:
    names = _faces(faces)
    rows = _exemplars(names, exemplars)
    others = _elsewhere(names, rows, elsewhere or {})
    frames = _frames(timeline_frames, "timeline_frames", allow_empty=True)
    dominant = _dominant(timeline_dominant, frames.shape, len(names))
    gone = _names(missing, "missing", allowed=names)
    colours = face_colours(names)
    # The faces each shown crop stands in for besides its own row, for its caption.
    also: dict[tuple[str, int], list[str]] = {}
    for name, refs in zip(names, others, strict=True):
        for frame, _, under in refs:
            also.setdefault((under, frame), []).append(name)

    # A fixed layout in inches (no layout engine): one axes holds every crop, so a track
    # with 25 exemplars costs one axes, not 25.
    ncols = max(1, *(len(row) + len(ref) for row, ref in zip(rows, others, strict=True)))
    row_h = _CELL_H + _CAPTION_H
    grid_w, grid_h = ncols * (_CELL_W + _CELL_GAP), len(names) * row_h
    title_h = 0.25 * (1 + str(title).count("\n"))
    top, below = title_h + 0.6, 1.85  # title and note; timeline, its ticks, caption, legend
    width = max(6.5, _LABEL_W + grid_w + _RIGHT_PAD)
    height = top + grid_h + below
    fig = _new_figure(width, height)
    fig.suptitle(str(title), fontweight="bold", y=1.0 - 0.12 / height, va="top")
    note = "missing: " + ", ".join(gone) if gone else "all viewpoints captured"
    fig.text(0.5, 1.0 - (title_h + 0.35) / height, note, ha="center", va="center")

    ax = fig.add_axes((_LABEL_W / width, (below + 0.1) / height, grid_w / width,
                       grid_h / height), label="crops")
    ax.set_xlim(0.0, grid_w)
    ax.set_ylim(grid_h, 0.0)  # data units are inches from the top left: crops keep their shape
    ax.set_axis_off()
    for i, (name, row, refs, colour) in enumerate(zip(names, rows, others, colours, strict=True)):
        y = i * row_h
        ax.text(-0.12, y + _CELL_H / 2, name, ha="right", va="center", color=colour,
                fontweight="bold", gid=f"label:{name}")
        if not row and not refs:
            ax.add_patch(Rectangle((_CELL_GAP / 2, y), _CELL_W, _CELL_H, facecolor=NOT_SEEN_GREY,
                                   edgecolor="#222222", linewidth=1.0))
            empty = "not captured" if name in gone else "no clear frame"
            ax.text(_CELL_GAP / 2 + _CELL_W / 2, y + _CELL_H / 2, empty, ha="center",
                    va="center", gid=f"crop:{name}:none")
            continue
        for j, (frame, q, crop) in enumerate(row):
            x = j * (_CELL_W + _CELL_GAP) + _CELL_GAP / 2
            h, w = crop.shape[:2]
            scale = min(_CELL_W / w, _CELL_H / h)
            x0, y0 = x + (_CELL_W - w * scale) / 2, y + (_CELL_H - h * scale) / 2
            x1, y1 = x0 + w * scale, y0 + h * scale
            ax.imshow(_at_size(crop, w * scale * DPI, h * scale * DPI), extent=(x0, x1, y1, y0),
                      aspect="auto", interpolation="none", gid=f"crop:{name}:{j}")
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, edgecolor=colour,
                                   linewidth=2.0))
            caption = f"frame {frame}  Q {q:.2f}"
            if (name, frame) in also:
                caption += "\nalso " + ", ".join(also[name, frame])
            ax.text(x + _CELL_W / 2, y + _CELL_H + 0.06, caption, ha="center", va="top",
                    fontsize=8)
        for k, (frame, q, under) in enumerate(refs):
            x = (len(row) + k) * (_CELL_W + _CELL_GAP) + _CELL_GAP / 2
            ax.add_patch(Rectangle((x, y), _CELL_W, _CELL_H, facecolor="#F7F7F7",
                                   edgecolor=colour, linewidth=1.5, linestyle="--"))
            ax.text(x + _CELL_W / 2, y + _CELL_H / 2,
                    f"frame {frame}  Q {q:.2f}\npicture in the\n{under} row", ha="center",
                    va="center", fontsize=8, gid=f"elsewhere:{name}:{k}")

    tl = fig.add_axes((_LABEL_W / width, 1.25 / height, (width - _LABEL_W - _RIGHT_PAD) / width,
                       0.4 / height), label="timeline")
    fig.text((_LABEL_W - 0.12) / width, 1.45 / height, "best face\nper frame", ha="right",
             va="center", fontweight="bold", color="#222222", gid="label:timeline")
    tl.set_yticks([])
    if frames.size:
        # The last palette row is NONE_COLOUR, so dominant == -1 picks it by plain indexing.
        palette = np.array([to_rgb(c) for c in [*colours, NONE_COLOUR]])
        tl.imshow(
            palette[dominant][np.newaxis],
            aspect="auto",
            interpolation="none",
            extent=(-0.5, frames.size - 0.5, 0.0, 1.0),
        )
        _frame_ticks(tl, frames)
        tl.set_xlabel("frame", fontsize=8, labelpad=1)
    else:
        tl.set_xticks([])
        tl.text(0.5, 0.5, "no frames", ha="center", va="center", transform=tl.transAxes)
    fig.text(0.5, 0.5 / height, TIMELINE_CAPTION, ha="center", va="center", fontsize=8,
             color="#444444", gid="timeline-caption")
    handles = [Patch(facecolor=c, label=n) for n, c in zip(names, colours, strict=True)]
    handles.append(Patch(facecolor=NONE_COLOUR, edgecolor="#999999", label="none visible"))
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0),
               ncols=len(handles), frameon=False, fontsize=8)
    return fig


def _quality_heatmap_figure(
    *, title: str, faces: Sequence[str], frames: np.ndarray, quality: np.ndarray
) -> Figure:
    names = _faces(faces)
    fr = _frames(frames, "frames")
    q = _values("quality", quality, (fr.size, len(names)), "(T, F)", 0.0, 1.0, allow_nan=True)

    fig = _new_figure(min(14.0, max(6.5, 3.0 + 0.3 * fr.size)), max(2.8, 1.5 + 0.45 * len(names)))
    ax, cax = _heatmap_axes(fig, str(title), _text_width(names, weight="bold") + 0.25,
                            label="quality")
    im = ax.imshow(
        q.T,
        aspect="auto",
        interpolation="none",
        cmap=_cmap(QUALITY_CMAP, bad="black"),
        vmin=0.0,
        vmax=1.0,
    )
    ax.set_yticks(np.arange(len(names)), names)
    for tick, colour in zip(ax.get_yticklabels(), face_colours(names), strict=True):
        tick.set_color(colour)
        tick.set_fontweight("bold")
    _frame_ticks(ax, fr)
    ax.set_xlabel("frame (black: face not visible)")
    fig.colorbar(im, cax=cax, label="Q")
    return fig


def _unfolded_box_figure(*, title: str, faces: Sequence[str], quality: np.ndarray) -> Figure:
    names = _faces(faces)
    off_net = [n for n in names if n not in NET_CELLS]
    if off_net:
        raise InputError(
            f"unfolded box has no cell for faces {off_net}; use names from {tuple(NET_CELLS)}"
        )
    q = _values("quality", quality, (len(names),), "(F,)", 0.0, 1.0, allow_nan=True)

    cmap, norm = colormaps[QUALITY_CMAP], Normalize(0.0, 1.0)
    width, height = 5.8, 5.0
    fig = _new_figure(width, height)
    top = _title(fig, str(title))
    side = min(width - 1.5, height - top - 0.2)  # the net's square, the colour bar beside it
    bottom = 0.1 + (height - top - 0.2 - side) / 2
    ax = fig.add_axes(_inches(fig, 0.2, bottom, side, side), label="net")
    cax = fig.add_axes(_inches(fig, 0.55 + side, bottom + 0.1 * side, 0.15, 0.8 * side))
    gap = 1.0 - 2 * _NET_GAP  # the gap keeps neighbouring face-coloured borders apart
    for name, value, colour in zip(names, q, face_colours(names), strict=True):
        x, y = NET_CELLS[name]
        corner = (x + _NET_GAP, y + _NET_GAP)
        if np.isnan(value):
            fill = to_rgb(NOT_SEEN_GREY)
            cell = Rectangle(corner, gap, gap, facecolor=fill, edgecolor=colour, linewidth=3,
                             hatch="//", hatchcolor="#8C8C8C")
            text = f"{name}\nN/A"
        else:
            fill = cmap(norm(value))
            cell = Rectangle(corner, gap, gap, facecolor=fill, edgecolor=colour, linewidth=3)
            text = f"{name}\nQ {value:.2f}"
        ax.add_patch(cell)
        ax.text(x + 0.5, y + 0.5, text, ha="center", va="center", fontsize=11,
                fontweight="bold", color=_ink(fill))
    ax.text(0.05, 2.95, "seen from above,\nfront up;\nbottom omitted", ha="left", va="top",
            fontsize=8, color="#555555")
    ax.set_xlim(0.0, 3.0)
    ax.set_ylim(0.0, 3.0)
    ax.set_aspect("equal")
    ax.set_axis_off()
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=cax, label="Q")
    return fig


def _coverage_pie_figure(*, title: str, faces: Sequence[str], coverage: np.ndarray) -> Figure:
    names = _faces(faces)
    c = _values("coverage", coverage, (len(names),), "(F,)", 0.0, 1.0, allow_nan=False)
    colours = face_colours(names)
    total = float(c.sum())
    p = c / total if total > 0 else np.zeros_like(c)

    width, height = 6.4, 4.6
    fig = _new_figure(width, height)
    top = _title(fig, str(title))
    side = height - top - 0.2  # the pie's square, the legend to its right
    ax = fig.add_axes(_inches(fig, 0.3, 0.1, side, side), label="pie")
    if total > 0:
        keep = np.flatnonzero(c > 0)
        ax.pie(
            p[keep],
            colors=[colours[i] for i in keep],
            startangle=90,
            counterclock=False,
            autopct=lambda pct: f"{pct:.0f} %" if pct >= 4 else "",
            pctdistance=0.72,
            wedgeprops={"edgecolor": "white", "linewidth": 1.0},
        )
    else:
        ax.add_patch(Circle((0.0, 0.0), 1.0, fill=False, edgecolor="#999999", linewidth=1.5))
        ax.text(0.0, 0.0, "no face visible", ha="center", va="center", color="#555555")
        ax.set_xlim(-1.1, 1.1)
        ax.set_ylim(-1.1, 1.1)
        ax.set_aspect("equal")
        ax.set_axis_off()
    handles = [
        Patch(facecolor=colour, label=f"{name} {_percent(share)}")
        for name, share, colour in zip(names, p, colours, strict=True)
    ]
    ax.legend(handles=handles, loc="center left", bbox_to_anchor=(1.05, 0.5), frameon=False)
    return fig


def _occlusion_heatmap_figure(
    *, title: str, track_labels: Sequence[str], frames: np.ndarray, occlusion: np.ndarray
) -> Figure:
    labels = _names(track_labels, "track_labels", unique=False)
    if not labels:
        raise InputError("track_labels is empty")
    fr = _frames(frames, "frames")
    occ = _values(
        "occlusion", occlusion, (len(labels), fr.size), "(K, T)", 0.0, 100.0, allow_nan=True
    )

    fig = _new_figure(min(14.0, max(6.5, 3.0 + 0.3 * fr.size)),
                      min(20.0, max(3.0, 1.6 + 0.28 * len(labels))))
    rows = _tick_indices(len(labels), 40)
    shown = [labels[i] for i in rows]
    ax, cax = _heatmap_axes(fig, str(title), _text_width(shown) + 0.55, label="occlusion")
    im = ax.imshow(
        occ,
        aspect="auto",
        interpolation="none",
        cmap=_cmap(OCCLUSION_CMAP, bad=ABSENT_GREY),
        vmin=0.0,
        vmax=100.0,
    )
    ax.set_yticks(rows, shown)
    ax.set_ylabel("track")
    _frame_ticks(ax, fr)
    ax.set_xlabel("frame (grey: track absent)")
    fig.colorbar(im, cax=cax, label="occlusion %")
    return fig


# ----------------------------------------------------------------------------- drawing helpers


def _new_figure(width: float, height: float) -> Figure:
    # Every figure is laid out by hand, in inches: a layout engine measures every text and
    # axis again at each draw, which costs a quarter of the drawing.
    fig = Figure(figsize=(width, height), dpi=DPI, facecolor="white")
    FigureCanvasAgg(fig)
    return fig


def _inches(fig: Figure, left: float, bottom: float, width: float,
            height: float) -> tuple[float, float, float, float]:
    """A rectangle given in inches from the lower left, in figure fractions."""
    w, h = fig.get_size_inches()
    return left / w, bottom / h, width / w, height / h


def _text_width(texts: Iterable[str], *, size: float = 10.0, weight: str = "normal") -> float:
    """Inches of the widest of ``texts`` in the default font, for a margin."""
    prop = FontProperties(size=size, weight=weight)
    return max((text_to_path.get_text_width_height_descent(t, prop, ismath=False)[0]
                for t in texts), default=0.0) / 72.0


def _title(fig: Figure, title: str) -> float:
    """Centre ``title`` at the top of ``fig``; returns the inches it takes."""
    height = fig.get_size_inches()[1]
    fig.suptitle(title, y=1.0 - 0.08 / height, va="top")
    return 0.2 + 0.22 * (1 + title.count("\n"))


def _heatmap_axes(fig: Figure, title: str, left: float, *, label: str):
    """The axes of a heatmap ``left`` inches in (its tick labels), its colour bar at the right,
    the title above and the frame axis below."""
    width, height = fig.get_size_inches()
    top, bottom, bar, gap, right = _title(fig, title), 0.62, 0.15, 0.2, 0.75
    tall = height - top - bottom
    ax = fig.add_axes(_inches(fig, left, bottom, width - left - gap - bar - right, tall),
                      label=label)
    return ax, fig.add_axes(_inches(fig, width - right - bar, bottom, bar, tall))


def _outputs(out: Path) -> tuple[Path, Path]:
    out = Path(out)
    if out.suffix.lower() in (".png", ".pdf"):
        raise InputError(f"output {out} must be given without a suffix; .png and .pdf are added")
    return out.parent / f"{out.name}.png", out.parent / f"{out.name}.pdf"


def _save(fig: Figure, paths: tuple[Path, Path]) -> list[Path]:
    png, pdf = paths
    png.parent.mkdir(parents=True, exist_ok=True)
    # No software/date stamps, so the same arrays give the same bytes.
    fig.savefig(png, format="png", dpi=DPI, metadata={"Software": None})
    fig.savefig(pdf, format="pdf", metadata={"CreationDate": None})
    return [png, pdf]


def _cmap(name: str, *, bad: str) -> Colormap:
    return colormaps[name].with_extremes(bad=bad)  # a copy: the registered map stays untouched


def _tick_indices(n: int, most: int) -> np.ndarray:
    if n <= most:
        return np.arange(n)
    ticks = MaxNLocator(nbins=most, integer=True, steps=[1, 2, 5, 10]).tick_values(0, n - 1)
    return ticks[(ticks >= 0) & (ticks <= n - 1)].astype(int)


def _frame_ticks(ax, frames: np.ndarray) -> None:
    # Columns are frame indices; labels are the actual frame numbers, which may have gaps.
    idx = _tick_indices(frames.size, 10)
    ax.set_xticks(idx, [str(int(frames[i])) for i in idx])


def _at_size(crop: np.ndarray, width_px: float, height_px: float) -> np.ndarray:
    """``crop`` (H, W, 3) resampled to the pixels it covers in the PNG: drawn unsampled, the
    PNG copies it and the PDF embeds it as is, instead of matplotlib resampling it for each
    (a third of a filmstrip's drawing). Lanczos when shrinking; nearest when enlarging, so
    a small crop shows its own pixels."""
    size = (max(1, round(width_px)), max(1, round(height_px)))
    if size == (crop.shape[1], crop.shape[0]):
        return crop
    smaller = size[0] < crop.shape[1]
    resample = Image.Resampling.LANCZOS if smaller else Image.Resampling.NEAREST
    return np.asarray(Image.fromarray(crop).resize(size, resample))


def _ink(fill) -> str:
    r, g, b = to_rgb(fill)
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def _percent(share: float) -> str:
    if 0 < share < 0.005:
        return "<1 %"
    return f"{100 * share:.0f} %"


# ----------------------------------------------------------------------------- validation


def _names(
    values: Iterable[str], what: str, *, allowed: Sequence[str] | None = None, unique: bool = True
) -> tuple[str, ...]:
    if isinstance(values, str) or not isinstance(values, Iterable):
        raise InputError(f"{what} must be a sequence of names, not {type(values).__name__}")
    names = tuple(values)
    for name in names:
        if not isinstance(name, str) or not name:
            raise InputError(f"{what}: {name!r} is not a non-empty string")
    if unique and len(set(names)) != len(names):
        raise InputError(f"{what} has duplicate names: {list(names)}")
    if allowed is not None:
        unknown = [n for n in names if n not in allowed]
        if unknown:
            raise InputError(f"{what} names unknown faces {unknown}; faces are {list(allowed)}")
    return names


def _faces(faces: Sequence[str]) -> tuple[str, ...]:
    names = _names(faces, "faces")
    if not names:
        raise InputError("faces is empty")
    return names


def _frames(frames: np.ndarray, what: str, *, allow_empty: bool = False) -> np.ndarray:
    a = np.asarray(frames)
    if a.ndim != 1:
        raise InputError(f"{what} must have shape (T,), got {a.shape}")
    if a.size == 0:
        if not allow_empty:
            raise InputError(f"{what} is empty")
        return a.astype(np.int64)
    if a.dtype.kind not in "iu":
        raise InputError(f"{what} must be integer frame numbers, got dtype {a.dtype}")
    a = a.astype(np.int64)
    if np.any(np.diff(a) <= 0):
        raise InputError(f"{what} must be strictly increasing")
    return a


def _values(
    what: str,
    values: np.ndarray,
    shape: tuple[int, ...],
    symbol: str,
    lo: float,
    hi: float,
    *,
    allow_nan: bool,
) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what} is not an array of numbers") from None
    if a.shape != shape:
        raise InputError(f"{what} has shape {a.shape}, expected {symbol} = {shape}")
    nan = np.isnan(a)
    if np.isinf(a).any() or (nan.any() and not allow_nan):
        allowed = "finite or NaN" if allow_nan else "finite"
        raise InputError(f"{what} values must be {allowed}")
    seen = a[~nan]
    if seen.size and (seen.min() < lo or seen.max() > hi):
        raise InputError(
            f"{what} values must lie in [{lo:g}, {hi:g}], got {seen.min():g}..{seen.max():g}"
        )
    return a


def _dominant(dominant: np.ndarray, shape: tuple[int, ...], n_faces: int) -> np.ndarray:
    d = np.asarray(dominant)
    if d.shape != shape:
        raise InputError(f"timeline_dominant has shape {d.shape}, expected (T,) = {shape}")
    if d.size == 0:
        return d.astype(np.int64)
    if d.dtype.kind not in "iu":
        raise InputError(f"timeline_dominant must be integer face indices, got dtype {d.dtype}")
    if d.min() < -1 or d.max() >= n_faces:
        raise InputError(
            f"timeline_dominant must index the {n_faces} faces or be -1, "
            f"got {d.min()}..{d.max()}"
        )
    return d.astype(np.int64)


def _by_face(value: Any, names: tuple[str, ...], what: str, shape: str) -> None:
    """Refuse ``value`` unless it maps some of ``names`` to lists of ``shape`` items."""
    if not isinstance(value, Mapping):
        raise InputError(f"{what} must map face names to {shape} lists")
    unknown = [k for k in value if k not in names]
    if unknown:
        raise InputError(f"{what} given for unknown faces {unknown}; faces are {list(names)}")


def _frame_q(where: str, frame: Any, q: Any) -> tuple[int, float]:
    """An exemplar's frame and Q, checked."""
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
        raise InputError(f"{where}: frame must be an integer, got {frame!r}")
    try:
        q = float(q)
    except (TypeError, ValueError):
        raise InputError(f"{where}: Q must be a number, got {q!r}") from None
    if not 0.0 <= q <= 1.0:  # also rejects NaN
        raise InputError(f"{where}: Q must lie in [0, 1], got {q!r}")
    return int(frame), q


def _elsewhere(
    names: tuple[str, ...],
    rows: list[list[tuple[int, float, np.ndarray]]],
    elsewhere: Mapping[str, Sequence[tuple[int, float, str]]],
) -> list[list[tuple[int, float, str]]]:
    _by_face(elsewhere, names, "elsewhere", "(frame, Q, face)")
    shown = {(name, frame) for name, row in zip(names, rows, strict=True) for frame, _, _ in row}
    out = []
    for name in names:
        refs = []
        for k, item in enumerate(elsewhere.get(name, ())):
            try:
                frame, q, under = item
            except (TypeError, ValueError):
                raise InputError(f"elsewhere {k} of face {name!r} is not (frame, Q, face)"
                                 ) from None
            where = f"elsewhere {k} of face {name!r}"
            frame, q = _frame_q(where, frame, q)
            if under == name or (under, frame) not in shown:
                raise InputError(f"{where}: no other face's row shows frame {frame} under "
                                 f"{under!r}")
            refs.append((frame, q, str(under)))
        out.append(refs)
    return out


def _exemplars(
    names: tuple[str, ...], exemplars: Mapping[str, Sequence[tuple[int, float, np.ndarray]]]
) -> list[list[tuple[int, float, np.ndarray]]]:
    _by_face(exemplars, names, "exemplars", "(frame, Q, crop)")
    rows = []
    for name in names:
        row = []
        for k, item in enumerate(exemplars.get(name, ())):
            try:
                frame, q, crop = item
            except (TypeError, ValueError):
                raise InputError(f"exemplar {k} of face {name!r} is not (frame, Q, crop)") from None
            where = f"exemplar {k} of face {name!r}"
            frame, q = _frame_q(where, frame, q)
            crop = np.asarray(crop)
            if (crop.ndim != 3 or crop.shape[2] != 3 or 0 in crop.shape[:2]
                    or crop.dtype != np.uint8):
                raise InputError(
                    f"{where}: crop must be an HxWx3 uint8 RGB image, "
                    f"got shape {crop.shape} dtype {crop.dtype}"
                )
            row.append((frame, q, crop))
        rows.append(row)
    return rows
