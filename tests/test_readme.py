"""The README's licence note and deployment section say what the project holds (issue 16 §5).

The licence note said only "detector weights are not part of sard", while a checkout runs on
the project's own AGPL-3.0 models by default, one with research-only fine-tune data. These
tests hold the README to the model cards, the manifests and the store's default, and its
deployment section's links, section names and config keys to the docs and the config.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from sard.config import SardConfig
from sard.detect.store import BUNDLED_MODELS

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text(encoding="utf-8")


def _section(title: str) -> str:
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", README + "\n## ", re.M | re.S)
    assert match is not None, f"README has no section {title!r}"
    return match.group(1)


def test_the_licence_note_says_what_the_bundled_models_are() -> None:
    note = " ".join(_section("Licence").split())
    assert "AGPL-3.0" in note and "for research" in note and "picked by default" in note
    for kind, path in BUNDLED_MODELS.items():
        rel = str(path.relative_to(REPO))
        assert rel in note, rel  # each default the store picks in a checkout is named
        manifest = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
        assert manifest["licence"] == "AGPL-3.0", kind
        card = path.with_suffix(".md").read_text(encoding="utf-8")
        assert "Licence: **AGPL-3.0**" in card, kind
    rgb_card = BUNDLED_MODELS["rgb"].with_suffix(".md").read_text(encoding="utf-8")
    assert "for research" in rgb_card  # the fact the note repeats


def test_the_deployment_section_links_docs_sections_and_keys_that_exist() -> None:
    text = _section("Deploying on a Raspberry Pi 5 / Jetson")
    flat = " ".join(text.split())
    for topic in ("Install", "Camera", "Serial link", "ground station", "execution providers"):
        assert topic.lower() in flat.lower(), topic
    docs = set(re.findall(r"`(docs/[a-z]+\.md)`", text))
    assert {"docs/deploy.md", "docs/link.md", "docs/camera.md", "docs/detection.md"} <= docs
    for doc in docs:
        assert (REPO / doc).is_file(), doc
    named = re.findall(r"`(docs/[a-z]+\.md)`,? \(?\"([^\"]+)\"", flat)
    assert len(named) >= 3, named  # the sections it sends the reader to
    for doc, heading in named:
        headings = re.findall(r"^#+ (.+)$", (REPO / doc).read_text(encoding="utf-8"), re.M)
        assert heading in headings, (doc, heading)
    keys = re.findall(r"`(camera|detect|telemetry)\.([a-z_]+)", text)
    assert len(keys) >= 5, keys
    for section, key in keys:
        assert key in type(getattr(SardConfig(), section)).model_fields, f"{section}.{key}"
