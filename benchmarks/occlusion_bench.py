"""WildLIFT-V face-occlusion benchmark. Run: .venv/bin/python benchmarks/occlusion_bench.py

Random herd scenes: 7 zebra-sized boxes (about 2.5 x 0.7 x 1.4 m, random yaw) standing on
the ground within 15 m of each other, seen by an eye about 30 m away and 20 m up. Every
face but the bottom is tested on an 8 x 8 grid: 7 x 5 x 64 = 2240 rays a frame. Per frame,
interleaved (the order rotates), three implementations answer the same question, which
samples another box hides:

- ours: `wildlift.viewpoint.occlusion.face_occlusion` (broad phase, vectorised slabs);
- trimesh: per target box, its rays against the union mesh of the other boxes with
  trimesh's ray-triangle intersector (`ray_triangle_id`, what
  `RayMeshIntersector.intersects_id` runs; rtree is not installed, so a numpy bounds index
  stands in for the mesh's r-tree). Meshes and indexes are built outside the timer;
- loop: a straightforward per-ray Python loop over the other boxes with a slab test
  (the kind of code the paper's bound of < 0.1 s a frame describes); it stops at a ray's
  first blocking box and reports no occluder, so it does less than ours.

`run()` returns medians and bests in ms, speed ratios and the share of samples where the
answers differ. No files are written.
"""

from __future__ import annotations

import platform
import statistics
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import trimesh
from trimesh.ray.ray_triangle import ray_triangle_id

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wildlift.geometry import OrientedBoxes  # noqa: E402
from wildlift.machine import cpu_model  # noqa: E402
from wildlift.viewpoint.occlusion import face_occlusion  # noqa: E402

ANIMALS = 7
ZEBRA = np.array([2.5, 0.7, 1.4])  # length, width, height in m
GRID = 8
BOTTOM = 5
EPS = 1e-9



def herd(rng: np.random.Generator) -> tuple[np.ndarray, OrientedBoxes]:
    """An eye and 7 zebra boxes on the ground, all within 15 m of each other."""
    dims = ZEBRA * rng.uniform(0.85, 1.15, (ANIMALS, 1)) * rng.uniform(0.95, 1.05, (ANIMALS, 3))
    # Uniform in a disc of radius 7.5 m: any two centres at most 15 m apart.
    radius, angle = 7.5 * np.sqrt(rng.uniform(size=ANIMALS)), rng.uniform(0, 2 * np.pi, ANIMALS)
    center = np.c_[radius * np.cos(angle), radius * np.sin(angle), 0.5 * dims[:, 2]]
    yaw = rng.uniform(0, 2 * np.pi, ANIMALS)
    quat = np.c_[np.cos(yaw / 2), np.zeros((ANIMALS, 2)), np.sin(yaw / 2)]
    azimuth = rng.uniform(0, 2 * np.pi)
    reach, height = rng.uniform(25, 35), rng.uniform(15, 25)
    eye = np.array([reach * np.cos(azimuth), reach * np.sin(azimuth), height])
    return eye, OrientedBoxes(center, dims, quat)


class BoundsIndex:
    """The broad-phase index trimesh's ray code queries (`bounds`, `intersection`), in numpy:
    the triangles whose axis-aligned bounds overlap a query box."""

    def __init__(self, triangles: np.ndarray) -> None:
        self._lo, self._hi = triangles.min(axis=1), triangles.max(axis=1)
        self.bounds = np.r_[self._lo.min(axis=0), self._hi.max(axis=0)]

    def intersection(self, query) -> np.ndarray:
        query = np.asarray(query)
        return np.flatnonzero(((self._lo <= query[3:]) & (self._hi >= query[:3])).all(axis=1))


def ours_blocked(eye: np.ndarray, boxes: OrientedBoxes, test: np.ndarray) -> np.ndarray:
    """(N, 5, S) `face_occlusion`'s blocked samples of the tested faces (all but bottom)."""
    return face_occlusion(eye, boxes, test=test, n=GRID).blocked[:, :BOTTOM]


def trimesh_scene(boxes: OrientedBoxes) -> list[tuple[np.ndarray, np.ndarray, BoundsIndex]]:
    """Per target box: triangles, normals and index of the union mesh of the other boxes."""
    meshes = []
    for i in range(len(boxes)):
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = boxes.rotation[i], boxes.center[i]
        meshes.append(trimesh.creation.box(extents=boxes.dims[i], transform=pose))
    out = []
    for i in range(len(boxes)):
        union = trimesh.util.concatenate([m for j, m in enumerate(meshes) if j != i])
        triangles = np.ascontiguousarray(union.triangles)
        out.append((triangles, np.asarray(union.face_normals), BoundsIndex(triangles)))
    return out


def trimesh_blocked(eye: np.ndarray, targets: np.ndarray, prepared: list) -> np.ndarray:
    """(N, R) whether a surface of another box is hit before each target (N, R, 3)."""
    blocked = np.zeros(targets.shape[:2], bool)
    for i, (triangles, normals, index) in enumerate(prepared):
        offset = targets[i] - eye
        length = np.linalg.norm(offset, axis=1)
        _, ray, location = ray_triangle_id(
            triangles, np.broadcast_to(eye, offset.shape), offset / length[:, None],
            triangles_normal=normals, tree=index, multiple_hits=False,
        )  # fmt: skip
        if len(ray):
            blocked[i, ray] = np.linalg.norm(location - eye, axis=1) < length[ray]
    return blocked


def loop_blocked(eye: np.ndarray, boxes: OrientedBoxes, targets: np.ndarray) -> np.ndarray:
    """(N, R) the same question, one ray and one box at a time."""
    rotation, center, half = boxes.rotation, boxes.center, 0.5 * boxes.dims
    blocked = np.zeros(targets.shape[:2], bool)
    for i in range(targets.shape[0]):
        for r in range(targets.shape[1]):
            target = targets[i, r]
            for j in range(len(boxes)):
                if j == i:
                    continue
                origin = rotation[j].T @ (eye - center[j])
                direction = rotation[j].T @ (target - eye)
                t_enter, t_exit = EPS, 1.0 - EPS
                for k in range(3):
                    if direction[k] == 0.0:
                        if abs(origin[k]) > half[j, k]:
                            t_enter, t_exit = 1.0, 0.0
                            break
                        continue
                    t0 = (-half[j, k] - origin[k]) / direction[k]
                    t1 = (half[j, k] - origin[k]) / direction[k]
                    t_enter = max(t_enter, min(t0, t1))
                    t_exit = min(t_exit, max(t0, t1))
                if t_enter < t_exit:
                    blocked[i, r] = True
                    break
    return blocked


def _stats(times: list[float]) -> dict:
    return {"median_ms": 1e3 * statistics.median(times), "best_ms": 1e3 * min(times)}


def run(frames: int = 200, seed: int = 0) -> dict:
    """Time the three implementations on `frames` random herd scenes; see the module doc."""
    rng = np.random.default_rng(seed)
    test = np.ones((ANIMALS, 6), bool)
    test[:, BOTTOM] = False
    times: dict[str, list[float]] = {"ours": [], "trimesh": [], "loop": []}
    differ = {"trimesh": 0, "loop": 0}
    samples = hidden = 0
    face_occlusion(*herd(np.random.default_rng(seed + 1)), test=test, n=GRID)  # warm-up

    for frame in range(frames):
        eye, boxes = herd(rng)
        grid = boxes.face_grid(GRID)[:, :BOTTOM].reshape(ANIMALS, -1, 3)  # the tested faces
        prepared = trimesh_scene(boxes)
        runs = {
            "ours": partial(ours_blocked, eye, boxes, test),
            "trimesh": partial(trimesh_blocked, eye, grid, prepared),
            "loop": partial(loop_blocked, eye, boxes, grid),
        }
        answers = {}
        names = list(runs)
        for name in names[frame % 3 :] + names[: frame % 3]:  # rotate who goes first
            start = time.perf_counter()
            answers[name] = runs[name]()
            times[name].append(time.perf_counter() - start)
        mine = answers["ours"].reshape(ANIMALS, -1)
        for other in differ:
            differ[other] += int((mine != answers[other]).sum())
        samples += mine.size
        hidden += int(mine.sum())

    result = {
        "frames": frames,
        "rays_per_frame": ANIMALS * BOTTOM * GRID * GRID,
        "cpu": cpu_model(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "trimesh": trimesh.__version__,
        "occluded_share": hidden / samples,
    }
    for name, values in times.items():
        for key, value in _stats(values).items():
            result[f"{name}_{key}"] = value
    for other in ("trimesh", "loop"):
        result[f"{other}_over_ours_median"] = (
            result[f"{other}_median_ms"] / result["ours_median_ms"]
        )
        result[f"{other}_over_ours_best"] = result[f"{other}_best_ms"] / result["ours_best_ms"]
        result[f"disagree_share_{other}"] = differ[other] / samples
    return result


if __name__ == "__main__":
    print(run())
