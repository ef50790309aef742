"""Person detection with ONNX Runtime: model manifests, pre/post-processing, tiling, quantization."""
