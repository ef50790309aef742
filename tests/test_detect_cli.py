"""`sard detect`, `sard eval`, `sard bench`, `sard model inspect` through the real CLI."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from camera_support import GST_APT, SYSTEM_PYTHON, gst_rtsp_available, rtsp_server
from data_support import TEST_DATA, rendered_dataset
from model_support import bundled_model

from sard.cli.main import main
from sard.detect.manifest import sha256_file
from sard.detect.synthetic import constant_head_model, tiny_manifest

needs_gst = pytest.mark.skipif(
    not gst_rtsp_available(),
    reason=f"needs Debian's GStreamer RTSP server for {SYSTEM_PYTHON}: {GST_APT}",
)


def _real_model() -> Path:
    return bundled_model("rgb")  # sard's own detector CLI, on the project's own model


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Rendered frames with exact person labels (`rendered_dataset`)."""
    return rendered_dataset(tmp_path_factory.mktemp("labelled") / "orbit")


def _lines(text: str) -> list[dict[str, object]]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def _records(text: str) -> list[dict[str, Any]]:
    """`_lines` for the tests that index into the nested records."""
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def _read(image: Path) -> np.ndarray[Any, Any]:
    frame = cv2.imread(str(image))
    assert frame is not None, image
    return np.asarray(frame)


def test_detect_json_lines_and_bad_image(
    labelled: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = _real_model()
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG not really")
    images = [
        str(labelled / "images/orbit_00.png"),
        str(broken),
        str(labelled / "images/orbit_01.png"),
    ]
    code = main(["detect", *images, "--model", str(model), "--json", "--save",
                 str(tmp_path / "out")])  # fmt: skip
    lines = _lines(capsys.readouterr().out)
    assert code == 2  # one image was unreadable; the others still ran
    out = [o for o in lines if "image" in o]
    assert [o["image"] for o in out] == images
    assert out[1] == {"image": str(broken), "error": "unreadable image"}
    first = out[0]
    assert (first["width"], first["height"]) == (640, 360)
    dets = first["detections"]
    assert isinstance(dets, list) and dets and dets[0]["class"] == "person"
    assert set(dets[0]) == {"box", "score", "class"}
    assert (tmp_path / "out" / "orbit_00.jpg").is_file()


def test_detect_reads_folders_videos_and_cameras_and_sums_up_each(
    labelled: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 16: `sard detect` took image files only, did not say which model it ran, and gave
    no summary; it reads what `yolo predict` reads, through sard's own camera sources."""
    model = _real_model()
    folder = labelled / "images"
    frames = sorted(folder.glob("*.png"))
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 5.0, (640, 360))
    for image in frames:
        writer.write(_read(image))
    writer.release()
    sources = [str(folder), str(video), "/dev/video97"]
    code = main(["detect", *sources, "--model", str(model), "--json", "--max-frames", "3"])
    lines = _records(capsys.readouterr().out)
    assert code == 2  # the absent camera; the others still ran
    assert lines[0]["model"] == {
        "path": str(model), "name": lines[0]["model"]["name"], "head": "ultralytics",
        "input_size": 960, "sha256": sha256_file(model)[:12],
        "operating_point": lines[0]["model"]["operating_point"],  # tests/test_detect_operating
    }  # fmt: skip
    summaries = {o["summary"]["source"]: o["summary"] for o in lines if "summary" in o}
    assert list(summaries) == sources
    of_folder, of_video, of_camera = (summaries[s] for s in sources)
    assert (of_folder["kind"], of_folder["frames"]) == ("folder", len(frames))  # no frame limit
    assert of_folder["persons"] >= len(frames) and of_folder["model"] == model.name
    assert (of_video["kind"], of_video["frames"], of_video["error"]) == ("video", 3, None)
    assert of_video["frames_with_persons"] == 3
    assert [o["frame"] for o in lines if o.get("source") == str(video)] == [0, 1, 2]
    assert (of_camera["kind"], of_camera["frames"]) == ("camera", 0)
    assert of_camera["error"] == "/dev/video97: no such device"
    assert [o["image"] for o in lines if "image" in o] == [str(f) for f in frames]
    code = main(["detect", str(video), "--model", str(model)])  # the human form
    out = capsys.readouterr().out.splitlines()
    assert code == 0 and out[0].startswith(f"model: {model} (") and len(out) == len(frames) + 3
    assert out[1].startswith("operating point: input_size 960 (manifest), conf 0.25 (manifest)")
    assert out[2].startswith(f"{video} frame 0: 640x360 ")
    assert re.fullmatch(
        rf"summary {re.escape(str(video))} \(video\): {len(frames)} frame\(s\), \d+ person\(s\) "
        rf"in {len(frames)} frame\(s\), \d+\.\d s",
        out[-1],
    ), out[-1]


@needs_gst
def test_detect_reads_an_rtsp_camera_for_max_frames(
    labelled: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    for image in sorted((labelled / "images").glob("*.png"))[:3]:  # the server sends JPEGs
        cv2.imwrite(str(tmp_path / f"{image.stem}.jpg"), _read(image))
    with rtsp_server("--source", f"folder:{tmp_path}", "--fps", "10") as server:
        url = server.start()
        code = main(["detect", url, "--model", str(_real_model()), "--json",
                     "--max-frames", "2"])  # fmt: skip
    lines = _records(capsys.readouterr().out)
    (summary,) = [o["summary"] for o in lines if "summary" in o]
    assert code == 0, summary
    assert (summary["kind"], summary["frames"], summary["error"]) == ("stream", 2, None)
    assert [o["frame"] for o in lines if o.get("source") == url] == [0, 1]


def test_detect_missing_model_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["detect", "x.png", "--model", str(tmp_path / "nope.onnx")])
    assert code == 2
    err = capsys.readouterr().err
    assert f"no such file: {tmp_path / 'nope.onnx'}" in err and len(err.strip().splitlines()) == 1


def test_detect_bad_tiling_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["detect", "x.png", "--tiling", "three"]) == 2
    assert "tiling" in capsys.readouterr().err


def test_model_inspect_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = constant_head_model(tmp_path / "m.onnx", [[32, 32, 16, 16, 0.9, 0.8, 0.1]],
                                manifest=tiny_manifest())  # fmt: skip
    assert main(["model", "inspect", str(model), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["manifest"]["head"] == "yolov5"
    assert info["manifest_source"].endswith("m.json")
    assert info["outputs"][0]["shape"] == [1, 1, 7]


def test_bench_json_rows(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = constant_head_model(tmp_path / "m.onnx", [[32, 32, 16, 16, 0.9, 0.8, 0.1]],
                                manifest=tiny_manifest())  # fmt: skip
    code = main(["bench", "--model", str(model), "--sizes", "64,96", "--tiling", "off,2x2",
                 "--runs", "3", "--warmup", "1", "--json"])  # fmt: skip
    assert code == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["size"], r["tiling"], r["passes"]) for r in rows] == [
        (64, "off", 1),
        (64, "2x2", 5),
        (96, "off", 1),
        (96, "2x2", 5),
    ]
    for r in rows:
        assert r["detect_ms_median"] >= r["overhead_ms_median"] >= 0
        assert {"model", "mode", "run_ms_median"} <= set(r)


def test_bench_without_sizes_or_tiling_times_the_operating_point(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`sard bench` timed 640 untiled whatever the model flies, and ignored `--size`: the land
    model's 960 × 2x3 point (seven passes) was benchmarked as one pass at 640."""
    manifest = tiny_manifest(input_size=96, operating_point={"conf": 0.2, "tiling": "2x2"})
    model = constant_head_model(tmp_path / "m.onnx", [[32, 32, 16, 16, 0.9, 0.8, 0.1]],
                                manifest=manifest)  # fmt: skip
    common = ["--runs", "2", "--warmup", "0", "--json"]
    assert main(["bench", "--model", str(model), *common]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["size"], r["tiling"], r["passes"]) for r in rows] == [(96, "2x2", 5)]
    assert main(["bench", "--model", str(model), "--size", "64", "--tiling", "off", *common]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["size"], r["tiling"], r["passes"]) for r in rows] == [(64, "off", 1)]


def test_eval_json_on_a_tiny_labelled_set(
    labelled: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model, dataset = _real_model(), labelled
    code = main(["eval", str(dataset), "--split", "eval", "--limit", "3", "--model", str(model),
                 "--size", "416", "--tiling", "off", "--no-progress", "--json"])  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["images"] == 3 and result["instances"] > 0
    for key in ("precision", "recall", "f1", "map50", "map50_95"):
        assert 0.0 <= result[key] <= 1.0


def test_eval_against_a_second_model_with_paired_intervals(
    labelled: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model, other, dataset = _real_model(), bundled_model("thermal"), labelled
    common = ["--split", "eval", "--limit", "6", "--size", "416", "--tiling", "off",
              "--no-progress", "--bootstrap", "200", "--seed", "3"]  # fmt: skip
    code = main(["eval", str(dataset), "--model", str(model), "--against", str(other), *common,
                 "--json"])  # fmt: skip
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    a, b, d = doc, doc["against"], doc["difference"]
    assert (a["model"], b["model"]) == (model.name, other.name)
    assert a["images"] == b["images"] == 6
    for r in (a, b):
        for key in ("map50", "precision", "recall"):
            low, high = r[f"{key}_ci"]
            assert low <= r[key] <= high
    assert d["map50"] == pytest.approx(a["map50"] - b["map50"])
    assert d["map50_ci"][0] <= d["map50"] <= d["map50_ci"][1] and 0 <= d["a_better"] <= 1
    code = main(["eval", str(dataset), "--model", str(model), "--against", str(other), *common])
    table = capsys.readouterr().out
    assert code == 0 and f"{model.name} − {other.name}" in table and "resamples" in table


@pytest.mark.parametrize(
    ("option", "value", "least"),
    [("--bootstrap", "0", 1), ("--limit", "-3", 1), ("--seed", "-1", 0)],
)
def test_eval_bad_numbers_exit_2(
    option: str, value: str, least: int, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["eval", str(TEST_DATA), option, value]) == 2
    err = capsys.readouterr().err
    assert err == f"sard: error: {option} must be at least {least}, got {value}\n"


def test_eval_against_a_saved_run_with_other_options(
    labelled: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The baseline may use other options (here another size): save its matches, pair later."""
    model, dataset = _real_model(), labelled
    saved = tmp_path / "at416.json"
    common = ["--split", "eval", "--limit", "5", "--model", str(model), "--tiling", "off",
              "--no-progress", "--json"]  # fmt: skip
    assert main(["eval", str(dataset), *common, "--size", "416", "--save-matches", str(saved)]) == 0
    first = json.loads(capsys.readouterr().out)
    code = main(["eval", str(dataset), *common, "--size", "640", "--against", str(saved),
                 "--bootstrap", "100"])  # fmt: skip
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["size"], doc["against"]["size"]) == (640, 416)
    assert doc["against"]["map50"] == pytest.approx(first["map50"])
    assert doc["difference"]["map50"] == pytest.approx(doc["map50"] - first["map50"])

    other_images = ["eval", str(dataset), *common, "--limit", "4", "--against", str(saved)]
    assert main(other_images) == 2
    assert "scored on other images" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text('{"format": "sard-eval-matches/1", "record": {}, "images": [{}]}')
    for bad, reason in ((corrupt, "corrupt matches file"), (tmp_path / "none.json", "not found")):
        assert main(["eval", str(dataset), *common, "--against", str(bad)]) == 2
        err = capsys.readouterr().err
        assert reason in err and err.count("\n") == 1
