"""Per-frame ground truth, measured on the rendered scene rather than on any box model.

Masks, areas and occluders come from the renderer's z-buffer; face occlusion casts rays
from the camera to an 8 x 8 grid on each face of the true box and tests them against
the real bodies of the other animals (their ellipsoids) and the plants, which is what a
ray-vs-box occlusion estimate (WildLIFT-V) should approach.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from wildlift.geometry import FACE_AXES, FACES, OrientedBoxes, invert_pose
from wildlift.io.rle import encode_labels
from wildlift.sim.render import (
    ANIMAL_BASE,
    LABEL_GROUND,
    VEGETATION_BASE,
    RenderedFrame,
    segment_blocked,
)
from wildlift.sim.scenarios import Scene
from wildlift.sim.scene import Ellipsoids

FACE_GRID = 8  # samples per face side, as in the paper's occlusion test

_F64, _I64, _STR, _BOOL = pa.float64(), pa.int64(), pa.string(), pa.bool_()

TABLES: dict[str, tuple[str, list[tuple[str, pa.DataType, str]]]] = {
    "cameras": ("one row per frame", [
        ("frame", _I64, "video frame index, from 0"),
        ("t", _F64, "seconds from the first frame"),
        ("cam2world", pa.list_(_F64, 16), "4x4 camera-to-world, row-major; OpenCV camera "
         "(x right, y down, z forward), world x east, y north, z up, metres"),
        ("K", pa.list_(_F64, 9), "3x3 intrinsics at video resolution, row-major; integer "
         "pixel coordinates are pixel centres"),
        ("gimbal_yaw", _F64, "degrees clockwise from north (as the SRT, unrounded)"),
        ("gimbal_pitch", _F64, "degrees, positive up, -90 = nadir"),
        ("gimbal_roll", _F64, "degrees, positive when the right side goes down"),
        ("focal_mm", _F64, "35 mm-equivalent focal length, zoom included"),
        ("zoom", _F64, "digital zoom ratio"),
        ("lat", _F64, "degrees"), ("lon", _F64, "degrees"),
        ("rel_alt", _F64, "metres above the take-off point"),
        ("abs_alt", _F64, "metres above sea level"),
    ]),
    "animals": ("one row per frame and animal, in view or not", [
        ("frame", _I64, "video frame index"),
        ("track_id", _I64, "identity of the animal, from 1"),
        ("species", _STR, "rhino, elephant, zebra or giraffe"),
        ("cx", _F64, "box centre x, world metres"), ("cy", _F64, "box centre y"),
        ("cz", _F64, "box centre z"),
        ("l", _F64, "box length along the body's front axis (box x), metres"),
        ("w", _F64, "box width along the body's left axis (box y)"),
        ("h", _F64, "box height along the body's up axis (box z)"),
        ("qw", _F64, "box rotation (box to world), quaternion w"), ("qx", _F64, "x"),
        ("qy", _F64, "y"), ("qz", _F64, "z"),
        ("speed", _F64, "ground speed, m/s"),
        ("in_view", _BOOL, "at least one pixel of the animal is visible"),
        ("pixels", _I64, "visible pixels"),
        ("amodal_pixels", _I64, "pixels the animal covers in the image with nothing in front"),
        ("visible_fraction", _F64, "pixels / amodal_pixels (0 when out of view)"),
        ("truncated", _F64, "share of the box's face samples outside the image"),
        ("grazing", _F64, "0 = head up, 1 = head down grazing"),
    ]),
    "masks": ("one row per frame and visible animal", [
        ("frame", _I64, "video frame index"), ("track_id", _I64, "animal"),
        ("species", _STR, "species"),
        ("height", _I64, "mask rows"), ("width", _I64, "mask columns"),
        ("counts", _STR, "COCO RLE (compressed counts string) of the visible pixels"),
        ("area", _I64, "visible pixels"), ("amodal_area", _I64, "pixels with nothing in front"),
        ("visible_fraction", _F64, "area / amodal_area"),
        ("x1", _F64, "bounding box, pixels (x2, y2 one past the last pixel)"),
        ("y1", _F64, ""), ("x2", _F64, ""), ("y2", _F64, ""),
    ]),
    "faces": ("one row per frame, animal and box face", [
        ("frame", _I64, "video frame index"), ("track_id", _I64, "animal"),
        ("face", _STR, "front (+x), back, left (+y), right, top (+z), bottom"),
        ("facing", _BOOL, "the face's outward normal points towards the camera"),
        ("cos_view", _F64, "cosine between the outward normal and the direction to the camera"),
        ("in_frame", _F64, "share of the face's 8x8 samples that project inside the image"),
        ("occluded_by_animals", _F64, "share of the facing, in-frame samples whose ray to the "
         "camera passes through another animal's body"),
        ("occluded_by_vegetation", _F64, "the same for plants"),
        ("visible_pixels", _I64, "visible pixels of the animal whose surface normal is "
         "closest to this face's axis"),
    ]),
    "parts": ("one row per frame, animal and body part (an ellipsoid; the union is the "
              "body the animals' boxes bound)", [
        ("frame", _I64, "video frame index"), ("track_id", _I64, "animal"),
        ("part", _I64, "index of the part in the species' plan"),
        ("cx", _F64, "ellipsoid centre x, world metres"), ("cy", _F64, "centre y"),
        ("cz", _F64, "centre z"),
        ("rotation", pa.list_(_F64, 9), "3x3 part axes to world, row-major"),
        ("a", _F64, "semi-axis along the part's x, metres"), ("b", _F64, "along y"),
        ("c", _F64, "along z"),
    ]),
    "occlusions": ("one row per frame, animal and occluder", [
        ("frame", _I64, "video frame index"), ("track_id", _I64, "the occluded animal"),
        ("occluder_kind", _STR, "animal, vegetation or terrain"),
        ("occluder_track_id", _I64, "the occluding animal (null unless occluder_kind is animal)"),
        ("pixels", _I64, "amodal pixels of the occluded animal covered by the occluder"),
        ("fraction", _F64, "pixels / amodal pixels of the occluded animal"),
    ]),
}
"""The ground-truth tables: name -> (grain, [(column, type, meaning)])."""


def table_schema(name: str) -> pa.Schema:
    return pa.schema([pa.field(c, t) for c, t, _ in TABLES[name][1]])


def tables_readme() -> str:
    """Markdown documentation of every ground-truth table, from `TABLES`."""
    lines = ["# Ground truth", "",
             "Written by the WildLIFT simulator. World frame: x east, y north, z up, metres; "
             "cameras OpenCV; quaternions wxyz.", ""]
    for name, (grain, columns) in TABLES.items():
        lines += [f"## {name}.parquet", "", f"{grain.capitalize()}.", "",
                  "| column | type | meaning |", "|---|---|---|"]
        lines += [f"| {c} | {t} | {m} |" for c, t, m in columns]
        lines.append("")
    lines += [
        "## Dense maps", "",
        "`depth/<frame>.npy`: float32 (H, W) camera z in metres, inf for sky. "
        "`instances/<frame>.png`: uint16 (H, W) labels: 0 sky, 1 ground, 100 + i plant i "
        "(`vegetation.parquet`), 1000 + track_id an animal.", "",
    ]
    return "\n".join(lines)


def add_row(table: dict[str, list], **row: object) -> None:
    """Append one row to a table kept as column lists."""
    for key, value in row.items():
        table.setdefault(key, []).append(value)


@dataclass
class TruthRows:
    """Column lists of the ground-truth tables, appended frame by frame."""

    animals: dict[str, list] = field(default_factory=dict)
    masks: dict[str, list] = field(default_factory=dict)
    faces: dict[str, list] = field(default_factory=dict)
    parts: dict[str, list] = field(default_factory=dict)
    occlusions: dict[str, list] = field(default_factory=dict)


def scene_boxes(scene: Scene, frame: int) -> OrientedBoxes:
    """The true box of every animal at ``frame``, in ``scene.animals`` order."""
    boxes = [animal.box(frame) for animal in scene.animals]
    return OrientedBoxes(
        np.array([b[0] for b in boxes]).reshape(-1, 3),
        np.array([b[1] for b in boxes]).reshape(-1, 3),
        np.array([b[2] for b in boxes]).reshape(-1, 4),
    )


def _occluder(label: int) -> tuple[str, int | None]:
    if label >= ANIMAL_BASE:
        return "animal", label - ANIMAL_BASE
    if label >= VEGETATION_BASE:
        return "vegetation", None
    if label == LABEL_GROUND:
        return "terrain", None
    return "sky", None


def _face_of_normals(normals_body: np.ndarray) -> np.ndarray:
    """Index into FACES (M,) of the box face each body-frame normal (M, 3) points through."""
    axis = np.argmax(np.abs(normals_body), axis=1)
    positive = normals_body[np.arange(len(axis)), axis] > 0
    lookup = {(a, s > 0): FACES.index(name) for name, (a, s) in FACE_AXES.items()}
    table = np.array([[lookup[(a, False)], lookup[(a, True)]] for a in range(3)])
    return table[axis, positive.astype(int)]


def frame_truth(scene: Scene, frame: int, rendered: RenderedFrame, posed: list[Ellipsoids],
                rows: TruthRows) -> dict[int, float]:
    """Append the ground truth of ``frame`` to ``rows``; returns each animal's visible
    fraction (track id -> share of its unoccluded pixels that are seen)."""
    flight = scene.flight
    width, height = flight.width, flight.height
    eye = flight.eye[frame]
    K = flight.K[frame]
    world2cam = invert_pose(flight.cam2world[frame])
    labels = rendered.labels
    boxes = scene_boxes(scene, frame)
    ids = [a.track_id for a in scene.animals]
    rles = encode_labels(labels, [ANIMAL_BASE + i for i in ids])
    counts = np.bincount(labels.ravel(), minlength=ANIMAL_BASE + max(ids, default=0) + 1)
    grid = boxes.face_grid(FACE_GRID)  # (N, 6, 64, 3)
    centers = boxes.face_centers()
    normals = boxes.face_normals()
    plants = scene.vegetation.shapes
    visible_fractions: dict[int, float] = {}

    for k, animal in enumerate(scene.animals):
        tid = animal.track_id
        visible = int(counts[ANIMAL_BASE + tid])
        rect, amodal_mask = rendered.amodal.get(tid, (None, None))
        amodal = int(amodal_mask.sum()) if amodal_mask is not None else 0
        fraction = visible / amodal if amodal else 0.0
        visible_fractions[tid] = fraction

        samples = grid[k].reshape(-1, 3)
        cam = samples @ world2cam[:3, :3].T + world2cam[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = cam[:, :2] / cam[:, 2:3] * np.diag(K)[:2] + K[:2, 2]
        inside = ((cam[:, 2] > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < width - 0.5)
                  & (uv[:, 1] >= -0.5) & (uv[:, 1] < height - 0.5))
        in_frame = inside.reshape(6, -1)

        body = posed[k]
        for part in range(len(body)):
            c, a = body.centers[part], body.semi_axes[part]
            add_row(rows.parts, frame=frame, track_id=tid, part=part, cx=c[0], cy=c[1],
                    cz=c[2], rotation=body.rotations[part].ravel().tolist(), a=a[0], b=a[1],
                    c=a[2])
        center, dims, quat = boxes.center[k], boxes.dims[k], boxes.quat_wxyz[k]
        speed = float(animal.speed[frame])
        add_row(
            rows.animals, frame=frame, track_id=tid, species=animal.species,
            cx=center[0], cy=center[1], cz=center[2], l=dims[0], w=dims[1], h=dims[2],
            qw=quat[0], qx=quat[1], qy=quat[2], qz=quat[3], speed=speed,
            in_view=visible > 0, pixels=visible, amodal_pixels=amodal, visible_fraction=fraction,
            truncated=1.0 - float(inside.mean()), grazing=float(animal.graze[frame]),
        )

        if visible:
            rle = rles[ANIMAL_BASE + tid]
            ys, xs = np.nonzero(labels == ANIMAL_BASE + tid)
            add_row(
                rows.masks, frame=frame, track_id=tid, species=animal.species,
                height=height, width=width, counts=rle["counts"], area=visible,
                amodal_area=amodal, visible_fraction=fraction,
                x1=float(xs.min()), y1=float(ys.min()), x2=float(xs.max() + 1),
                y2=float(ys.max() + 1),
            )
            # Which face each visible pixel shows: the box axis its surface normal is nearest.
            pix_normals = rendered.normals[ys, xs].astype(float) @ animal.body2world[frame]
            per_face = np.bincount(_face_of_normals(pix_normals), minlength=6)
        else:
            per_face = np.zeros(6, dtype=int)

        if amodal:
            rows_slice, cols_slice = rect
            covered = labels[rows_slice, cols_slice][amodal_mask]
            covered = covered[covered != ANIMAL_BASE + tid]
            occluders, n_pixels = np.unique(covered, return_counts=True)
            grouped: dict[tuple[str, int | None], int] = {}
            for label, n in zip(occluders.tolist(), n_pixels.tolist(), strict=True):
                key = _occluder(label)
                grouped[key] = grouped.get(key, 0) + n
            ordered = sorted(grouped.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0))
            for (kind, other), n in ordered:
                if kind == "sky":
                    continue
                add_row(rows.occlusions, frame=frame, track_id=tid, occluder_kind=kind,
                               occluder_track_id=other, pixels=n, fraction=n / amodal)

        others = [shapes for j, shapes in enumerate(posed) if j != k]
        other_shapes = (
            Ellipsoids(np.concatenate([s.centers for s in others]),
                       np.concatenate([s.rotations for s in others]),
                       np.concatenate([s.semi_axes for s in others]),
                       np.concatenate([s.owner for s in others]))
            if others else None
        )
        to_eye = eye - centers[k]  # (6, 3)
        cos_view = np.sum(normals[k] * to_eye, axis=1) / np.linalg.norm(to_eye, axis=1)
        for f, face in enumerate(FACES):
            facing = bool(cos_view[f] > 0)
            test = in_frame[f] if facing else np.zeros(FACE_GRID * FACE_GRID, dtype=bool)
            points = grid[k, f][test]
            by_animals = (segment_blocked(eye, points, other_shapes).mean()
                          if other_shapes is not None and len(points) else 0.0)
            by_plants = segment_blocked(eye, points, plants).mean() if len(points) else 0.0
            add_row(
                rows.faces, frame=frame, track_id=tid, face=face, facing=facing,
                cos_view=float(cos_view[f]), in_frame=float(in_frame[f].mean()),
                occluded_by_animals=float(by_animals), occluded_by_vegetation=float(by_plants),
                visible_pixels=int(per_face[f]),
            )
    return visible_fractions
