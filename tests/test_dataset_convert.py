"""`sard dataset convert`: each reader on small files written here in the real formats."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from sard.cli.main import main
from sard.dataset import ClassMap, convert, read_yolo_labels
from sard.dataset.labels import Box, image_size
from sard.errors import InputError, UsageError


def _image(path: Path, width: int, height: int, seed: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    assert cv2.imwrite(str(path), rng.integers(0, 255, (height, width, 3), dtype=np.uint8))
    return path


def _close(a: Box, b: Box) -> bool:
    return a.cls == b.cls and all(
        abs(x - y) < 1e-5 for x, y in ((a.cx, b.cx), (a.cy, b.cy), (a.w, b.w), (a.h, b.h))
    )


def _visdrone(root: Path) -> Path:
    _image(root / "images" / "0000001_00000_d_0000001.jpg", 200, 100)
    _image(root / "images" / "0000002_00000_d_0000002.jpg", 200, 100, seed=1)  # no annotation
    (root / "annotations").mkdir()
    (root / "annotations" / "0000001_00000_d_0000001.txt").write_text(
        "10,20,30,40,1,1,0,0\n"  # pedestrian
        "100,50,20,10,1,2,0,1,\n"  # people, with the trailing comma some files have
        "0,0,50,50,0,0,0,0\n"  # ignored region
        "60,60,10,10,0,1,0,0\n"  # score 0: ignored by the benchmark
        "150,0,40,30,1,4,0,0\n"  # car
        "190,90,20,20,1,1,0,0\n",  # pedestrian running off the image: clipped
        encoding="utf-8",
    )
    return root


def test_visdrone_keeps_pedestrian_and_people_as_person(tmp_path: Path) -> None:
    src = _visdrone(tmp_path / "vd")
    result = convert("visdrone", src, tmp_path / "out")
    assert result.classes == ["person"]
    assert result.images == 2
    assert result.boxes == 3
    assert result.dropped == 1  # the car; ignored regions are not objects at all
    boxes = read_yolo_labels(tmp_path / "out" / "labels" / "0000001_00000_d_0000001.txt")
    assert _close(boxes[0], Box(0, 25 / 200, 40 / 100, 30 / 200, 40 / 100))
    assert _close(boxes[1], Box(0, 110 / 200, 55 / 100, 20 / 200, 10 / 100))
    assert _close(boxes[2], Box(0, 195 / 200, 95 / 100, 10 / 200, 10 / 100))
    assert (tmp_path / "out" / "labels" / "0000002_00000_d_0000002.txt").read_text() == ""
    assert (tmp_path / "out" / "classes.txt").read_text() == "person\n"
    assert len((tmp_path / "out" / "all.txt").read_text().splitlines()) == 2


def test_visdrone_class_mapping_by_name_and_id(tmp_path: Path) -> None:
    src = _visdrone(tmp_path / "vd")
    result = convert("visdrone", src, tmp_path / "out", classes="1=person,car=vehicle", link=True)
    assert result.classes == ["person", "vehicle"]
    assert result.per_class == {"person": 2, "vehicle": 1}
    assert (tmp_path / "out" / "images" / "0000001_00000_d_0000001.jpg").is_symlink()


def test_visdrone_malformed_line_names_file_and_line(tmp_path: Path) -> None:
    src = _visdrone(tmp_path / "vd")
    ann = src / "annotations" / "0000001_00000_d_0000001.txt"
    ann.write_text("10,20,30,40,1,1,0,0\n10,20,30\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"0000001_00000_d_0000001\.txt:2: expected"):
        convert("visdrone", src, tmp_path / "out")


def test_cli_bad_input_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _visdrone(tmp_path / "vd")
    (src / "annotations" / "0000001_00000_d_0000001.txt").write_text("1,2,x,4,1,1,0,0\n")
    code = main(["dataset", "convert", str(src), "--from", "visdrone", "--to", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1
    assert "0000001_00000_d_0000001.txt:1: not a number" in err[0]
    code = main(["dataset", "convert", str(tmp_path / "nope"), "--from", "voc", "--to", "x"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1
    assert "nope: no such file or directory" in err[0]


VOC_XML = """<annotation>
  <folder>trainImages</folder>
  <filename>{name}</filename>
  <size><width>400</width><height>300</height><depth>3</depth></size>
  <object><name>human</name><difficult>0</difficult>
    <bndbox><xmin>11</xmin><ymin>21</ymin><xmax>41</xmax><ymax>81</ymax></bndbox></object>
  <object><name>dog</name>
    <bndbox><xmin>100</xmin><ymin>100</ymin><xmax>120</xmax><ymax>110</ymax></bndbox></object>
</annotation>
"""


def test_voc_heridal_layout(tmp_path: Path) -> None:
    src = tmp_path / "heridal"
    _image(src / "trainImages" / "train_BRS_0001.JPG", 400, 300)
    (src / "trainImages" / "labels").mkdir(parents=True)
    (src / "trainImages" / "labels" / "train_BRS_0001.xml").write_text(
        VOC_XML.format(name="train_BRS_0001.JPG")
    )
    result = convert("voc", src, tmp_path / "out")
    assert (result.images, result.boxes, result.dropped) == (1, 1, 1)
    [box] = read_yolo_labels(tmp_path / "out" / "labels" / "train_BRS_0001.txt")
    # 1-based inclusive corners 11..41 x 21..81 → 0-based 10..40 x 20..80
    assert _close(box, Box(0, 25 / 400, 50 / 300, 30 / 400, 60 / 300))
    assert (tmp_path / "out" / "images" / "train_BRS_0001.jpg").is_file()


def test_voc_malformed_xml(tmp_path: Path) -> None:
    src = tmp_path / "voc"
    _image(src / "a.jpg", 40, 30)
    (src / "a.xml").write_text("<annotation>\n<filename>a.jpg</filename>\n<object>\n")
    with pytest.raises(InputError, match=r"a\.xml:\d+: malformed XML"):
        convert("voc", src, tmp_path / "out")


def test_coco_json(tmp_path: Path) -> None:
    root = tmp_path / "coco"
    _image(root / "images" / "seq1" / "f1.jpg", 320, 240)
    _image(root / "images" / "f2.png", 100, 50, seed=2)
    doc = {
        "images": [
            {"id": 1, "file_name": "seq1/f1.jpg", "width": 320, "height": 240},
            {"id": 2, "file_name": "f2.png", "width": 100, "height": 50},
        ],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [32, 24, 16, 12], "iscrowd": 0},
            {"id": 2, "image_id": 1, "category_id": 1, "bbox": [0, 0, 100, 100], "iscrowd": 1},
            {"id": 3, "image_id": 1, "category_id": 3, "bbox": [10, 10, 5, 5], "iscrowd": 0},
        ],
        "categories": [{"id": 1, "name": "person"}, {"id": 3, "name": "boat"}],
    }
    ann = root / "annotations.json"
    ann.write_text(json.dumps(doc))
    result = convert("coco", ann, tmp_path / "out")
    assert (result.images, result.boxes, result.dropped) == (2, 1, 1)
    [box] = read_yolo_labels(tmp_path / "out" / "labels" / "seq1__f1.txt")
    assert _close(box, Box(0, 40 / 320, 30 / 240, 16 / 320, 12 / 240))
    assert read_yolo_labels(tmp_path / "out" / "labels" / "f2.txt") == []
    ann.write_text('{"images": [\n  {"id": 1,\n')
    with pytest.raises(InputError, match=r"annotations\.json:3: malformed JSON"):
        convert("coco", ann, tmp_path / "out2")


def test_yolo_passthrough_and_cli_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "y"
    _image(src / "images" / "a.jpg", 64, 48)
    (src / "labels").mkdir()
    (src / "labels" / "a.txt").write_text("0 0.5 0.5 0.25 0.25\n2 0.1 0.2 0.1 0.1\n")
    (src / "classes.txt").write_text("person\nboat\nswimmer\n")
    code = main(
        ["dataset", "convert", str(src), "--from", "yolo", "--to", str(tmp_path / "o"), "--json"]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["classes"] == ["person", "boat", "swimmer"]
    assert out["boxes"] == 2
    assert (tmp_path / "o" / "labels" / "a.txt").read_text() == (
        "0 0.500000 0.500000 0.250000 0.250000\n2 0.100000 0.200000 0.100000 0.100000\n"
    )
    mapped = convert("yolo", src, tmp_path / "m", classes="swimmer=person,0=person")
    assert (mapped.classes, mapped.boxes) == (["person"], 2)
    (src / "labels" / "a.txt").write_text("0 0.5 0.5 1.5 0.25\n")
    with pytest.raises(InputError, match=r"a\.txt:1: class must be"):
        convert("yolo", src, tmp_path / "bad")


def test_refuses_to_convert_over_existing_labels(tmp_path: Path) -> None:
    src = _visdrone(tmp_path / "vd")
    convert("visdrone", src, tmp_path / "out")
    with pytest.raises(UsageError, match="already holds labels"):
        convert("visdrone", src, tmp_path / "out")


@pytest.mark.parametrize("spec", ["person", "=x", "a=", "a=b,,c"])
def test_class_map_rejects_bad_pairs(spec: str) -> None:
    if spec == "a=b,,c":
        with pytest.raises(UsageError, match="'c'"):
            ClassMap(spec)
    else:
        with pytest.raises(UsageError, match="expected SRC=DST"):
            ClassMap(spec)


@pytest.mark.parametrize(
    ("suffix", "size"), [(".jpg", (123, 45)), (".png", (7, 300)), (".bmp", (9, 8))]
)
def test_image_size_from_header_matches_opencv(
    tmp_path: Path, suffix: str, size: tuple[int, int]
) -> None:
    path = _image(tmp_path / f"x{suffix}", *size)
    assert image_size(path) == size
