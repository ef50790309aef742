"""Manifests: sidecar, ONNX metadata, built-in by sha256, Ultralytics metadata, hash refusal."""

from __future__ import annotations

import json
from pathlib import Path

import onnx
import pytest
from data_support import SHARED

from sard.detect.detector import Detector
from sard.detect.manifest import KNOWN, find_manifest, sha256_file
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.errors import ModelError

MODELS = SHARED / "models"
ROWS = [[32, 32, 16, 16, 0.9, 0.8, 0.1]]


def _meta(path: Path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path)).metadata_props}


def test_sidecar_manifest_is_found(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest())
    manifest, source = find_manifest(model, _meta(model), sha256_file(model))
    assert source == str(tmp_path / "m.json")
    assert manifest.head == "yolov5"
    assert manifest.classes == ("person", "car")


def test_embedded_metadata_manifest(tmp_path: Path) -> None:
    model = constant_head_model(
        tmp_path / "m.onnx", ROWS, manifest=tiny_manifest(), embed_manifest=True
    )
    assert not (tmp_path / "m.json").exists()
    manifest, source = find_manifest(model, _meta(model), sha256_file(model))
    assert source == "onnx-metadata"
    assert manifest.input_size == 64


def test_explicit_manifest_wins_over_sidecar(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest())
    other = tmp_path / "other.json"
    other.write_text(json.dumps(tiny_manifest(input_size=96)))
    manifest, source = find_manifest(model, {}, sha256_file(model), other)
    assert (manifest.input_size, source) == (96, str(other))


def test_hash_mismatch_is_refused(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest(sha256="0" * 64))
    with pytest.raises(ModelError, match="does not match its manifest"):
        Detector.load(model)


def test_unknown_head_is_a_one_line_model_error(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest(head="ssd"))
    with pytest.raises(ModelError, match=r"manifest head") as info:
        Detector.load(model)
    assert "\n" not in str(info.value)


def test_unknown_manifest_key_is_refused(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest(anchors="yes"))
    with pytest.raises(ModelError, match="anchors"):
        Detector.load(model)


def test_person_class_out_of_range_is_refused(tmp_path: Path) -> None:
    model = constant_head_model(
        tmp_path / "m.onnx", ROWS, manifest=tiny_manifest(person_classes=[5])
    )
    with pytest.raises(ModelError, match="person_classes"):
        Detector.load(model)


def test_no_manifest_says_what_to_write(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "m.onnx", ROWS)
    with pytest.raises(ModelError, match=r"m\.json"):
        Detector.load(model)


def test_ultralytics_metadata_is_understood(tmp_path: Path) -> None:
    model = constant_head_model(tmp_path / "u.onnx", [[32, 32, 8, 8, 0.7, 0.1]],
                                head="ultralytics")  # fmt: skip
    meta = {"task": "detect", "names": "{0: 'person', 1: 'car'}", "imgsz": "[64, 64]",
            "args": "{'dynamic': True}", "stride": "32"}  # fmt: skip
    manifest, source = find_manifest(model, meta, sha256_file(model))
    assert source == "ultralytics-metadata"
    assert (manifest.head, manifest.input_size, manifest.dynamic) == ("ultralytics", 64, True)
    assert manifest.person_classes == (0,)


@pytest.mark.parametrize(
    ("name", "head"),
    [("yolox_nano_coco_dyn.onnx", "yolox"), ("yolo11n_coco_dyn.onnx", "ultralytics")],
)
def test_shared_models_have_built_in_manifests(name: str, head: str) -> None:
    path = MODELS / name
    if not path.is_file():
        pytest.skip(f"{path} absent (../shared/models not mounted)")
    digest = sha256_file(path)
    sums = dict(line.split()[::-1] for line in (MODELS / "SHA256SUMS").read_text().splitlines())
    assert sums[name] == digest
    manifest, source = find_manifest(path, _meta(path), digest)
    assert source == "built-in"
    assert manifest.head == head
    assert manifest is KNOWN[digest]
