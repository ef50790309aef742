"""Opening a model: the ONNX Runtime session, its execution providers, and the graph adaptations.

Every session sard opens is made here (`file_session`, `open_model`), so the execution providers
are chosen in one place (`detect.providers`: CUDA or TensorRT on a Jetson, an NPU's provider,
the CPU by default). `open_model` reads the graph once and, in memory, drops the final transpose
of a ``[1, N, 5+nc]`` head (`sard.detect.graph_output`) and, if asked, prepends the uint8 NHWC
input (`sard.detect.graph_input`); a graph that cannot be adapted is opened as the file is (the
reason is logged). A model that needs no adaptation (sard's own: a YOLOv8/11 head, float input)
is read by ONNX Runtime alone: the `onnx` package (~0.9 s to import) is not loaded at all.
Every failure is a one-line `ModelError`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import onnxruntime as ort
import structlog

from sard.config.detect import DEFAULT_PROVIDERS
from sard.detect.manifest import Manifest, find_manifest, sidecar_paths

if TYPE_CHECKING:
    import onnx
from sard.errors import ModelError

log = structlog.get_logger("sard.detect")


def session_options(threads: int) -> ort.SessionOptions:
    """Options of the detector's session: ``threads`` intra-op threads, sequential, no spin."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    # No busy-waiting between runs: the detector shares the CPU with capture, tracking and
    # the link, and spinning pool threads would steal it from them (and from other sessions).
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return opts


def check_providers(providers: Sequence[str]) -> list[str]:
    """``providers`` as a list, or a `ModelError` naming those this onnxruntime lacks and
    listing what it has (ONNX Runtime itself would only warn and fall back to the CPU)."""
    available = ort.get_available_providers()
    missing = [p for p in providers if p not in available]
    if missing:
        raise ModelError(
            f"detect.providers: {', '.join(missing)} not available in this onnxruntime "
            f"(available: {', '.join(available)})"
        )
    return list(providers)


def _session(
    model: Path | bytes, opts: ort.SessionOptions | None, providers: Sequence[str]
) -> ort.InferenceSession:
    """The one place a session is made: ``model`` (a file or a serialised graph) on
    ``providers``, in order (nodes a provider cannot run fall back to the CPU's)."""
    source = str(model) if isinstance(model, Path) else model
    return ort.InferenceSession(source, opts, providers=list(providers))


def file_session(
    path: Path, opts: ort.SessionOptions | None = None, providers: Sequence[str] = DEFAULT_PROVIDERS
) -> ort.InferenceSession:
    """The session on the file as it is; a file ONNX Runtime refuses is a `ModelError`."""
    check_providers(providers)
    try:
        return _session(path, opts, providers)
    except Exception as err:  # onnxruntime raises its own untyped Fail/InvalidProtobuf
        reason = str(err).strip().splitlines()[0][:200]
        raise ModelError(f"{path}: cannot load (truncated or not ONNX?): {reason}") from err


@dataclass(frozen=True, slots=True)
class OpenedModel:
    """A session with the manifest that describes it and what was adapted in memory."""

    session: ort.InferenceSession
    manifest: Manifest
    source: str
    """Where the manifest came from (sidecar, metadata, built-in…)."""
    uint8_input: bool
    output_transposed: bool


_ADAPTED_HEADS = ("yolox", "yolov5")
"""Heads whose final transpose `graph_output` drops."""


def _read_graph(path: Path) -> onnx.ModelProto | None:
    """The model as a protobuf, or None where onnx cannot read it (ORT then says why)."""
    import onnx

    try:
        return onnx.load(str(path))
    except Exception:  # DecodeError, OSError, ValueError…: reported by the session's load
        return None


def open_model(
    path: Path,
    opts: ort.SessionOptions,
    *,
    digest: str,
    explicit: Path | None,
    uint8: bool,
    providers: Sequence[str] = DEFAULT_PROVIDERS,
) -> OpenedModel:
    """The session on ``path``, read once and adapted in memory (see the module doc); the
    manifest is ``explicit`` or found by `find_manifest` (``digest`` picks a built-in one)."""
    check_providers(providers)
    known: tuple[Manifest, str] | None = None
    if explicit is not None or any(side.is_file() for side in sidecar_paths(path)):
        known = find_manifest(path, {}, digest, explicit)  # these win over the metadata
    if not uint8 and (known is None or known[0].head not in _ADAPTED_HEADS):
        # nothing to adapt, or nothing known before the file's own metadata is read: ONNX
        # Runtime reads the file; only a head that turns out to need adapting reads it again
        session = file_session(path, opts, providers)
        if known is None:
            meta = dict(session.get_modelmeta().custom_metadata_map)
            known = find_manifest(path, meta, digest, explicit)
        if known[0].head not in _ADAPTED_HEADS:
            return OpenedModel(session, known[0], known[1], False, False)
        del session
    return _adapted(path, opts, digest=digest, explicit=explicit, uint8=uint8,
                    providers=providers, known=known)  # fmt: skip


def _adapted(
    path: Path,
    opts: ort.SessionOptions,
    *,
    digest: str,
    explicit: Path | None,
    uint8: bool,
    providers: Sequence[str],
    known: tuple[Manifest, str] | None,
) -> OpenedModel:
    """`open_model` for a graph to adapt: read with onnx, changed in memory, opened from bytes."""
    from sard.detect import graph_input, graph_output

    model = _read_graph(path)
    if model is None:  # onnx cannot parse it: ONNX Runtime's own load says why
        session = file_session(path, opts, providers)
        meta = dict(session.get_modelmeta().custom_metadata_map)
        man, source = known or find_manifest(path, meta, digest, explicit)
        return OpenedModel(session, man, source, False, False)
    meta = {p.key: p.value for p in model.metadata_props}
    man, source = known or find_manifest(path, meta, digest, explicit)
    transposed = False
    if man.head in _ADAPTED_HEADS:
        reason = graph_output.drop_final_transpose(model)
        transposed = reason is None
        if reason is not None:
            log.debug("detector_output_kept", model=str(path), reason=reason)
    nhwc = False
    if uint8:
        reason = graph_input.adapt(model, man, man.input_name)
        nhwc = reason is None
        if reason is not None:
            log.info("detector_float_input", model=str(path), reason=reason)
    if not (transposed or nhwc):
        return OpenedModel(file_session(path, opts, providers), man, source, False, False)
    try:
        session = _session(model.SerializeToString(), opts, providers)
    except Exception as err:  # an op or opset the adapted graph trips on: the file as it is
        log.info("detector_graph_kept", model=str(path), reason=str(err).splitlines()[0][:200])
        return OpenedModel(file_session(path, opts, providers), man, source, False, False)
    return OpenedModel(session, man, source, nhwc, transposed)


def input_dims(session: ort.InferenceSession, name: str | None, nhwc: bool) -> tuple[str, Any, Any]:
    """The image input's name and its height and width dims (an int, or a symbolic name)."""
    inputs = session.get_inputs()
    chosen = next((i for i in inputs if i.name == name), None) if name else inputs[0]
    if chosen is None:
        raise ModelError(f"model has no input {name!r} (inputs: {[i.name for i in inputs]})")
    shape = list(chosen.shape)
    if len(shape) != 4:
        raise ModelError(f"input {chosen.name} has shape {shape}; expected [1, 3, H, W]")
    return (chosen.name, shape[1], shape[2]) if nhwc else (chosen.name, shape[2], shape[3])


def input_size(
    path: Path, manifest: Manifest, dim_h: Any, dim_w: Any, asked: int | None
) -> tuple[int, bool]:
    """The input size to run at and whether the session takes any aspect: a fixed input
    wins (and refuses another ``asked`` size), else ``asked`` or the manifest's, which must be
    a multiple of the stride."""
    size = asked or manifest.input_size
    fixed = [d for d in (dim_h, dim_w) if isinstance(d, int)]
    if fixed:
        if asked is not None and any(d != asked for d in fixed):
            raise ModelError(f"{path}: fixed input {dim_w}x{dim_h}; input size {asked} refused")
        size = int(fixed[0])
    elif size % manifest.stride:
        raise ModelError(
            f"{path}: input size {size} refused: must be a multiple of {manifest.stride}"
        )
    return size, manifest.dynamic and not fixed
