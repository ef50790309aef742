"""Person detection with ONNX Runtime: manifests, pre/post-processing, tiling, quantization.

Public API (see docs/detection.md): `resolve_model`, `Detector` (``load``/``from_config``,
``detect(frame_bgr, alt_m, hfov_deg) -> DetectResult``), `Detection`, `DetectResult`,
`DetectorExecutor` (the daemon's detector thread: one frame at a time, off the event loop).
"""
