"""The project's own models are the default for their camera kind when nothing names a model."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from model_support import bundled_model

from sard.cli.main import main
from sard.config import parse_config
from sard.detect.detector import Detector
from sard.detect.manifest import sha256_file
from sard.detect.store import DEFAULT_MODEL, project_models, resolve_model, store_dir
from sard.track import Box, iou
from sitl.demo import scenario_path
from sitl.scene import SceneRenderer, load_scene


@pytest.fixture
def no_model_configured(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SARD_MODEL", raising=False)
    monkeypatch.setenv("STATE_DIRECTORY", str(tmp_path / "state"))  # an empty model store


@pytest.mark.usefixtures("no_model_configured")
@pytest.mark.parametrize("kind", ["rgb", "thermal"])
def test_each_kind_falls_back_to_the_projects_model_before_the_store(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    own = bundled_model(kind)
    assert resolve_model(None, kind) == own
    store_dir().mkdir(parents=True)
    (store_dir() / DEFAULT_MODEL).write_bytes(b"x")  # an installed store model comes after it
    assert resolve_model(None, kind) == own
    named = tmp_path / "mine.onnx"
    named.write_bytes(b"x")
    assert resolve_model(str(named), kind) == named  # the config and the environment win
    monkeypatch.setenv("SARD_MODEL", str(named))
    assert resolve_model(None, kind) == named


@pytest.mark.usefixtures("no_model_configured")
def test_the_thermal_model_loads_and_runs_from_its_manifest() -> None:
    thermal = bundled_model("thermal")
    cfg = parse_config({"camera": {"kind": "thermal"}, "detect": {"tiling": "off"}})
    det = Detector.from_config(cfg.detect, kind=cfg.camera.kind)
    assert det.path == thermal
    assert det.manifest.head == "ultralytics"
    frame = np.full((512, 640, 3), 40, np.uint8)  # a cold, empty thermal frame
    assert len(det.detect(frame)) == 0


def _frame_and_truth(image: Path) -> tuple[np.ndarray, list[Box]]:
    """The frame (BGR) and its labelled person boxes in pixels."""
    frame = np.asarray(cv2.imread(str(image)), dtype=np.uint8)
    h, w = frame.shape[:2]
    label = image.parents[1] / "labels" / image.with_suffix(".txt").name
    truth: list[Box] = []
    for line in label.read_text().split("\n"):
        if line.strip():
            cx, cy, bw, bh = (float(v) for v in line.split()[1:5])
            truth.append(
                ((cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h)
            )
    return frame, truth


def _shared_image(shared_dir: Path, frame: str) -> Path:
    image = shared_dir / "data/aerial" / frame
    if not image.is_file():
        pytest.skip(f"needs {image}")
    return image


@pytest.mark.usefixtures("no_model_configured")
@pytest.mark.parametrize(
    "frame",
    [
        "uav-sar-mountains-beaches/images/mountains_031.jpg",  # a hiker on a slope (land)
        "seadronessee-200/images/652.jpg",  # two swimmers (sea): 0.45 at conf 0.25
    ],
)
def test_the_rgb_default_finds_the_labelled_people_on_land_and_sea(
    frame: str, shared_dir: Path
) -> None:
    """The RGB default on real eval frames: every labelled person found, no false alarm."""
    rgb = bundled_model("rgb")
    image = _shared_image(shared_dir, frame)
    det = Detector.from_config(parse_config({"detect": {"tiling": "off"}}).detect)
    assert det.path == rgb and det.input_size == 960
    img, truth = _frame_and_truth(image)
    found = det.detect(img)
    assert truth and len(found) == len(truth)
    assert all(max(iou(d.box, t) for d in found) > 0.5 for t in truth)


LAND = "yolo11n-land-rgb"


@pytest.mark.usefixtures("no_model_configured")
def test_the_land_model_is_chosen_by_name_never_by_default_and_flies_its_own_point() -> None:
    """Issue 21: the land specialist (recall 0.56 on mountains-beaches, but it loses the sea)
    is there for a land search that names it; the RGB default stays the model for both."""
    land = next(p for p in project_models() if p.stem == LAND)
    assert resolve_model(None, "rgb") == bundled_model("rgb") != land
    assert resolve_model(LAND, "rgb") == resolve_model(f"{LAND}.onnx", "thermal") == land
    det = Detector.from_config(parse_config({"detect": {"model": LAND}}).detect)
    assert det.path == land and det.input_size == 960
    point = det.point.as_dict()
    assert {k: point[k]["value"] for k in ("conf", "tiling")} == {"conf": 0.15, "tiling": "2x3"}
    assert {point[k]["source"] for k in point} == {"manifest"}
    frame = SceneRenderer(load_scene(scenario_path("demo")), width=1920, height=1080).render(10.0)
    (person,) = frame.persons
    assert person.box is not None
    found = det.detect(frame.image)
    assert found.tiles == 7  # the 2x3 grid and the full frame
    assert max(iou(d.box, person.box) for d in found) > 0.5


@pytest.mark.usefixtures("no_model_configured")
def test_the_land_model_finds_the_hiker_at_its_point_with_the_false_alarms_it_trades(
    shared_dir: Path,
) -> None:
    """The land model at its manifest point on the same real land frame: the hiker found;
    it pays for its recall in precision (0.22 on mountains-beaches; the model card)."""
    image = _shared_image(shared_dir, "uav-sar-mountains-beaches/images/mountains_031.jpg")
    det = Detector.from_config(parse_config({"detect": {"model": LAND}}).detect)
    frame, (truth,) = _frame_and_truth(image)
    found = det.detect(frame)
    best = max(found, key=lambda d: iou(d.box, truth))
    assert iou(best.box, truth) > 0.5 and best.score == max(d.score for d in found)


@pytest.mark.usefixtures("no_model_configured")
def test_model_list_shows_the_land_model_as_the_projects_but_no_kinds_default(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["model", "list", "--json"]) == 0
    rows = {r["name"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    land = rows[f"{LAND}.onnx"]
    assert land["where"] == "project" and land["camera_kind"] is None and not land["default"]
    assert land["licence"] == "AGPL-3.0" and land["card"].endswith(f"{LAND}.md")
    assert rows[bundled_model("rgb").name]["default"]


def test_every_install_line_in_the_docs_gives_the_committed_files_hash() -> None:
    """`sard model install PATH --sha256 H` refuses a file whose hash differs: a line in the
    docs with a stale hash (a model re-exported, its DFL moved) would fail on a user's machine."""
    repo = Path(__file__).resolve().parents[1]
    pattern = re.compile(r"(?<!shared/)(models/[\w/.-]+\.onnx)[\s\\]*--sha256\s+([0-9a-f]{64})")
    found: dict[tuple[str, str], str] = {}
    for page in (repo / "README.md", *sorted((repo / "docs").glob("*.md"))):
        for rel, digest in pattern.findall(page.read_text(encoding="utf-8")):
            found[(page.name, rel)] = digest
    assert {rel for _, rel in found} >= {"models/rgb/yolo11n-wise-rgb.onnx",
                                         "models/rgb/yolo11n-land-rgb.onnx"}  # fmt: skip
    for (doc, rel), digest in found.items():
        path = repo / rel
        assert sha256_file(path) == digest, f"{doc}: {rel}"
        assert json.loads(path.with_suffix(".json").read_text())["sha256"] == digest, rel
