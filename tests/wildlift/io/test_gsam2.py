from __future__ import annotations

import json

import numpy as np
import pytest

from wildlift.errors import InputError
from wildlift.io import gsam2, rle


def _results() -> gsam2.FrameResults:
    mask = np.zeros((36, 64), dtype=bool)
    mask[10:20, 5:30] = True
    det = gsam2.Detection("zebra", (5.0, 10.0, 30.0, 20.0), rle.encode(mask), 0.91)
    return gsam2.FrameResults("frames/000007.jpg", 64, 36, (det,))


def test_results_round_trip_in_the_demo_layout(tmp_path):
    path = tmp_path / gsam2.results_name("000007")
    gsam2.write_results(path, _results())
    document = json.loads(path.read_text())
    assert set(document) == {"image_path", "annotations", "box_format", "img_width",
                             "img_height"}
    assert set(document["annotations"][0]) == {"class_name", "bbox", "segmentation", "score"}
    back = gsam2.read_results(path)
    assert back == _results()
    assert back.detections[0].mask().sum() == 250
    assert gsam2.result_files(tmp_path) == [(7, path)]


def test_a_score_written_as_a_list_is_read(tmp_path):
    path = tmp_path / "a_results.json"
    gsam2.write_results(path, _results())
    document = json.loads(path.read_text())
    document["annotations"][0]["score"] = [0.5]
    path.write_text(json.dumps(document))
    assert gsam2.read_results(path).detections[0].score == 0.5


@pytest.mark.parametrize("damage, message", [
    (lambda d: d.pop("img_width"), "missing or malformed"),
    (lambda d: d["annotations"][0]["segmentation"].update(size=[10, 10]), "mask size"),
    (lambda d: d["annotations"][0]["segmentation"].update(counts="!!"), "RLE|counts"),
    (lambda d: d["annotations"][0].update(score="high"), "score"),
    (lambda d: d.update(box_format="xywh"), "xyxy"),
])
def test_malformed_results_are_one_line_errors(tmp_path, damage, message):
    path = tmp_path / "f_results.json"
    gsam2.write_results(path, _results())
    document = json.loads(path.read_text())
    damage(document)
    path.write_text(json.dumps(document))
    with pytest.raises(InputError, match=message):
        gsam2.read_results(path)


def test_unreadable_files_and_folders(tmp_path):
    (tmp_path / "x_results.json").write_text("{")
    with pytest.raises(InputError, match="not a readable"):
        gsam2.read_results(tmp_path / "x_results.json")
    with pytest.raises(InputError, match="no such"):
        gsam2.result_files(tmp_path / "missing")
