"""WildLIFT-V's pictures: both files written, and the pixels and words where they should be."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.colors import to_rgb
from matplotlib.image import imread
from matplotlib.patches import Wedge
from matplotlib.text import Text

from wildlift.errors import InputError
from wildlift.viewpoint import plots

FACES = ("front", "back", "left", "right", "top")
NAN = np.nan
TOL = 2 / 255


def _crop(h, w, value=128):
    return np.full((h, w, 3), value, dtype=np.uint8)


def _film_kwargs(**over):
    kwargs = dict(
        title="track 7 zebra",
        faces=FACES,
        exemplars={
            "left": [(3, 0.634, _crop(40, 60)), (9, 0.5, _crop(80, 20)), (12, 0.25, _crop(10, 90))],
            "top": [(5, 0.9, _crop(30, 30, 200))],
            "right": [],
        },
        timeline_frames=np.array([0, 1, 2, 5, 6, 10]),
        timeline_dominant=np.array([-1, 2, 2, 4, 3, -1]),
        missing=["front", "back"],
    )
    kwargs.update(over)
    return kwargs


def _heat_kwargs(**over):
    quality = np.linspace(0.0, 1.0, 20).reshape(4, 5)
    quality[2, 1] = NAN  # frame index 2 (frame 7), face "back"
    kwargs = dict(title="quality", faces=FACES, frames=np.array([3, 4, 7, 20]), quality=quality)
    kwargs.update(over)
    return kwargs


def _box_kwargs(**over):
    kwargs = dict(title="box", faces=FACES, quality=np.array([NAN, NAN, NAN, NAN, 1.0]))
    kwargs.update(over)
    return kwargs


def _pie_kwargs(**over):
    kwargs = dict(title="cover", faces=FACES, coverage=np.array([0.5, 0.0, 0.25, 0.25, 1.0]))
    kwargs.update(over)
    return kwargs


def _occ_kwargs(**over):
    occlusion = np.array([[0.0, 50.0, NAN], [100.0, NAN, 25.0]])
    kwargs = dict(title="occ", track_labels=["t1", "t2"], frames=np.array([10, 11, 30]),
                  occlusion=occlusion)
    kwargs.update(over)
    return kwargs


PICTURES = {
    "filmstrip": (plots.filmstrip, _film_kwargs),
    "quality_heatmap": (plots.quality_heatmap, _heat_kwargs),
    "unfolded_box": (plots.unfolded_box, _box_kwargs),
    "coverage_pie": (plots.coverage_pie, _pie_kwargs),
    "occlusion_heatmap": (plots.occlusion_heatmap, _occ_kwargs),
}


def _pixel(image, fig, ax, x, y):
    """RGB of the saved PNG ``image`` at data point (x, y) of ``ax`` in the drawn ``fig``."""
    px, py = ax.transData.transform((x, y))
    return image[int(fig.bbox.height - py), int(px), :3]


def _drawn(fig):
    fig.canvas.draw()
    return fig


def _axes(fig, label):
    (ax,) = [a for a in fig.axes if a.get_label() == label]
    return ax


def _texts(fig):
    return [t.get_text() for t in fig.findobj(Text)]


def _is_grey(rgb):
    return np.ptp(rgb) < 0.02 and 0.3 < rgb[0] < 0.95


@pytest.mark.parametrize("name", PICTURES)
def test_each_picture_writes_a_png_and_a_pdf(tmp_path, name):
    draw, kwargs = PICTURES[name]
    out = tmp_path / "deep" / "er" / name
    paths = draw(out, **kwargs())
    assert paths == [out.parent / f"{name}.png", out.parent / f"{name}.pdf"]
    image = imread(paths[0])
    assert image.ndim == 3 and 200 <= image.shape[0] <= 3000 and 300 <= image.shape[1] <= 3000
    assert paths[1].read_bytes().startswith(b"%PDF")


def test_png_is_110_dpi_at_the_figure_size(tmp_path):
    png, _ = plots.unfolded_box(tmp_path / "box", **_box_kwargs())
    fig = plots._unfolded_box_figure(**_box_kwargs())
    width, height = fig.get_size_inches() * 110
    assert imread(png).shape[:2] == (round(height), round(width))


def test_same_arrays_give_the_same_bytes(tmp_path):
    a = plots.coverage_pie(tmp_path / "a", **_pie_kwargs())
    b = plots.coverage_pie(tmp_path / "b", **_pie_kwargs())
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]


def test_pictures_drawn_in_threads_match_one_drawn_alone(tmp_path):
    alone = plots.unfolded_box(tmp_path / "alone", **_box_kwargs())[0].read_bytes()
    pngs: list[Path] = []
    threads = [
        threading.Thread(target=lambda k=k: pngs.append(
            plots.unfolded_box(tmp_path / f"t{k}", **_box_kwargs())[0]))
        for k in range(4)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(pngs) == 4 and all(p.read_bytes() == alone for p in pngs)


@pytest.mark.parametrize("suffix", [".png", ".pdf"])
def test_out_with_a_suffix_is_refused(tmp_path, suffix):
    with pytest.raises(InputError, match="without a suffix"):
        plots.coverage_pie(tmp_path / f"pie{suffix}", **_pie_kwargs())


# ----------------------------------------------------------------------------- unfolded box


def _cell_corner_pixel(image, fig, ax, cell):
    # Off the cell's centre (where its words are) and inside its coloured border.
    x, y = cell
    return _pixel(image, fig, ax, x + 0.25, y + 0.22)


def test_unfolded_box_top_in_the_centre_at_full_quality_and_unseen_faces_grey(tmp_path):
    png, _ = plots.unfolded_box(tmp_path / "box", **_box_kwargs())
    image = imread(png)
    fig = _drawn(plots._unfolded_box_figure(**_box_kwargs()))
    ax = _axes(fig, "net")
    full = np.array(colormaps["viridis"](1.0)[:3])
    assert np.allclose(_cell_corner_pixel(image, fig, ax, (1, 1)), full, atol=TOL)
    for cell in [(1, 2), (1, 0), (0, 1), (2, 1)]:
        assert _is_grey(_cell_corner_pixel(image, fig, ax, cell)), cell
    assert "N/A" in " ".join(_texts(fig)) and "Q 1.00" in " ".join(_texts(fig))


def test_unfolded_box_front_is_up_and_left_is_on_the_left(tmp_path):
    quality = np.array([0.5, NAN, 0.0, NAN, NAN])
    png, _ = plots.unfolded_box(tmp_path / "box", **_box_kwargs(quality=quality))
    image = imread(png)
    fig = _drawn(plots._unfolded_box_figure(**_box_kwargs(quality=quality)))
    ax = _axes(fig, "net")
    viridis = colormaps["viridis"]
    assert np.allclose(_cell_corner_pixel(image, fig, ax, (1, 2)), viridis(0.5)[:3], atol=TOL)
    assert np.allclose(_cell_corner_pixel(image, fig, ax, (0, 1)), viridis(0.0)[:3], atol=TOL)
    for cell in [(1, 1), (1, 0), (2, 1)]:
        assert _is_grey(_cell_corner_pixel(image, fig, ax, cell)), cell
    # Pixel positions really are up and left, not just data coordinates.
    up = ax.transData.transform((1.5, 2.5))
    left = ax.transData.transform((0.5, 1.5))
    centre = ax.transData.transform((1.5, 1.5))
    assert up[1] > centre[1] and left[0] < centre[0]


def test_unfolded_box_writes_each_face_with_its_quality():
    quality = np.array([0.634, NAN, 0.2, 0.9, 1.0])
    texts = _texts(plots._unfolded_box_figure(**_box_kwargs(quality=quality)))
    assert "front\nQ 0.63" in texts and "back\nN/A" in texts and "top\nQ 1.00" in texts


# ----------------------------------------------------------------------------- heatmaps


def test_quality_heatmap_draws_nan_black_in_its_cell(tmp_path):
    kwargs = _heat_kwargs()
    png, _ = plots.quality_heatmap(tmp_path / "heat", **kwargs)
    image = imread(png)
    fig = _drawn(plots._quality_heatmap_figure(**kwargs))
    ax = _axes(fig, "quality")
    # Faces are rows (y) and frames columns (x).
    assert np.allclose(_pixel(image, fig, ax, 2, 1), 0.0, atol=TOL)
    for t, f in [(2, 0), (1, 1), (3, 1), (2, 2)]:
        expected = colormaps["viridis"](kwargs["quality"][t, f])[:3]
        assert np.allclose(_pixel(image, fig, ax, t, f), expected, atol=TOL), (t, f)


def test_quality_heatmap_labels_ticks_with_the_actual_frame_numbers():
    fig = _drawn(plots._quality_heatmap_figure(**_heat_kwargs()))
    ax = _axes(fig, "quality")
    assert [t.get_text() for t in ax.get_xticklabels()] == ["3", "4", "7", "20"]
    assert [t.get_text() for t in ax.get_yticklabels()] == list(FACES)
    assert fig.axes[1].get_ylabel() == "Q"


def test_long_non_contiguous_frames_get_few_ticks_each_an_actual_frame():
    frames = np.arange(0, 3000, 3)
    quality = np.full((frames.size, 5), 0.5)
    fig = _drawn(plots._quality_heatmap_figure(**_heat_kwargs(frames=frames, quality=quality)))
    labels = [t.get_text() for t in _axes(fig, "quality").get_xticklabels()]
    assert 2 <= len(labels) <= 12 and all(int(s) in set(frames) for s in labels)


def test_occlusion_heatmap_draws_absent_light_grey(tmp_path):
    kwargs = _occ_kwargs()
    png, _ = plots.occlusion_heatmap(tmp_path / "occ", **kwargs)
    image = imread(png)
    fig = _drawn(plots._occlusion_heatmap_figure(**kwargs))
    ax = _axes(fig, "occlusion")
    grey = np.array(to_rgb(plots.ABSENT_GREY))
    assert np.allclose(_pixel(image, fig, ax, 2, 0), grey, atol=TOL)
    assert np.allclose(_pixel(image, fig, ax, 1, 1), grey, atol=TOL)
    plasma = colormaps[plots.OCCLUSION_CMAP]
    assert np.allclose(_pixel(image, fig, ax, 1, 0), plasma(0.5)[:3], atol=TOL)
    assert np.allclose(_pixel(image, fig, ax, 0, 1), plasma(1.0)[:3], atol=TOL)
    assert [t.get_text() for t in ax.get_yticklabels()] == ["t1", "t2"]
    assert fig.axes[1].get_ylabel() == "occlusion %"


# ----------------------------------------------------------------------------- filmstrip


def test_filmstrip_names_the_missing_viewpoints_and_tells_unseen_from_unclear():
    texts = _texts(plots._filmstrip_figure(**_film_kwargs()))
    assert "track 7 zebra" in texts and "missing: front, back" in texts
    assert texts.count("not captured") == 2  # front and back, the missing faces
    assert texts.count("no clear frame") == 1  # right: seen, but no exemplar (empty list)
    assert "frame 3  Q 0.63" in texts and "frame 5  Q 0.90" in texts


def test_filmstrip_with_nothing_missing_says_so():
    texts = _texts(plots._filmstrip_figure(**_film_kwargs(missing=[])))
    assert "all viewpoints captured" in texts and not any(t.startswith("missing") for t in texts)


def _gid(fig, gid):
    (artist,) = fig.findobj(lambda a: a.get_gid() == gid)
    return artist


def _gids(fig, prefix):
    return [a.get_gid() for a in fig.findobj(lambda a: str(a.get_gid()).startswith(prefix))]


def test_filmstrip_rows_follow_faces_and_crops_keep_their_shape():
    kwargs = _film_kwargs()
    fig = _drawn(plots._filmstrip_figure(**kwargs))
    assert _gids(fig, "label:") == [f"label:{f}" for f in FACES] + ["label:timeline"]
    labels = [fig.bbox.height - _gid(fig, f"label:{f}").get_window_extent().y0 for f in FACES]
    assert labels == sorted(labels)  # top to bottom in face order
    for j, (_, _, crop) in enumerate(kwargs["exemplars"]["left"]):
        image = _gid(fig, f"crop:left:{j}")
        x0, x1, y1, y0 = image.get_extent()
        (px0, py0), (px1, py1) = image.axes.transData.transform([(x0, y0), (x1, y1)])
        assert abs(px1 - px0) / abs(py1 - py0) == pytest.approx(crop.shape[1] / crop.shape[0],
                                                                rel=0.02)
        # Resampled to the pixels it covers, so the PNG copies it one to one.
        height, width = image.get_array().shape[:2]
        assert (width, height) == (round(abs(px1 - px0)), round(abs(py1 - py0)))
    # Every crop lies in one axes, whatever the number of exemplars.
    assert len({_gid(fig, f"crop:left:{j}").axes for j in range(3)}) == 1
    assert sorted(a.get_label() for a in fig.axes) == ["crops", "timeline"]


def test_filmstrip_draws_a_frame_shown_elsewhere_once_and_says_where():
    kwargs = _film_kwargs(elsewhere={"right": [(5, 0.41, "top")], "front": [(3, 0.3, "left")]})
    fig = _drawn(plots._filmstrip_figure(**kwargs))
    texts = _texts(fig)
    assert "frame 5  Q 0.90\nalso right" in texts and "frame 3  Q 0.63\nalso front" in texts
    assert _gid(fig, "elsewhere:right:0").get_text() == "frame 5  Q 0.41\npicture in the\ntop row"
    assert _gid(fig, "elsewhere:front:0").get_text().endswith("left row")
    # No "not captured" cell for a face whose frame is drawn under another face.
    assert _gids(fig, "crop:front") == [] and texts.count("not captured") == 1  # back
    images = [a for a in fig.findobj(lambda a: str(a.get_gid()).startswith("crop:"))
              if hasattr(a, "get_array")]
    assert len(images) == 4  # three left, one top: frame 5 once


@pytest.mark.parametrize(("elsewhere", "match"), [
    ({"right": [(6, 0.4, "top")]}, "no other face's row shows frame 6"),
    ({"top": [(5, 0.4, "top")]}, "no other face's row"),
    ({"right": [(5, 1.5, "top")]}, r"\[0, 1\]"),
    ({"right": [(5, 0.4)]}, "not \\(frame, Q, face\\)"),
    ({"bottom": []}, "unknown faces"),
])
def test_filmstrip_refuses_a_reference_to_a_crop_it_does_not_draw(tmp_path, elsewhere, match):
    with pytest.raises(InputError, match=match):
        plots.filmstrip(tmp_path / "out" / "film", **_film_kwargs(elsewhere=elsewhere))
    assert not (tmp_path / "out").exists()


def test_filmstrip_explains_its_timeline():
    fig = _drawn(plots._filmstrip_figure(**_film_kwargs()))
    caption = _gid(fig, "timeline-caption").get_text()
    assert "one column per frame of the track" in caption
    assert "face seen best in that frame (the highest Q)" in caption
    assert "light grey: no face visible" in caption
    # Under the timeline, above the legend.
    timeline = _axes(fig, "timeline").get_window_extent()
    legend = fig.legends[0].get_window_extent()
    text = _gid(fig, "timeline-caption").get_window_extent()
    assert legend.y1 <= text.y0 and text.y1 <= timeline.y0


def test_filmstrip_timeline_colours_each_frame_by_its_dominant_face(tmp_path):
    kwargs = _film_kwargs()
    png, _ = plots.filmstrip(tmp_path / "film", **kwargs)
    image = imread(png)
    fig = _drawn(plots._filmstrip_figure(**kwargs))
    ax = _axes(fig, "timeline")
    for i, d in enumerate(kwargs["timeline_dominant"]):
        colour = plots.NONE_COLOUR if d < 0 else plots.FACE_COLOURS[FACES[d]]
        assert np.allclose(_pixel(image, fig, ax, i, 0.5), to_rgb(colour), atol=TOL), i
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "1", "2", "5", "6", "10"]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == [*FACES, "none visible"]


# ----------------------------------------------------------------------------- coverage pie


def test_coverage_pie_wedges_are_the_normalised_proportions():
    fig = plots._coverage_pie_figure(**_pie_kwargs())
    ax = _axes(fig, "pie")
    wedges = [p for p in ax.patches if isinstance(p, Wedge)]
    assert len(wedges) == 4  # "back" has no coverage and no wedge
    spans = [(w.theta2 - w.theta1) / 360 for w in wedges]
    assert spans == pytest.approx([0.5 / 2, 0.25 / 2, 0.25 / 2, 1.0 / 2])
    colours = [w.get_facecolor()[:3] for w in wedges]
    expected = [to_rgb(plots.FACE_COLOURS[f]) for f in ("front", "left", "right", "top")]
    assert np.allclose(colours, expected)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["front 25 %", "back 0 %", "left 12 %", "right 12 %", "top 50 %"]


def test_coverage_pie_with_nothing_seen_is_an_empty_circle():
    fig = plots._coverage_pie_figure(**_pie_kwargs(coverage=np.zeros(5)))
    ax = _axes(fig, "pie")
    assert not [p for p in ax.patches if isinstance(p, Wedge)]
    assert "no face visible" in _texts(fig)


# ----------------------------------------------------------------------------- colours


def test_face_colours_are_distinct_and_the_same_in_every_picture():
    assert set(plots.FACE_COLOURS) == set(FACES)
    assert len(set(plots.FACE_COLOURS.values())) == 5
    assert plots.face_colours(["top", "front"]) == [plots.FACE_COLOURS["top"],
                                                    plots.FACE_COLOURS["front"]]
    fig = plots._quality_heatmap_figure(**_heat_kwargs())
    ticks = _axes(fig, "quality").get_yticklabels()
    assert [to_rgb(t.get_color()) for t in ticks] == [to_rgb(plots.FACE_COLOURS[f]) for f in FACES]


# ----------------------------------------------------------------------------- bad input

BAD = [
    ("quality_heatmap", dict(quality=np.zeros((5, 4))), "shape"),
    ("quality_heatmap", dict(quality=np.full((4, 5), 1.5)), r"\[0, 1\]"),
    ("quality_heatmap", dict(quality=np.full((4, 5), np.inf)), "finite"),
    ("quality_heatmap", dict(frames=np.array([[3, 4, 7, 20]])), "shape"),
    ("quality_heatmap", dict(frames=np.array([3, 7, 4, 20])), "increasing"),
    ("quality_heatmap", dict(frames=np.array([3.0, 4.0, 7.0, 20.0])), "integer"),
    ("quality_heatmap", dict(faces="front"), "sequence"),
    ("quality_heatmap", dict(faces=("front", "front", "left", "right", "top")), "duplicate"),
    ("unfolded_box", dict(quality=np.zeros(4)), "shape"),
    ("unfolded_box", dict(faces=("front", "back", "left", "right", "bottom")), "no cell"),
    ("coverage_pie", dict(coverage=np.array([NAN, 0, 0, 0, 1.0])), "finite"),
    ("coverage_pie", dict(coverage=np.array([-0.1, 0, 0, 0, 1.0])), r"\[0, 1\]"),
    ("occlusion_heatmap", dict(occlusion=np.zeros((3, 2))), "shape"),
    ("occlusion_heatmap", dict(occlusion=np.full((2, 3), 150.0)), r"\[0, 100\]"),
    ("occlusion_heatmap", dict(track_labels=[]), "empty"),
    ("filmstrip", dict(timeline_dominant=np.array([-1, 2, 2, 4, 5, -1])), "index"),
    ("filmstrip", dict(timeline_dominant=np.array([-1, 2])), "shape"),
    ("filmstrip", dict(exemplars={"left": [(3, 0.5, np.zeros((4, 4), np.uint8))]}), "HxWx3"),
    ("filmstrip", dict(exemplars={"left": [(3, 0.5, np.zeros((4, 4, 3)))]}), "uint8"),
    ("filmstrip", dict(exemplars={"left": [(3, 1.2, _crop(4, 4))]}), r"\[0, 1\]"),
    ("filmstrip", dict(exemplars={"left": [(3, 0.5)]}), "not \\(frame, Q, crop\\)"),
    ("filmstrip", dict(exemplars={"bottom": []}), "unknown faces"),
    ("filmstrip", dict(missing=["bottom"]), "unknown faces"),
]


@pytest.mark.parametrize(("name", "over", "match"), BAD, ids=[f"{b[0]}-{b[2]}" for b in BAD])
def test_bad_input_is_refused_in_one_line_before_anything_is_written(tmp_path, name, over, match):
    draw, kwargs = PICTURES[name]
    with pytest.raises(InputError, match=match) as caught:
        draw(tmp_path / "out" / name, **kwargs(**over))
    assert "\n" not in str(caught.value)
    assert not (tmp_path / "out").exists()
