"""`sard model train --dry-run`: the recipe's command lines, environment and outputs (no torch)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import pytest
from train_support import run_train_cli, train_inputs

from sard.detect.manifest import parse_manifest
from sard.errors import InputError, UsageError
from sard.train.artefacts import finish, manifest_dict, read_names
from sard.train.recipe import (
    LAUNCHER,
    build_plan,
    parse_overrides,
    prepare_dataset,
)


def _args(argv: Sequence[str]) -> dict[str, str]:
    return dict(a.split("=", 1) for a in argv if "=" in a and not a.startswith("-"))


def test_paper_profile_is_table_v(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data, weights = train_inputs(tmp_path)
    code = run_train_cli(
        [
            "model",
            "train",
            "--data",
            str(data),
            "--from",
            str(weights),
            "--dry-run",
            "--json",
            "--project",
            str(tmp_path / "runs"),
            "--yolo",
            "/opt/bin/yolo",
        ]
    )
    plan = json.loads(capsys.readouterr().out)
    assert code == 0
    assert plan["profile"] == "paper"
    train = plan["steps"][0]["argv"]
    assert train[:3] == ["/opt/bin/yolo", "detect", "train"]
    kv = _args(train)
    assert {k: kv[k] for k in ("epochs", "imgsz", "batch", "optimizer", "lr0", "patience",
                               "mosaic", "mixup", "seed")} == {
        "epochs": "50", "imgsz": "960", "batch": "16", "optimizer": "AdamW", "lr0": "0.001",
        "patience": "20", "mosaic": "1.0", "mixup": "0.1", "seed": "0"}  # fmt: skip
    assert kv["data"] == str(data)
    assert kv["model"] == str(weights)
    assert kv["plots"] == "False"
    env = plan["env"]
    assert env["YOLO_OFFLINE"] == "1"
    assert env["YOLO_CONFIG_DIR"].startswith(str(tmp_path / "runs"))
    assert env["MALLOC_MMAP_MAX_"] == "0"
    assert [s["name"] for s in plan["steps"]] == [
        "train-stage1",
        "export-onnx",
        "manifest",
        "model-card",
    ]
    export = plan["steps"][1]["argv"]
    assert "format=onnx" in export
    assert "imgsz=960" in export
    assert _args(export)["model"] == str(tmp_path / "runs" / "sard" / "weights" / "last.pt")


def test_stage2_starts_from_stage1_last(tmp_path: Path) -> None:
    data, weights = train_inputs(tmp_path)
    d2 = tmp_path / "d2.yaml"
    d2.write_text("names: [person]\n")
    plan = build_plan(
        data,
        weights,
        stage2=d2,
        project=tmp_path / "r",
        name="rgb",
        profile="cpu-quick",
        overrides={"epochs": "7"},
        yolo="yolo",
    )
    s1, s2 = (dict(_args(s.argv)) for s in plan.steps[:2])
    assert s1["name"] == "rgb-stage1"
    assert s2["model"] == str(tmp_path / "r" / "rgb-stage1" / "weights" / "last.pt")
    assert s2["data"] == str(d2)
    assert s1["epochs"] == s2["epochs"] == "7"  # --set overrides the profile
    assert s1["nbs"] == "8"
    assert s1["warmup_epochs"] == "0"
    assert plan.weights == tmp_path / "r" / "rgb-stage2" / "weights" / "last.pt"
    assert plan.steps[0].argv[0] == "yolo"
    threaded = build_plan(data, weights, project=tmp_path / "r", threads=2, yolo="yolo")
    assert threaded.steps[0].argv[1:4] == ("-c", LAUNCHER, "2")  # sets Ultralytics' torch threads


def test_bad_inputs_are_usage_errors(tmp_path: Path) -> None:
    data, weights = train_inputs(tmp_path)
    with pytest.raises(InputError, match=r"nope\.yaml: no such file"):
        build_plan(tmp_path / "nope.yaml", weights)
    with pytest.raises(UsageError, match="--profile"):
        build_plan(data, weights, profile="fast")
    with pytest.raises(InputError, match=r"\.pt checkpoint"):
        build_plan(data, data)
    with pytest.raises(UsageError, match="KEY=VALUE"):
        parse_overrides(["epochs"])
    with pytest.raises(SystemExit) as exc:
        run_train_cli(
            ["model", "train", "--data", str(data), "--from", str(weights), "--profile", "x"]
        )
    assert exc.value.code == 2


def test_prepare_dataset_symlinks_and_dot_slash(tmp_path: Path) -> None:
    src = tmp_path / "set"
    for sub in ("images", "labels", "splits"):
        (src / sub).mkdir(parents=True)
    (src / "splits" / "train.txt").write_text("images/a.jpg\n./images/b.jpg\n")
    (src / "splits" / "eval.txt").write_text("images/c.jpg\n")
    yaml = prepare_dataset(src, tmp_path / "scratch")
    assert (tmp_path / "scratch" / "labels").is_symlink()
    assert (tmp_path / "scratch" / "labels").resolve() == (src / "labels").resolve()
    assert (tmp_path / "scratch" / "train.txt").read_text() == "./images/a.jpg\n./images/b.jpg\n"
    assert "val: eval.txt" in yaml.read_text()
    assert read_names(yaml) == ["person"]
    prepare_dataset(src, tmp_path / "scratch")  # idempotent
    with pytest.raises(InputError, match="needs images/ and labels/"):
        prepare_dataset(tmp_path / "scratch" / "nothing", tmp_path / "s2")


def test_read_names_layouts(tmp_path: Path) -> None:
    y = tmp_path / "a.yaml"
    y.write_text("path: x\nnames:\n  1: boat\n  0: 'person'\nnc: 2\n")
    assert read_names(y) == ["person", "boat"]
    y.write_text("names: ['person', swimmer]\n")
    assert read_names(y) == ["person", "swimmer"]
    y.write_text("names:\n  - person\n  - boat\ntrain: t.txt\n")
    assert read_names(y) == ["person", "boat"]
    y.write_text("train: t.txt\n")
    with pytest.raises(InputError, match="no 'names:'"):
        read_names(y)


def test_finish_writes_a_manifest_the_runtime_accepts(tmp_path: Path) -> None:
    data, weights = train_inputs(tmp_path)
    plan = build_plan(data, weights, project=tmp_path / "runs", name="thermal", yolo="yolo")
    exported = Path(plan.steps[-3].outputs[0])
    exported.parent.mkdir(parents=True)
    exported.write_bytes(b"onnx bytes")
    with pytest.raises(InputError, match="export is missing"):
        finish(build_plan(data, weights, project=tmp_path / "other", yolo="yolo"))
    out = finish(plan)
    manifest = parse_manifest(json.loads(Path(out["manifest"]).read_text()), "test")
    assert manifest.head == "ultralytics"
    assert manifest.input_size == 960
    assert manifest.classes == ("person",)
    assert manifest.sha256 == out["sha256"]
    assert manifest.licence == "AGPL-3.0"
    card = Path(out["card"]).read_text()
    assert "AGPL-3.0" in card
    assert "detect train" in card
    assert manifest_dict(
        exported, imgsz=640, classes=["boat", "Person"], sha256="0" * 64, name="x"
    )["person_classes"] == [1]
