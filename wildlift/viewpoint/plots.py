"""Pictures of WildLIFT-V's results: filmstrip, quality and occlusion heatmaps, unfolded box,
coverage pie, and an HTML index that ties them together.

Pure drawing over plain numpy arrays: nothing here reads a store or a file. Every figure is a
``matplotlib.figure.Figure`` on its own Agg canvas, never ``pyplot``, so no global state or GUI is
touched and pictures can be drawn from several threads at once. Each plotting function takes
``out`` without a suffix, writes ``out.png`` and ``out.pdf`` and returns ``[png, pdf]``.
"""

from __future__ import annotations

import html
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from urllib.parse import quote

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Colormap, Normalize, to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Patch, Rectangle
from matplotlib.ticker import MaxNLocator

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
_INLINE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".gif", ".svg"})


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
) -> list[Path]:
    """One row of exemplar crops per face, a dominant-face timeline, and the missing viewpoints.

    exemplars: face -> [(frame, Q in [0, 1], crop HxWx3 uint8 RGB)]; faces left out or with no
    exemplars get a grey "not captured" cell. timeline_frames (T,) int, strictly increasing;
    timeline_dominant (T,) int, an index into ``faces`` or -1 where no face is visible.
    """
    paths = _outputs(out)
    fig = _filmstrip_figure(
        title=title,
        faces=faces,
        exemplars=exemplars,
        timeline_frames=timeline_frames,
        timeline_dominant=timeline_dominant,
        missing=missing,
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


def write_index(
    directory: Path, *, title: str, sections: Sequence[tuple[str, Sequence[Path], str]]
) -> Path:
    """Write ``directory/index.html``: a self-contained page (no external assets, no script) with
    one section per (heading, image paths, caption). Paths (absolute, or relative to the working
    directory) are referenced relative to ``directory``; PNGs are shown inline, PDFs linked."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    base = directory.absolute()
    esc = html.escape
    body: list[str] = []
    for k, section in enumerate(sections):
        try:
            heading, paths, caption = section
        except (TypeError, ValueError):
            raise InputError(f"index section {k} is not (heading, paths, caption)") from None
        if isinstance(paths, (str, os.PathLike)):
            raise InputError(f"index section {k}: paths must be a sequence of paths, not one path")
        inline: list[str] = []
        links: list[str] = []
        for p in paths:
            p = Path(p)
            href = esc(quote(Path(os.path.relpath(p.absolute(), base)).as_posix()), quote=True)
            name = esc(p.name)
            if p.suffix.lower() in _INLINE_SUFFIXES:
                inline.append(f'<a href="{href}"><img src="{href}" alt="{name}"></a>')
            else:
                kind = esc(p.suffix.lstrip(".").upper() or "file")
                links.append(f'<a href="{href}">{name}</a> ({kind})')
        body.append("<section>")
        body.append(f"<h2>{esc(str(heading))}</h2>")
        if inline:
            body.append('<div class="images">' + "\n".join(inline) + "</div>")
        if links:
            body.append('<p class="links">' + " &middot; ".join(links) + "</p>")
        if caption:
            body.append(f'<p class="caption">{esc(str(caption))}</p>')
        body.append("</section>")
    page = "\n".join(
        [
            "<!DOCTYPE html>",
            '<html lang="en">',
            "<head>",
            '<meta charset="utf-8">',
            f"<title>{esc(str(title))}</title>",
            "<style>",
            "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;"
            "color:#222}",
            "section{margin-bottom:2.5em}",
            "img{max-width:100%;height:auto;border:1px solid #ddd;margin:0.25em 0}",
            ".caption{color:#555}",
            "</style>",
            "</head>",
            "<body>",
            f"<h1>{esc(str(title))}</h1>",
            *body,
            "</body>",
            "</html>",
            "",
        ]
    )
    index = directory / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


# ----------------------------------------------------------------------------- figures


def _filmstrip_figure(
    *,
    title: str,
    faces: Sequence[str],
    exemplars: Mapping[str, Sequence[tuple[int, float, np.ndarray]]],
    timeline_frames: np.ndarray,
    timeline_dominant: np.ndarray,
    missing: Sequence[str],
) -> Figure:
    names = _faces(faces)
    rows = _exemplars(names, exemplars)
    frames = _frames(timeline_frames, "timeline_frames", allow_empty=True)
    dominant = _dominant(timeline_dominant, frames.shape, len(names))
    gone = _names(missing, "missing", allowed=names)
    colours = face_colours(names)

    ncols = max(1, *(len(row) for row in rows))
    fig = _new_figure(max(6.5, 1.0 + 1.8 * ncols), 2.6 + 1.6 * len(names))
    fig.suptitle(str(title), fontweight="bold")
    grid = fig.add_gridspec(
        len(names) + 2,
        ncols + 1,
        height_ratios=[0.22] + [1.0] * len(names) + [0.35],
        width_ratios=[0.55] + [1.0] * ncols,
    )

    header = fig.add_subplot(grid[0, :], label="header")
    header.set_axis_off()
    note = "missing: " + ", ".join(gone) if gone else "all viewpoints captured"
    header.text(0.5, 0.5, note, ha="center", va="center", transform=header.transAxes)

    for i, (name, row, colour) in enumerate(zip(names, rows, colours, strict=True)):
        _row_label(fig.add_subplot(grid[i + 1, 0], label=f"label:{name}"), name, colour)
        if not row:
            ax = fig.add_subplot(grid[i + 1, 1], label=f"crop:{name}:none")
            ax.set_facecolor(NOT_SEEN_GREY)
            _no_ticks(ax)
            ax.text(0.5, 0.5, "not captured", ha="center", va="center", transform=ax.transAxes)
            continue
        for j, (frame, q, crop) in enumerate(row):
            ax = fig.add_subplot(grid[i + 1, j + 1], label=f"crop:{name}:{j}")
            ax.imshow(crop)  # aspect "equal": the crop keeps its shape, letterboxed in the cell
            _no_ticks(ax)
            for spine in ax.spines.values():
                spine.set_edgecolor(colour)
                spine.set_linewidth(2.0)
            ax.set_xlabel(f"frame {frame}  Q {q:.2f}", fontsize=8)

    _row_label(fig.add_subplot(grid[-1, 0], label="label:timeline"), "timeline", "#222222")
    ax = fig.add_subplot(grid[-1, 1:], label="timeline")
    ax.set_yticks([])
    if frames.size:
        # The last palette row is NONE_COLOUR, so dominant == -1 picks it by plain indexing.
        palette = np.array([to_rgb(c) for c in [*colours, NONE_COLOUR]])
        ax.imshow(
            palette[dominant][np.newaxis],
            aspect="auto",
            interpolation="nearest",
            extent=(-0.5, frames.size - 0.5, 0.0, 1.0),
        )
        _frame_ticks(ax, frames)
        ax.set_xlabel("frame", fontsize=8)
    else:
        ax.set_xticks([])
        ax.text(0.5, 0.5, "no frames", ha="center", va="center", transform=ax.transAxes)
    handles = [Patch(facecolor=c, label=n) for n, c in zip(names, colours, strict=True)]
    handles.append(Patch(facecolor=NONE_COLOUR, edgecolor="#999999", label="none visible"))
    fig.legend(
        handles=handles, loc="outside lower center", ncols=len(handles), frameon=False, fontsize=8
    )
    return fig


def _quality_heatmap_figure(
    *, title: str, faces: Sequence[str], frames: np.ndarray, quality: np.ndarray
) -> Figure:
    names = _faces(faces)
    fr = _frames(frames, "frames")
    q = _values("quality", quality, (fr.size, len(names)), "(T, F)", 0.0, 1.0, allow_nan=True)

    fig = _new_figure(min(14.0, max(6.5, 3.0 + 0.3 * fr.size)), max(2.8, 1.5 + 0.45 * len(names)))
    ax = fig.add_subplot(label="quality")
    im = ax.imshow(
        q.T,
        aspect="auto",
        interpolation="nearest",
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
    ax.set_title(str(title))
    fig.colorbar(im, ax=ax, label="Q")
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
    fig = _new_figure(5.8, 5.0)
    ax = fig.add_subplot(label="net")
    side = 1.0 - 2 * _NET_GAP  # the gap keeps neighbouring face-coloured borders apart
    for name, value, colour in zip(names, q, face_colours(names), strict=True):
        x, y = NET_CELLS[name]
        corner = (x + _NET_GAP, y + _NET_GAP)
        if np.isnan(value):
            fill = to_rgb(NOT_SEEN_GREY)
            cell = Rectangle(corner, side, side, facecolor=fill, edgecolor=colour, linewidth=3,
                             hatch="//", hatchcolor="#8C8C8C")
            text = f"{name}\nN/A"
        else:
            fill = cmap(norm(value))
            cell = Rectangle(corner, side, side, facecolor=fill, edgecolor=colour, linewidth=3)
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
    ax.set_title(str(title))
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="Q", shrink=0.8)
    return fig


def _coverage_pie_figure(*, title: str, faces: Sequence[str], coverage: np.ndarray) -> Figure:
    names = _faces(faces)
    c = _values("coverage", coverage, (len(names),), "(F,)", 0.0, 1.0, allow_nan=False)
    colours = face_colours(names)
    total = float(c.sum())
    p = c / total if total > 0 else np.zeros_like(c)

    fig = _new_figure(6.4, 4.6)
    ax = fig.add_subplot(label="pie")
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
    ax.legend(handles=handles, loc="center left", bbox_to_anchor=(1.0, 0.5), frameon=False)
    ax.set_title(str(title))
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
    ax = fig.add_subplot(label="occlusion")
    im = ax.imshow(
        occ,
        aspect="auto",
        interpolation="nearest",
        cmap=_cmap(OCCLUSION_CMAP, bad=ABSENT_GREY),
        vmin=0.0,
        vmax=100.0,
    )
    rows = _tick_indices(len(labels), 40)
    ax.set_yticks(rows, [labels[i] for i in rows])
    ax.set_ylabel("track")
    _frame_ticks(ax, fr)
    ax.set_xlabel("frame (grey: track absent)")
    ax.set_title(str(title))
    fig.colorbar(im, ax=ax, label="occlusion %")
    return fig


# ----------------------------------------------------------------------------- drawing helpers


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained", facecolor="white")
    FigureCanvasAgg(fig)
    return fig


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


def _no_ticks(ax) -> None:
    ax.set_xticks([])
    ax.set_yticks([])


def _row_label(ax, text: str, colour: str) -> None:
    ax.set_axis_off()
    ax.text(1.0, 0.5, text, ha="right", va="center", color=colour, fontweight="bold",
            transform=ax.transAxes)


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


def _exemplars(
    names: tuple[str, ...], exemplars: Mapping[str, Sequence[tuple[int, float, np.ndarray]]]
) -> list[list[tuple[int, float, np.ndarray]]]:
    if not isinstance(exemplars, Mapping):
        raise InputError("exemplars must map face names to (frame, Q, crop) lists")
    unknown = [k for k in exemplars if k not in names]
    if unknown:
        raise InputError(f"exemplars given for unknown faces {unknown}; faces are {list(names)}")
    rows = []
    for name in names:
        row = []
        for k, item in enumerate(exemplars.get(name, ())):
            try:
                frame, q, crop = item
            except (TypeError, ValueError):
                raise InputError(f"exemplar {k} of face {name!r} is not (frame, Q, crop)") from None
            where = f"exemplar {k} of face {name!r}"
            if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)):
                raise InputError(f"{where}: frame must be an integer, got {frame!r}")
            try:
                q = float(q)
            except (TypeError, ValueError):
                raise InputError(f"{where}: Q must be a number, got {q!r}") from None
            if not 0.0 <= q <= 1.0:  # also rejects NaN
                raise InputError(f"{where}: Q must lie in [0, 1], got {q!r}")
            crop = np.asarray(crop)
            if (crop.ndim != 3 or crop.shape[2] != 3 or 0 in crop.shape[:2]
                    or crop.dtype != np.uint8):
                raise InputError(
                    f"{where}: crop must be an HxWx3 uint8 RGB image, "
                    f"got shape {crop.shape} dtype {crop.dtype}"
                )
            row.append((int(frame), q, crop))
        rows.append(row)
    return rows
