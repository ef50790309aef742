"""Helpers shared by the detector tests that run ONNX graphs directly."""

from __future__ import annotations

import onnx
import onnxruntime as ort


def session(model: onnx.ModelProto | str) -> ort.InferenceSession:
    """A one-thread CPU session on a file path or an in-memory graph."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.log_severity_level = 3
    data = model if isinstance(model, str) else model.SerializeToString()
    return ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
