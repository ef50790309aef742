"""WiSE-FT weight mixing (`sard.train.wise`): the arithmetic on numpy, the plan step, bad input."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from train_support import train_inputs

from sard.errors import InputError, UsageError
from sard.train.artefacts import model_card
from sard.train.recipe import build_plan
from sard.train.wise import check_alpha, class_rows, main, mix_state

COCO_LIKE = ["person", "bicycle", "car", "motorcycle"]


def _rows(a: np.ndarray, r: Sequence[int]) -> np.ndarray:
    return a[list(r)]


def _mix(base: dict[str, np.ndarray], tuned: dict[str, np.ndarray], alpha: float,
         rows: Sequence[int] = (0,)) -> dict[str, np.ndarray]:  # fmt: skip
    return mix_state(
        base, tuned, alpha, rows=rows, n_base_classes=len(COCO_LIKE),
        is_float=lambda a: bool(np.issubdtype(a.dtype, np.floating)), take_rows=_rows,
    )  # fmt: skip


def _pair(seed: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """A base with a 4-class score conv and a 1-class (person) fine-tune of it."""
    rng = np.random.default_rng(seed)
    base = {
        "backbone.w": rng.normal(size=(8, 3, 3, 3)),
        "head.cls.w": rng.normal(size=(4, 8, 1, 1)),
        "head.cls.b": rng.normal(size=(4,)),
        "bn.num_batches_tracked": np.array(7, np.int64),
    }
    tuned = {
        "backbone.w": rng.normal(size=(8, 3, 3, 3)),
        "head.cls.w": rng.normal(size=(1, 8, 1, 1)),
        "head.cls.b": rng.normal(size=(1,)),
        "bn.num_batches_tracked": np.array(900, np.int64),
    }
    return base, tuned


@given(alpha=st.floats(0.001, 1.0), seed=st.integers(0, 999))
def test_each_tensor_lies_on_the_line_between_base_and_tune(alpha: float, seed: int) -> None:
    base, tuned = _pair(seed)
    out = _mix(base, tuned, alpha)
    assert set(out) == set(tuned)
    np.testing.assert_allclose(
        out["backbone.w"], (1 - alpha) * base["backbone.w"] + alpha * tuned["backbone.w"]
    )
    # the score conv mixes the base's person row (class 0) only, never the car or bicycle rows
    for key in ("head.cls.w", "head.cls.b"):
        assert out[key].shape == tuned[key].shape
        np.testing.assert_allclose(out[key], (1 - alpha) * base[key][:1] + alpha * tuned[key])
    assert out["bn.num_batches_tracked"] == 900  # an integer counter is the tune's, not mixed


def test_alpha_one_is_the_tune_and_small_alpha_approaches_the_base_person_scores() -> None:
    base, tuned = _pair(0)
    for key, value in _mix(base, tuned, 1.0).items():
        np.testing.assert_array_equal(value, tuned[key])
    near_base = _mix(base, tuned, 1e-9)
    np.testing.assert_allclose(near_base["head.cls.b"], base["head.cls.b"][:1], atol=1e-8)


def test_the_base_rows_follow_the_tuned_class_order() -> None:
    base, tuned = _pair(1)
    tuned["head.cls.w"] = np.zeros((2, 8, 1, 1))
    tuned["head.cls.b"] = np.zeros(2)
    rows = class_rows(COCO_LIKE, ["Car", "person"])
    assert rows == [2, 0]
    out = _mix(base, tuned, 0.5, rows)
    np.testing.assert_allclose(out["head.cls.b"], 0.5 * base["head.cls.b"][[2, 0]])


def test_a_class_the_base_lacks_is_refused_by_name() -> None:
    with pytest.raises(InputError, match="no class 'swimmer'"):
        class_rows(COCO_LIKE, ["person", "swimmer"])


def test_different_architectures_are_refused() -> None:
    base, tuned = _pair(2)
    tuned["backbone.w"] = np.zeros((16, 3, 3, 3))
    with pytest.raises(InputError, match=r"not the same architecture: backbone\.w"):
        _mix(base, tuned, 0.3)
    base, tuned = _pair(2)
    tuned["extra.w"] = np.zeros(3)
    with pytest.raises(InputError, match=r"the base lacks extra\.w"):
        _mix(base, tuned, 0.3)


@pytest.mark.parametrize("alpha", [0.0, -0.2, 1.01, math.nan, math.inf])
def test_alpha_outside_zero_one_is_a_usage_error(alpha: float) -> None:
    with pytest.raises(UsageError, match=r"must be in \(0, 1\]"):
        check_alpha(alpha)


def test_the_plan_mixes_after_the_last_stage_and_exports_the_mix(tmp_path: Path) -> None:
    data, weights = train_inputs(tmp_path)
    plan = build_plan(data, weights, stage2=data, project=tmp_path / "r", name="rgb", wise=0.3)
    names = [s.name for s in plan.steps]
    assert names == ["train-stage1", "train-stage2", "wise-ft", "export-onnx", "manifest",
                     "model-card"]  # fmt: skip
    wise = plan.steps[2]
    stage2_last = plan.steps[1].outputs[0]
    argv = list(wise.argv)
    assert argv[1:3] == ["-m", "sard.train.wise"]
    assert argv[argv.index("--base") + 1] == str(weights)  # the mix is with the --from weights
    assert argv[argv.index("--tuned") + 1] == stage2_last
    assert argv[argv.index("--alpha") + 1] == "0.3"
    mixed = wise.outputs[0]
    assert plan.weights == Path(mixed)
    assert f"model={mixed}" in plan.steps[3].argv  # the export reads the mix, not last.pt
    card = model_card(name="rgb", plan=plan, classes=["person"], sha256="ab" * 32)
    assert "WiSE-FT: weights = 0.7 × base + 0.3 × fine-tune" in card


def test_without_wise_there_is_no_mix_step(tmp_path: Path) -> None:
    data, weights = train_inputs(tmp_path)
    plan = build_plan(data, weights, project=tmp_path / "r")
    assert "wise-ft" not in [s.name for s in plan.steps]
    assert "WiSE" not in model_card(name="m", plan=plan, classes=["person"], sha256="0" * 64)


def test_a_bad_alpha_is_refused_before_any_step(tmp_path: Path) -> None:
    data, weights = train_inputs(tmp_path)
    with pytest.raises(UsageError, match="WiSE-FT alpha"):
        build_plan(data, weights, project=tmp_path / "r", wise=1.5)


def test_the_script_reports_bad_input_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--base", "b.pt", "--tuned", "t.pt", "--alpha", "nan", "--out", "o.pt"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("sard: error: WiSE-FT alpha") and "\n" not in err


@pytest.mark.torch
def test_merge_checkpoints_writes_a_loadable_mixed_checkpoint(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from sard.train.wise import merge_checkpoints

    def net(classes: list[str], seed: int) -> Any:
        torch.manual_seed(seed)
        model = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 1), torch.nn.Conv2d(4, len(classes), 1))
        model.names = dict(enumerate(classes))
        return model

    base, tuned = net(COCO_LIKE, 0), net(["person"], 1)
    torch.save({"ema": base, "model": None}, tmp_path / "b.pt")
    torch.save({"ema": tuned, "model": None, "epoch": 3}, tmp_path / "t.pt")
    merge_checkpoints(str(tmp_path / "b.pt"), str(tmp_path / "t.pt"), 0.25, str(tmp_path / "m.pt"))
    out = torch.load(tmp_path / "m.pt", weights_only=False)
    assert out["wise_ft"]["alpha"] == 0.25 and out["epoch"] == 3
    got = out["ema"].float().state_dict()
    b, t = base.state_dict(), tuned.state_dict()
    torch.testing.assert_close(
        got["1.bias"], (0.75 * b["1.bias"][:1] + 0.25 * t["1.bias"]).half().float()
    )
    (tmp_path / "bad.pt").write_text("#")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        merge_checkpoints(
            str(tmp_path / "bad.pt"), str(tmp_path / "t.pt"), 0.5, str(tmp_path / "x.pt")
        )
