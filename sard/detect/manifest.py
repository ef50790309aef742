"""Model manifests: what a detector ONNX file expects and what its output means.

A manifest is found, in order: a path given explicitly (``--manifest``); a sidecar JSON beside
the model (``<model>.json`` or ``<model>.onnx.json``); a ``sard_manifest`` JSON entry in the
ONNX metadata; a built-in manifest for a known model keyed by its sha256; and last, an
Ultralytics export recognised from its own metadata (``task=detect``, ``names``, ``imgsz``).

Example (the built-in YOLOX-nano manifest)::

    {"head": "yolox", "input_size": 640, "dynamic": true, "stride": 32,
     "channel_order": "bgr", "scale": "raw", "letterbox": "top-left", "pad_value": 114,
     "classes": ["person", ...], "person_classes": [0], "strides": [8, 16, 32],
     "sha256": "308d…", "licence": "Apache-2.0"}

A manifest may carry the model's **operating point** (``operating_point``: score threshold,
tiling, merge, the person size it was tuned for; with ``input_size`` it is what the model runs
at unless a flag or the config says otherwise: `sard.detect.operating`).
"""

from __future__ import annotations

import ast
import hashlib
import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sard.config.detect import TILING_PATTERN, Merge
from sard.errors import ModelError

Head = Literal["ultralytics", "yolov5", "yolox"]

COCO_CLASSES: tuple[str, ...] = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog",
    "horse", "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "backpack", "umbrella",
    "handbag", "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite",
    "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket", "bottle",
    "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich",
    "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch",
    "potted plant", "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote",
    "keyboard", "cell phone", "microwave", "oven", "toaster", "sink", "refrigerator", "book",
    "clock", "vase", "scissors", "teddy bear", "hair drier", "toothbrush",
)  # fmt: skip


class OperatingPoint(BaseModel):
    """The `[detect]` values a model was tuned and measured at (each optional, each bounded as
    its `[detect]` key): what `sard.detect.operating` fills in where the user set nothing."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    conf: float | None = Field(None, gt=0, le=1, description="Score threshold of a detection.")
    tiling: str | None = Field(
        None, pattern=TILING_PATTERN, description="`off`, `auto` (by ground sampling distance) "
        "or `RxC`."
    )  # fmt: skip
    tile_merge: Merge | None = Field(None, description="Tile results merged by `nms` or `nmm`.")
    merge_threshold: float | None = Field(
        None, gt=0, le=1, description="`nmm`: intersection over the smaller box that merges."
    )
    min_person_px: float | None = Field(
        None, gt=0, le=1024, description="Person height at model input it was tuned for (px)."
    )


class Manifest(BaseModel):
    """How to feed a detector and decode its output (validated; unknown keys are refused)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    head: Head = Field(
        description="Output layout: ultralytics [1,4+nc,N], yolov5 [1,N,5+nc], "
        "yolox raw grid [1,N,5+nc] needing stride decoding."
    )
    input_size: int = Field(640, ge=32, le=4096, description="Default square input side, px.")
    dynamic: bool = Field(False, description="The model accepts other input sizes.")
    stride: int = Field(32, ge=1, le=256, description="Dynamic sizes must be multiples of this.")
    channel_order: Literal["rgb", "bgr"] = Field("rgb", description="Channel order of the input.")
    scale: Literal["div255", "raw"] = Field("div255", description="Pixels /255 or raw 0–255.")
    letterbox: Literal["center", "top-left"] = Field("center", description="Image placement.")
    pad_value: int = Field(114, ge=0, le=255, description="Letterbox padding grey level.")
    classes: tuple[str, ...] = Field(COCO_CLASSES, min_length=1, description="Class names.")
    person_classes: tuple[int, ...] = Field((0,), min_length=1, description="Ids kept.")
    strides: tuple[int, ...] = Field((8, 16, 32), min_length=1, description="YOLOX grid strides.")
    input_name: str | None = Field(None, description="Input tensor name (default: the first).")
    sha256: str | None = Field(None, pattern=r"^[0-9a-f]{64}$", description="Hash of the file.")
    licence: str | None = Field(None, max_length=200, description="Licence of the weights.")
    name: str | None = Field(None, max_length=200, description="Human-readable model name.")
    operating_point: OperatingPoint = Field(
        default_factory=OperatingPoint,
        description="The `[detect]` values it runs at unless told otherwise (with `input_size`).",
    )

    def model_post_init(self, context: Any, /) -> None:
        bad = [c for c in self.person_classes if not 0 <= c < len(self.classes)]
        if bad:
            raise ValueError(f"person_classes {bad} outside 0..{len(self.classes) - 1}")

    @property
    def num_classes(self) -> int:
        return len(self.classes)


YOLOX_NANO = Manifest(
    name="YOLOX-nano COCO (Megvii), dynamic H/W",
    head="yolox",
    input_size=640,
    dynamic=True,
    channel_order="bgr",
    scale="raw",
    letterbox="top-left",
    sha256="308d230399a894dc1421c181c18236fca583a299f3ea77d0aa0c4a68dcc8e6ec",
    licence="Apache-2.0",
)
YOLO11N = Manifest(
    name="YOLO11n COCO (Ultralytics), dynamic square",
    head="ultralytics",
    input_size=640,
    dynamic=True,
    channel_order="rgb",
    scale="div255",
    letterbox="center",
    sha256="933049bc649bd6ae6cf477b18e586db93b7f18ed27650755ae08e848ca873ea6",
    licence="AGPL-3.0",
)
KNOWN: dict[str, Manifest] = {m.sha256: m for m in (YOLOX_NANO, YOLO11N) if m.sha256}
"""Built-in manifests of the models in ``../shared/models``, keyed by sha256."""

METADATA_KEY = "sard_manifest"


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()


def parse_manifest(data: Any, source: str) -> Manifest:
    """Validate a manifest mapping; the error names the source and the first bad field."""
    if not isinstance(data, dict):
        raise ModelError(f"{source}: manifest must be a JSON object")
    try:
        return Manifest.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "manifest"
        raise ModelError(f"{source}: manifest {where}: {first['msg']}") from err


def read_manifest_file(path: Path) -> Manifest:
    """Load a manifest JSON file."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ModelError(f"{path}: cannot read manifest: {err}") from err
    return parse_manifest(data, str(path))


def sidecar_paths(model: Path) -> tuple[Path, Path]:
    """The two sidecar names looked for: ``<stem>.json`` and ``<name>.json``."""
    return model.with_suffix(".json"), model.with_name(model.name + ".json")


def _from_metadata(meta: dict[str, str], source: str) -> Manifest | None:
    if METADATA_KEY in meta:
        try:
            data = json.loads(meta[METADATA_KEY])
        except json.JSONDecodeError as err:
            raise ModelError(f"{source}: bad {METADATA_KEY} metadata: {err}") from err
        return parse_manifest(data, f"{source} metadata")
    if meta.get("task") == "detect" and "names" in meta:
        # An Ultralytics export: its own metadata says enough (names, imgsz, dynamic).
        try:
            names = ast.literal_eval(meta["names"])
            imgsz = ast.literal_eval(meta.get("imgsz", "[640, 640]"))
            args = ast.literal_eval(meta.get("args", "{}"))
        except (ValueError, SyntaxError) as err:
            raise ModelError(f"{source}: unreadable Ultralytics metadata: {err}") from err
        classes = tuple(str(names[i]) for i in sorted(names))
        person = tuple(i for i, n in enumerate(classes) if n == "person") or (0,)
        return parse_manifest(
            {
                "head": "ultralytics",
                "input_size": int(max(imgsz)),
                "dynamic": bool(args.get("dynamic", False)),
                "stride": int(meta.get("stride", 32)),
                "classes": classes,
                "person_classes": person,
                "licence": meta.get("license"),
                "name": meta.get("description", "").strip() or None,
            },
            f"{source} metadata",
        )
    return None


def find_manifest(
    model: Path, metadata: dict[str, str], sha256: str, explicit: Path | None = None
) -> tuple[Manifest, str]:
    """The manifest for ``model`` and where it came from (see the module doc for the order).

    A manifest that names a sha256 different from the file's is refused: the model is not the
    one the manifest describes (a truncated or replaced file).
    """
    found: tuple[Manifest, str] | None = None
    if explicit is not None:
        found = read_manifest_file(explicit), str(explicit)
    if found is None:
        for side in sidecar_paths(model):
            if side.is_file():
                found = read_manifest_file(side), str(side)
                break
    if found is None:
        meta = _from_metadata(metadata, str(model))
        if meta is not None and METADATA_KEY in metadata:
            found = meta, "onnx-metadata"
        elif sha256 in KNOWN:
            found = KNOWN[sha256], "built-in"
        elif meta is not None:
            found = meta, "ultralytics-metadata"
    if found is None:
        raise ModelError(
            f"{model}: no manifest: write {sidecar_paths(model)[0].name} beside it (see "
            f"docs/detection.md), embed '{METADATA_KEY}' ONNX metadata, or pass --manifest"
        )
    manifest, source = found
    if manifest.sha256 is not None and manifest.sha256 != sha256:
        raise ModelError(
            f"{model}: sha256 {sha256[:12]}… does not match its manifest ({source}: "
            f"{manifest.sha256[:12]}…): truncated or wrong file; re-download it"
        )
    return manifest, source
