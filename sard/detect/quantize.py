"""Static quantization of a detector with onnxruntime (``quant_pre_process`` first).

Modes: ``int8`` = uint8 activations, int8 per-channel weights (x86 VNNI/AMX kernels);
``w8a16`` = uint16 activations, int8 weights (the paper's scheme for QNN/NPU targets; on the
CPU execution provider it runs as float with Q/DQ pairs, so it is *slower* there — it exists
to produce the model an NPU toolchain expects).

Two pitfalls are handled (see ``../shared/models/MODELS.md``):
- opset < 13 (YOLOX) has no per-channel QuantizeLinear axis: the model is converted first;
- a head's tail (everything after the last convolutions: DFL/box decoding, sigmoids, the final
  Concat that mixes box pixels with probabilities) must stay float, or one 8-bit scale wipes
  out the class scores. ``tail_nodes`` finds it generically: nodes from which no Conv is
  reachable downstream.
Calibration feeds real images through the detector's own letterbox.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import onnx
import structlog
from onnx import version_converter
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

from sard.detect import graph_dfl
from sard.detect.manifest import METADATA_KEY, Manifest, find_manifest, sha256_file
from sard.detect.preprocess import Letterboxer
from sard.errors import InputError, ModelError

log = structlog.get_logger("sard.detect.quantize")

Mode = Literal["int8", "w8a16"]
IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
MIN_CALIB = 50


@dataclass(frozen=True, slots=True)
class QuantOptions:
    """Knobs tried in docs/detection.md; the defaults are the best found for x86 CPUs."""

    per_channel: bool = True
    fmt: Literal["qdq", "qoperator"] = "qdq"
    method: Literal["minmax", "entropy", "percentile"] = "minmax"
    exclude_tail: bool = True
    reduce_range: bool = False
    exclude_ops: tuple[str, ...] = ()
    """Op types kept float everywhere (e.g. ``Sigmoid``, ``Mul`` of SiLU)."""
    op_types: tuple[str, ...] | None = None
    """Only quantize these op types (None = onnxruntime's defaults)."""
    exclude_ends: bool = False
    """Also keep float the stem (first) Conv and the convs that feed the tail directly."""
    float_silu: bool = False
    """Keep every SiLU (``Mul(x, Sigmoid(x))``) float: ONNX Runtime then fuses it into one
    float kernel between the int8 convolutions' DequantizeLinear and QuantizeLinear, instead
    of two unfused int8 passes (`QLinearSigmoid` + `QLinearMul`)."""


def calibration_images(directory: Path, limit: int) -> list[Path]:
    """Up to ``limit`` images from ``directory`` (recursive, sorted, evenly spread)."""
    if not directory.is_dir():
        raise InputError(f"{directory}: calibration folder not found")
    found = sorted(p for p in directory.rglob("*") if p.suffix.lower() in IMAGE_EXT)
    if len(found) > limit:
        step = len(found) / limit
        found = [found[int(i * step)] for i in range(limit)]
    return found


class _Reader(CalibrationDataReader):  # type: ignore[misc]
    def __init__(self, images: Sequence[Path], manifest: Manifest, size: int, name: str) -> None:
        self._images = list(images)
        self._lb = Letterboxer(manifest, size, size)
        self._name = name
        self._it: Iterator[Path] = iter(self._images)

    def get_next(self) -> dict[str, Any] | None:
        for path in self._it:
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                continue
            blob, _ = self._lb(np.asarray(image, dtype=np.uint8))
            return {self._name: blob.copy()}
        return None

    def rewind(self) -> None:
        self._it = iter(self._images)


def _fixed_convs(model: onnx.ModelProto) -> set[str]:
    """Convs that are arithmetic, not learned: Ultralytics' DFL (1 output channel whose weights
    are 0, 1, …, reg_max-1), an expectation over a softmax of box-distance bins."""
    weights = {t.name: t for t in model.graph.initializer}
    fixed = set()
    for node in model.graph.node:
        if node.op_type != "Conv" or len(node.input) < 2 or node.input[1] not in weights:
            continue
        w = onnx.numpy_helper.to_array(weights[node.input[1]])
        if w.shape[0] == 1 and w.size > 1 and np.allclose(w.ravel(), np.arange(w.size)):
            fixed.add(node.name)
    return fixed


def tail_nodes(model: onnx.ModelProto) -> list[str]:
    """Names of the nodes after the last learned convolutions (none reachable downstream).

    Everything there mixes or decodes outputs (box pixels next to probabilities, softmax over
    DFL bins) and loses most of its precision in 8 bits; the DFL conv itself counts as tail.
    """
    nodes = list(model.graph.node)
    fixed = _fixed_convs(model)
    consumers: dict[str, list[int]] = {}
    for i, node in enumerate(nodes):
        for name in node.input:
            consumers.setdefault(name, []).append(i)
    reaches_conv = [False] * len(nodes)
    for i in reversed(_topological(nodes)):
        node = nodes[i]
        reaches_conv[i] = any(
            _learned(nodes[j], fixed) or reaches_conv[j]
            for out in node.output
            for j in consumers.get(out, [])
        )
    return [n.name for i, n in enumerate(nodes) if not reaches_conv[i] and not _learned(n, fixed)]


def silu_nodes(model: onnx.ModelProto) -> list[str]:
    """Names of the Sigmoid and Mul nodes of every SiLU, ``Mul(x, Sigmoid(x))``."""
    producer = {out: n for n in model.graph.node for out in n.output}
    names: list[str] = []
    for node in model.graph.node:
        if node.op_type != "Mul" or len(node.input) != 2:
            continue
        for x, y in (node.input, node.input[::-1]):
            sig = producer.get(y)
            if sig is not None and sig.op_type == "Sigmoid" and sig.input[0] == x:
                names += [sig.name, node.name]
                break
    return names


def end_convs(model: onnx.ModelProto, tail: set[str]) -> list[str]:
    """The first Conv fed by the graph input, and every learned Conv whose output goes into
    the tail (the last layer of each head branch): the usual "keep first and last in float"."""
    nodes = list(model.graph.node)
    producer = {out: n for n in nodes for out in n.output}
    fixed = _fixed_convs(model)
    ends = [
        n.name
        for n in nodes
        if _learned(n, fixed) and any(c.name in tail for c in nodes if set(n.output) & set(c.input))
    ]
    inputs = {i.name for i in model.graph.input}
    for n in _topological(nodes):
        node = nodes[n]
        if _learned(node, fixed):
            if any(x in inputs or x not in producer or producer[x].op_type != "Conv"
                   for x in node.input[:1]):  # fmt: skip
                ends.append(node.name)
            break
    return ends


def _learned(node: onnx.NodeProto, fixed: set[str]) -> bool:
    return node.op_type in ("Conv", "ConvTranspose") and node.name not in fixed


def _topological(nodes: Sequence[onnx.NodeProto]) -> list[int]:
    producer = {out: i for i, n in enumerate(nodes) for out in n.output}
    order: list[int] = []
    seen: set[int] = set()

    def visit(i: int) -> None:
        stack = [(i, False)]
        while stack:
            k, done = stack.pop()
            if done:
                order.append(k)
                continue
            if k in seen:
                continue
            seen.add(k)
            stack.append((k, True))
            stack.extend(
                (producer[x], False)
                for x in nodes[k].input
                if x in producer and producer[x] not in seen
            )

    for i in range(len(nodes)):
        visit(i)
    return order


def _fold_every(n_images: int) -> int:
    """A calibration fold size that leaves a non-empty last fold (onnxruntime 1.32 raises
    "No data is collected" when the image count is a multiple of it)."""
    return next((k for k in range(5, 12) if n_images % k), n_images + 1)


def _ensure_names(model: onnx.ModelProto) -> None:
    for i, node in enumerate(model.graph.node):
        if not node.name:
            node.name = f"{node.op_type}_{i}"


def check_output(src: Path, out: Path) -> None:
    """Refuse an output that cannot be written before any work (calibration takes seconds to
    minutes; a missing folder used to fail only at the end): ``out`` must be an ``.onnx`` file
    in a writable folder that exists, and neither it nor its ``.json`` manifest the input."""
    folder = out.parent
    if out.suffix.lower() != ".onnx":
        raise InputError(f"output {out}: must end in .onnx (its manifest is written beside it)")
    if not folder.is_dir():
        raise InputError(f"output {out}: no such folder {folder}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"output {out}: folder {folder} is not writable")
    for target in (out, out.with_suffix(".json")):
        if target.is_dir():
            raise InputError(f"output {out}: {target} is a folder")
        if target.exists() and src.exists() and os.path.samefile(target, src):
            raise InputError(f"output {out}: {target} is the input model; name another file")
        if target.exists() and not os.access(target, os.W_OK):
            raise InputError(f"output {out}: {target} is not writable")


def quantize(
    src: Path,
    out: Path,
    mode: Mode,
    calib_dir: Path,
    *,
    input_size: int | None = None,
    n_calib: int = 64,
    options: QuantOptions | None = None,
    manifest_path: Path | None = None,
) -> Manifest:
    """Write a quantized ``out`` (+ ``out.json`` manifest) and return its manifest."""
    opts = options or QuantOptions()
    if not src.is_file():
        raise ModelError(f"{src}: no such model file")
    check_output(src, out)
    try:
        model = onnx.load(str(src))
    except Exception as err:  # onnx raises DecodeError/ValueError on a damaged file
        raise ModelError(f"{src}: cannot load (truncated or not ONNX?): {err}") from err
    meta = {p.key: p.value for p in model.metadata_props}
    manifest, _ = find_manifest(src, meta, sha256_file(src), manifest_path)
    size = input_size or manifest.input_size
    images = calibration_images(calib_dir, n_calib)
    if len(images) < min(MIN_CALIB, n_calib):
        raise InputError(
            f"{calib_dir}: {len(images)} images; calibration needs at least "
            f"{min(MIN_CALIB, n_calib)} real images"
        )
    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 0)
    if opset < 13:
        model = version_converter.convert_version(model, 13)
    _ensure_names(model)
    with tempfile.TemporaryDirectory(prefix="sard-quant-") as tmp:
        staged, pre = Path(tmp) / "staged.onnx", Path(tmp) / "pre.onnx"
        onnx.save(model, str(staged))
        quant_pre_process(str(staged), str(pre), skip_symbolic_shape=True)  # needs sympy
        prepped = onnx.load(str(pre))
        exclude = tail_nodes(prepped) if opts.exclude_tail else []
        exclude += [n.name for n in prepped.graph.node if n.op_type in opts.exclude_ops]
        if opts.exclude_ends:
            exclude += end_convs(prepped, set(tail_nodes(prepped)))
        if opts.float_silu:
            exclude += silu_nodes(prepped)
        input_name = manifest.input_name or prepped.graph.input[0].name
        reader = _Reader(images, manifest, size, input_name)
        quantize_static(
            str(pre),
            str(out),
            reader,
            quant_format=QuantFormat.QDQ if opts.fmt == "qdq" else QuantFormat.QOperator,
            op_types_to_quantize=list(opts.op_types) if opts.op_types else None,
            per_channel=opts.per_channel,
            reduce_range=opts.reduce_range,
            activation_type=QuantType.QUInt8 if mode == "int8" else QuantType.QUInt16,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=exclude,
            calibrate_method={
                "minmax": CalibrationMethod.MinMax,
                "entropy": CalibrationMethod.Entropy,
                "percentile": CalibrationMethod.Percentile,
            }[opts.method],
            extra_options={
                "UseQDQContribOps": mode == "w8a16",
                # Histogram calibrators keep every intermediate output of every image unless
                # told to fold them in batches (64 images of YOLO11n at 640: > 14 GB). MinMax
                # is left unfolded: folded, its YOLOX int8 mAP@0.5 fell from 0.19 to 0.06.
                **(
                    {"CalibMaxIntermediateOutputs": _fold_every(len(images))}
                    if opts.method != "minmax"
                    else {}
                ),
            },
        )
    qmodel = onnx.load(str(out))
    dfl = graph_dfl.softmax_last_axis(qmodel)  # the float tail's DFL softmax, on its last axis
    base = manifest.model_copy(
        update={
            "sha256": None,
            "name": f"{manifest.name or src.name} ({mode}, {len(images)} calibration images)",
        }
    )
    entry = qmodel.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, base.model_dump_json(exclude_none=True)
    onnx.save(qmodel, str(out))
    final = base.model_copy(update={"sha256": sha256_file(out)})
    out.with_suffix(".json").write_text(final.model_dump_json(indent=2, exclude_none=True) + "\n")
    log.info(
        "model_quantized",
        src=str(src),
        out=str(out),
        mode=mode,
        calib=len(images),
        excluded=len(exclude),
        dfl_last_axis=dfl is None,
        size_in=src.stat().st_size,
        size_out=out.stat().st_size,
    )
    return final
