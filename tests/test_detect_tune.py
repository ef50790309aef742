"""`sard model tune`: the operating point chosen on a validation split from one run's matches,
recall first with precision held, written to the sidecar and then flown by `sard eval`.

The model is a real ONNX graph whose output is a fixed set of boxes (`constant_head_model`),
so precision and recall at each threshold are known by construction: two persons, found at
scores 0.9 and 0.2, and two false boxes at 0.3 and 0.12.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.cli.main import main
from sard.detect.manifest import parse_manifest
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.detect.tune import Candidate, choose
from sard.errors import EXIT_USAGE

#         cx  cy  w  h  obj  person car
ROWS = [[16, 16, 8, 8, 0.9, 1.0, 0.0],  # person 1
        [48, 48, 8, 8, 0.2, 1.0, 0.0],  # person 2, a low score
        [16, 48, 8, 8, 0.3, 1.0, 0.0],  # nobody there
        [48, 16, 8, 8, 0.12, 1.0, 0.0]]  # nobody there  # fmt: skip
CONFS = "0.1,0.15,0.25,0.4"


@pytest.fixture
def setup(tmp_path: Path) -> tuple[Path, Path]:
    model = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest())
    ds = tmp_path / "ds"
    (ds / "images").mkdir(parents=True)
    (ds / "labels").mkdir()
    (ds / "splits").mkdir()
    for i in range(3):
        cv2.imwrite(str(ds / "images" / f"{i}.png"), np.zeros((64, 64, 3), np.uint8))
        both = "0 0.25 0.25 0.125 0.125\n0 0.75 0.75 0.125 0.125\n"
        (ds / "labels" / f"{i}.txt").write_text(both)
    (ds / "splits" / "val.txt").write_text("images/0.png\nimages/1.png\n")
    (ds / "splits" / "eval.txt").write_text("images/2.png\n")
    return model, ds


def _tune(capsys: pytest.CaptureFixture[str], *args: str) -> dict[str, Any]:
    assert main(["model", "tune", *args, "--json"]) == 0
    return dict(json.loads(capsys.readouterr().out))


def test_recall_first_at_the_precision_floor(
    setup: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    model, ds = setup
    base = (str(model), str(ds), "--split", "val", "--confs", CONFS)
    out = _tune(capsys, *base, "--min-precision", "0.6")
    got = {c["conf"]: (c["precision"], c["recall"]) for c in out["candidates"]}
    assert got == {0.1: (0.5, 1.0), 0.15: (0.6667, 1.0), 0.25: (0.5, 0.5), 0.4: (1.0, 0.5)}
    assert out["chosen"]["conf"] == 0.15 and "highest recall" in out["criterion"]
    assert out["warnings"] == []  # 0.1 was swept below it
    # a higher floor gives up the second person
    assert _tune(capsys, *base, "--min-precision", "0.7")["chosen"]["conf"] == 0.4
    # no candidate holds the floor: the best F2 (0.15: 0.909 against 0.833)
    none = _tune(capsys, str(model), str(ds), "--split", "val", "--confs", "0.1,0.15",
                 "--min-precision", "0.99")  # fmt: skip
    assert none["chosen"]["conf"] == 0.15 and "F2" in none["criterion"]
    assert (
        none["written"] is None
        and parse_manifest(
            json.loads(model.with_suffix(".json").read_text()), "sidecar"
        ).operating_point.conf
        is None
    )  # nothing written without --write


def test_the_written_point_is_what_eval_then_measures(
    setup: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    model, ds = setup
    out = _tune(capsys, str(model), str(ds), "--split", "val", "--confs", CONFS,
                "--min-precision", "0.6", "--tilings", "off,1x2", "--write")  # fmt: skip
    assert out["written"] == str(model.with_suffix(".json"))
    assert out["chosen"]["tiling"] == "off"  # 1x2 finds the same for three passes a frame
    manifest = parse_manifest(json.loads(model.with_suffix(".json").read_text()), "sidecar")
    assert (manifest.operating_point.conf, manifest.operating_point.tiling) == (0.15, "off")
    assert manifest.input_size == 64 and manifest.head == "yolov5"
    written = json.loads(model.with_suffix(".json").read_text())
    assert set(written) == set(tiny_manifest()) | {"operating_point"}  # its own keys kept
    assert main(["eval", str(ds), "--split", "eval", "--model", str(model), "--no-progress",
                 "--json"]) == 0  # fmt: skip
    record = json.loads(capsys.readouterr().out)
    assert record["conf"] == 0.15 and record["operating_point"]["conf"]["source"] == "manifest"
    assert (record["precision"], record["recall"]) == (pytest.approx(2 / 3), 1.0)


def test_a_point_at_the_lowest_threshold_swept_is_flagged(
    setup: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    model, ds = setup
    assert main(["model", "tune", str(model), str(ds), "--split", "val", "--confs",
                 "0.15,0.25,0.4", "--min-precision", "0.6"]) == 0  # fmt: skip
    out, err = capsys.readouterr()
    assert "chosen: size 64, tiling off, conf 0.15" in out
    assert err.count("\n") == 1
    assert err.startswith("sard: warning: the chosen threshold 0.15 is the lowest swept"), err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--split", "eval"], "an evaluation split"),
        (["--split", "val", "--tilings", "auto"], "auto needs"),
        (["--split", "val", "--confs", "0,0.5"], "thresholds in (0, 1]"),
        (["--split", "val", "--min-precision", "2"], "expected 0 … 1"),
        (["--split", "val", "--max-ms", "0"], "expected a positive budget"),
        (["--split", "val", "--max-ms", "1e-9"], "the fastest candidate took"),
    ],
)
def test_bad_requests_are_refused_in_one_line(
    setup: tuple[Path, Path], capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    model, ds = setup
    assert main(["model", "tune", str(model), str(ds), *args]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


cands = st.builds(
    Candidate,
    size=st.sampled_from([640, 960]),
    tiling=st.sampled_from(["off", "2x2", "2x3"]),
    conf=st.sampled_from([0.05, 0.1, 0.25, 0.5]),
    precision=st.floats(0, 1),
    recall=st.floats(0, 1),
    f2=st.floats(0, 1),
    map50=st.just(0.0),
    ms_per_image=st.just(1.0),
)


@given(st.lists(cands, min_size=1, max_size=12), st.floats(0, 1))
def test_the_choice_is_never_beaten_on_recall_at_the_floor(
    pool: list[Candidate], floor: float
) -> None:
    chosen, _ = choose(pool, floor)
    assert chosen in pool
    held = [c for c in pool if c.precision >= floor]
    if held:
        assert chosen.precision >= floor
        assert all(round(c.recall, 6) <= round(chosen.recall, 6) for c in held)
    else:
        assert all(round(c.f2, 6) <= round(chosen.f2, 6) for c in pool)
