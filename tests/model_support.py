"""The project's own models (models/), for the tests that run them."""

from __future__ import annotations

from pathlib import Path

import pytest

from sard.detect.store import BUNDLED_MODELS


def bundled_model(kind: str) -> Path:
    """The committed model for camera ``kind``; the test is skipped where the checkout lacks it."""
    path = BUNDLED_MODELS[kind]
    if not path.is_file():
        pytest.skip(f"the project's {kind} model is not in this checkout ({path})")
    return path
