"""What models this machine has: the store's and the project's own, each with what its manifest
and model card say (`sard model list`).

Nothing is run: a manifest is read from its sidecar, else from the ONNX metadata (the graph is
parsed, not loaded into onnxruntime), else the built-in one for the file's sha256. A model
whose manifest cannot be found or does not match is listed with the reason, not skipped.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from sard.detect import store
from sard.detect.manifest import Manifest, find_manifest, sha256_file, sidecar_paths
from sard.errors import ModelError

Where = Literal["store", "project", "configured"]

_CARD_LICENCE = re.compile(r"^licen[cs]e:\s*(?:\*\*([^*\n]+)\*\*|(\S+))", re.I | re.M)
"""A model card's ``Licence: **AGPL-3.0** — …`` line (docs/models.md)."""


@dataclass(frozen=True, slots=True)
class ModelEntry:
    """One model file and what is known about it."""

    path: Path
    where: Where
    bytes: int
    sha256: str
    manifest: Manifest | None
    manifest_source: str | None
    licence: str | None
    card: Path | None
    camera_kind: str | None
    """The `camera.kind` a project model is the default for (None for others)."""
    default: bool
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        m = self.manifest
        return {
            "name": self.path.name,
            "path": str(self.path),
            "where": self.where,
            "bytes": self.bytes,
            "sha256": self.sha256,
            "title": m.name if m else None,
            "head": m.head if m else None,
            "input_size": m.input_size if m else None,
            "dynamic": m.dynamic if m else None,
            "classes": len(m.classes) if m else None,
            "licence": self.licence,
            "manifest": self.manifest_source,
            "card": str(self.card) if self.card else None,
            "camera_kind": self.camera_kind,
            "default": self.default,
            "error": self.error,
        }


def _metadata(path: Path) -> dict[str, str]:
    """The ONNX metadata, for a model without a sidecar manifest (onnx parses the file)."""
    if any(side.is_file() for side in sidecar_paths(path)):
        return {}  # the sidecar comes first: no need to parse the graph
    import onnx  # only here: parsing is what takes the time

    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as err:  # onnx raises DecodeError/ValueError on a damaged file
        raise ModelError(f"cannot parse (truncated or not ONNX?): {err}") from err
    return {p.key: p.value for p in model.metadata_props}


def _card_licence(card: Path | None) -> str | None:
    if card is None:
        return None
    found = _CARD_LICENCE.search(card.read_text(encoding="utf-8", errors="replace")[:4000])
    return (found.group(1) or found.group(2)).strip() if found else None


def describe(path: Path, where: Where, *, default: bool, kind: str | None = None) -> ModelEntry:
    """Everything `sard model list` shows of one file; a bad file carries its ``error``."""
    card = path.with_suffix(".md")
    card_path = card if card.is_file() else None
    digest = sha256_file(path)
    manifest: Manifest | None = None
    source: str | None = None
    error: str | None = None
    try:
        manifest, source = find_manifest(path, _metadata(path), digest)
    except ModelError as err:
        error = str(err)
    licence = (manifest.licence if manifest else None) or _card_licence(card_path)
    return ModelEntry(path, where, path.stat().st_size, digest, manifest, source, licence,
                      card_path, kind, default, error)  # fmt: skip


def list_models(default: Path | None) -> list[ModelEntry]:
    """The store's models, then the project's (a source checkout), then ``default`` when it is
    neither (a configured path or ``$SARD_MODEL``); ``default`` is marked."""
    chosen = default.resolve() if default is not None else None
    seen: set[Path] = set()
    entries: list[ModelEntry] = []

    def add(path: Path, where: Where, kind: str | None = None) -> None:
        real = path.resolve()
        if real in seen:
            return
        seen.add(real)
        entries.append(describe(path, where, default=real == chosen, kind=kind))

    for path in store.store_models():
        add(path, "store")
    for kind, path in store.BUNDLED_MODELS.items():
        if path.is_file():
            add(path, "project", kind)
    for path in store.NAMED_MODELS:
        if path.is_file():
            add(path, "project")
    if default is not None and default.is_file():
        add(default, "configured")
    return entries
