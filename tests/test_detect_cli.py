"""`sard detect`, `sard eval`, `sard bench`, `sard model inspect` through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from data_support import TEST_DATA, rendered_dataset
from model_support import bundled_model

from sard.cli.main import main
from sard.detect.synthetic import constant_head_model, tiny_manifest


def _real_model() -> Path:
    return bundled_model("rgb")  # sard's own detector CLI, on the project's own model


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Rendered frames with exact person labels (`rendered_dataset`)."""
    return rendered_dataset(tmp_path_factory.mktemp("labelled") / "orbit")


def _lines(text: str) -> list[dict[str, object]]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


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
    out = _lines(capsys.readouterr().out)
    assert code == 2  # one image was unreadable; the others still ran
    assert [o["image"] for o in out] == images
    assert out[1] == {"image": str(broken), "error": "unreadable image"}
    first = out[0]
    assert (first["width"], first["height"]) == (640, 360)
    dets = first["detections"]
    assert isinstance(dets, list) and dets and dets[0]["class"] == "person"
    assert set(dets[0]) == {"box", "score", "class"}
    assert (tmp_path / "out" / "orbit_00.jpg").is_file()


def test_detect_missing_model_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["detect", "x.png", "--model", str(tmp_path / "nope.onnx")])
    assert code == 2
    err = capsys.readouterr().err
    assert "nope.onnx not found" in err and len(err.strip().splitlines()) == 1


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
