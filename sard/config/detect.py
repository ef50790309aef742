"""`[detect]`: the person detector and how frames are fed to it."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import Field, field_validator

from sard.config.base import Section

TILING_PATTERN = r"^(off|auto|[1-9][0-9]?x[1-9][0-9]?)$"
"""`detect.tiling` and a manifest's `operating_point.tiling`: ``off``, ``auto`` or ``RxC``."""
_TILING = re.compile(TILING_PATTERN)
_PROVIDER = re.compile(r"^[A-Z][A-Za-z0-9]*ExecutionProvider$")

Merge = Literal["nms", "nmm"]
"""How tile results are merged (`sard.detect.postprocess`: ``nms`` or ``nmm``)."""

POINT_KEYS = ("input_size", "conf", "tiling", "tile_merge", "merge_threshold", "min_person_px")
"""The keys of a model's operating point: left unset, they take the model manifest's
(`sard.detect.operating`); the example config leaves them commented out."""

DEFAULT_PROVIDERS = ("CPUExecutionProvider",)
"""ONNX Runtime's own CPU provider: in every onnxruntime build."""


class DetectConfig(Section):
    """ONNX detector settings; the model is found via this, then `$SARD_MODEL`, then the store.

    The keys of the model's operating point (`input_size`, `conf`, `tiling`, `tile_merge`,
    `merge_threshold`, `min_person_px`) left unset here take the model manifest's
    `operating_point` where it has one, else the defaults below (docs/detection.md).
    """

    model: str | None = Field(
        None,
        max_length=4096,
        description="Path of the ONNX model (a `<model>.json` manifest beside it), or the name "
        "of one in the model store or the project's `models/`, with or without `.onnx` (`sard "
        "model list`; `yolo11n-land-rgb` for a land search: more people found, not for water); "
        "none = `$SARD_MODEL`, then the project's model for `camera.kind` (a source checkout), "
        "then the model store.",
    )
    conf: float = Field(
        0.25, gt=0, le=1, description="Score threshold for a detection (unset: the model's)."
    )
    iou: float = Field(0.45, gt=0, le=1, description="IoU threshold of non-max suppression.")
    input_size: int | None = Field(
        None,
        ge=32,
        le=4096,
        description="Model input size for dynamic models (unset: the model's).",
    )
    tiling: str = Field(
        "auto",
        description="`off`, `auto` (from ground sampling distance) or `RxC`, e.g. `2x3` (unset: "
        "the model's).",
    )
    tile_overlap: float = Field(0.2, ge=0, lt=0.9, description="Overlap between tiles (fraction).")
    max_tiles: int = Field(12, ge=1, le=64, description="Cap on tiles per frame in `auto` mode.")
    full_frame_pass: bool = Field(True, description="Also run the whole frame when tiling.")
    min_person_px: float = Field(
        32.0,
        gt=0,
        le=1024,
        description="`auto` tiles until a 1.7 m person spans this many px (unset: the model's).",
    )
    max_detections: int = Field(100, ge=1, le=10000, description="Cap on detections per frame.")
    threads: int = Field(2, ge=1, le=64, description="onnxruntime intra-op threads.")
    rect: bool = Field(
        True,
        description="Models with free input height and width: letterbox each pass to its "
        "aspect (long side = input size, short side rounded up to the stride) instead of a "
        "square: the same scale, fewer padded pixels, a faster run.",
    )
    uint8_input: bool = Field(
        False,
        description="Feed the model the frame's own uint8 BGR pixels and let the graph "
        "convert them (Cast, scale, transpose prepended in memory at load; the file is not "
        "changed). On a 2-core CPU it moves the work into ONNX Runtime and a frame takes "
        "1.11x the time of the default (docs/detection.md); for NPU execution providers "
        "that take uint8 natively. Off, or for a model whose input is not float "
        "[N, 3, H, W]: the float blob is built in Python, in row bands on all cores.",
    )
    manifest: str | None = Field(
        None,
        max_length=4096,
        description="Path of a manifest JSON for the model (none = sidecar, ONNX metadata, "
        "then the built-in manifests of known models).",
    )
    tile_merge: Merge = Field(
        "nmm",
        description="How tile results are merged: `nms` (suppress) or `nmm` (greedy merge of "
        "boxes cut by tile borders into their union); unset: the model's.",
    )
    merge_threshold: float = Field(
        0.5,
        gt=0,
        le=1,
        description="`nmm`: intersection over the smaller box that merges two (unset: the "
        "model's).",
    )
    providers: list[str] = Field(
        default_factory=lambda: list(DEFAULT_PROVIDERS),
        min_length=1,
        max_length=8,
        description="ONNX Runtime execution providers, in order of preference, e.g. "
        '`["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]` on a '
        "Jetson; one this onnxruntime build lacks fails the model load, naming those it has.",
    )

    masks: list[list[tuple[float, float]]] = Field(
        default_factory=list,
        max_length=32,
        description="Image masks: polygons of (x, y) in normalised image coordinates (0..1, y "
        "down), e.g. `[[[0.0, 0.8], [1.0, 0.8], [1.0, 1.0], [0.0, 1.0]]]` for landing gear along "
        "the bottom; a detection whose box's bottom centre lies inside one is dropped.",
    )

    @field_validator("masks")
    @classmethod
    def _mask_polygons(
        cls, value: list[list[tuple[float, float]]]
    ) -> list[list[tuple[float, float]]]:
        for i, polygon in enumerate(value):
            if not 3 <= len(polygon) <= 64:
                raise ValueError(f"mask {i}: a polygon has 3 to 64 points")
            if not all(0.0 <= c <= 1.0 for point in polygon for c in point):
                raise ValueError(f"mask {i}: coordinates are normalised, 0 to 1")
        return value

    @field_validator("providers")
    @classmethod
    def _provider_names(cls, value: list[str]) -> list[str]:
        bad = [p for p in value if not _PROVIDER.match(p)]
        if bad:
            raise ValueError(
                f"{bad[0]!r} is not an execution provider name (`…ExecutionProvider`, "
                "e.g. CUDAExecutionProvider)"
            )
        if len(set(value)) != len(value):
            raise ValueError("a provider is listed twice")
        return value

    @field_validator("tiling")
    @classmethod
    def _tiling_form(cls, value: str) -> str:
        if not _TILING.match(value):
            raise ValueError("must be 'off', 'auto' or 'RxC' such as '2x3'")
        return value
