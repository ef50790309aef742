"""Quantization: the head-tail finder, and int8 / w8a16 of a tiny real graph end to end."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from sard.cli.main import main
from sard.detect.detector import Detector, Settings
from sard.detect.quantize import end_convs, quantize, silu_nodes, tail_nodes
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.errors import InputError

ROWS = [[32, 32, 16, 16, 0.9, 0.8, 0.1], [10, 50, 8, 8, 0.6, 0.7, 0.0]]


def _graph(dfl: bool) -> onnx.ModelProto:
    """x → Conv → Relu → Conv ┬→ Sigmoid → Concat(with box branch) → out, optionally a DFL."""
    w = numpy_helper.from_array(np.ones((2, 2, 1, 1), np.float32), "w")
    d = numpy_helper.from_array(np.arange(4, dtype=np.float32).reshape(1, 4, 1, 1), "dfl_w")
    nodes = [
        helper.make_node("Conv", ["x", "w"], ["a"], name="c1"),
        helper.make_node("Relu", ["a"], ["b"], name="relu"),
        helper.make_node("Conv", ["b", "w"], ["c"], name="c2"),
        helper.make_node("Sigmoid", ["c"], ["s"], name="sig"),
    ]
    if dfl:
        nodes += [
            helper.make_node("Softmax", ["c"], ["p"], axis=1, name="softmax"),
            helper.make_node("Concat", ["p", "p"], ["pp"], axis=1, name="cat_bins"),
            helper.make_node("Conv", ["pp", "dfl_w"], ["box"], name="dfl"),
        ]
    else:
        nodes.append(helper.make_node("Identity", ["c"], ["box"], name="box"))
    nodes.append(helper.make_node("Concat", ["box", "s"], ["y"], axis=1, name="final"))
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2, 4, 4])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, None)
    return helper.make_model(helper.make_graph(nodes, "g", [x], [y], [w, d]))


def test_tail_is_everything_after_the_last_learned_conv() -> None:
    assert sorted(tail_nodes(_graph(dfl=False))) == ["box", "final", "sig"]
    # The DFL conv (weights 0..n-1, one output channel) is arithmetic: it and the softmax
    # feeding it stay float.
    assert sorted(tail_nodes(_graph(dfl=True))) == ["cat_bins", "dfl", "final", "sig", "softmax"]


def test_end_convs_are_the_stem_and_the_last_head_convs() -> None:
    g = _graph(dfl=True)
    assert sorted(end_convs(g, set(tail_nodes(g)))) == ["c1", "c2"]


def test_silu_nodes_are_the_sigmoid_and_mul_of_each_silu_only() -> None:
    nodes = [
        helper.make_node("Sigmoid", ["x"], ["s"], name="sig"),
        helper.make_node("Mul", ["s", "x"], ["silu"], name="mul"),  # SiLU, operands swapped
        helper.make_node("Sigmoid", ["silu"], ["t"], name="sig2"),
        helper.make_node("Mul", ["t", "x"], ["gate"], name="gate"),  # x · σ(other): no SiLU
    ]
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2])
    y = helper.make_tensor_value_info("gate", TensorProto.FLOAT, None)
    g = helper.make_model(helper.make_graph(nodes, "g", [x], [y]))
    assert silu_nodes(g) == ["sig", "mul"]


@pytest.fixture
def calib(tmp_path: Path) -> Path:
    folder = tmp_path / "calib"
    folder.mkdir()
    rng = np.random.default_rng(1)
    for i in range(50):
        cv2.imwrite(str(folder / f"{i:02d}.png"), rng.integers(0, 255, (48, 64, 3), np.uint8))
    return folder


@pytest.mark.parametrize("mode", ["int8", "w8a16"])
def test_quantized_tiny_model_keeps_its_detections(tmp_path: Path, calib: Path, mode: str) -> None:
    src = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest())
    out = tmp_path / f"m_{mode}.onnx"
    manifest = quantize(src, out, mode, calib)  # type: ignore[arg-type]
    assert manifest.sha256 is not None and out.with_suffix(".json").is_file()
    ops = {n.op_type for n in onnx.load(str(out)).graph.node}
    assert "QuantizeLinear" in ops and "DequantizeLinear" in ops
    frame = np.zeros((64, 64, 3), np.uint8)
    ref = Detector.load(src, settings=Settings(tiling="off")).detect(frame)
    got = Detector.load(out, settings=Settings(tiling="off")).detect(frame)
    assert [d.score for d in got] == pytest.approx([d.score for d in ref], abs=1e-6)
    assert [d.box for d in got] == [d.box for d in ref]


def test_too_few_calibration_images_is_refused(tmp_path: Path) -> None:
    src = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest())
    (tmp_path / "few").mkdir()
    cv2.imwrite(str(tmp_path / "few" / "a.png"), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(InputError, match="at least 50"):
        quantize(src, tmp_path / "o.onnx", "int8", tmp_path / "few")


def test_cli_quantize_converts_opset11(tmp_path: Path, calib: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    # opset 11 like YOLOX: converted to 13 first so QDQ can carry per-channel axes.
    src = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest(), opset=11)
    out = tmp_path / "q.onnx"
    code = main(["model", "quantize", str(src), "--mode", "int8", "--calib", str(calib),
                 "--out", str(out), "--json"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    opset = {o.domain: o.version for o in onnx.load(str(out)).opset_import}
    assert opset[""] >= 13


def test_cli_quantize_checks_its_output_before_any_work(
    tmp_path: Path, calib: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 16: `--out q/x.onnx` with no `q/` calibrated for 7 s, then "internal error:
    FileNotFoundError"; now one line, exit 2, and nothing written."""
    src = constant_head_model(tmp_path / "m.onnx", ROWS, manifest=tiny_manifest())
    before = sorted(tmp_path.iterdir())
    for out, why in (
        (tmp_path / "q" / "x.onnx", f"no such folder {tmp_path / 'q'}"),
        (src, "is the input model"),
        (tmp_path / "x.json", "must end in .onnx"),
        (calib, "must end in .onnx"),
    ):
        code = main(["model", "quantize", str(src), "--mode", "int8", "--calib", str(calib),
                     "--out", str(out)])  # fmt: skip
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and why in err[0], (out, err)
    assert sorted(tmp_path.iterdir()) == before
