"""The daemon's metrics: one registry per `Metrics`, one name per series, read with `value`."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from sard.detect.detector import DetectResult
from sard.detect.tiling import TilePlan
from sard.health import Metrics

SARD = Path(__file__).resolve().parents[1] / "sard"
PROMETHEUS_METRICS = {"Counter", "Gauge", "Histogram", "Summary", "Info", "Enum"}


def _result(reason: str = "auto-tiled", passes: int = 5, ms: float = 120.0) -> DetectResult:
    tiles = tuple((0, 0, 10, 10) for _ in range(passes - 1))
    return DetectResult([], TilePlan(tiles, True, 2, 2, reason, 20.0), ms, ms / 2)


def test_the_detector_series_are_recorded_into_the_registry_they_are_given() -> None:
    ours, theirs = Metrics(), Metrics()
    ours.detected(_result())
    assert ours.value("sard_detect_frames_total", decision="auto-tiled") == 1
    assert ours.value("sard_detect_passes_total") == 5
    assert ours.value("sard_detect_tiles_sum") == 5
    assert ours.value("sard_detect_seconds_sum") == pytest.approx(0.12)
    assert ours.value("sard_detect_seconds_bucket", le="0.2") == 1
    for name in ("sard_detect_passes_total", "sard_detect_seconds_count"):
        assert theirs.value(name) == 0  # nothing shared between two services
    assert b"sard_detect_passes_total 0.0" in theirs.render()


def test_each_series_has_one_name() -> None:
    text = Metrics().render().decode()
    for kept in ("sard_detect_seconds", "sard_detect_tiles", "sard_frames_dropped_total"):
        assert f"# TYPE {kept} " in text
    for gone in ("sard_inference_seconds", "sard_tiles_per_frame", "sard_detect_dropped_frames"):
        assert gone not in text
    assert "process_resident_memory_bytes" in text  # the process collector, in our registry


def test_value_reads_a_sample_zero_before_the_first_count_and_refuses_a_typo() -> None:
    m = Metrics()
    m.frames.inc(3)
    assert m.value("sard_frames_total") == 3
    assert m.value("sard_frames_dropped_total", stage="camera") == 0
    m.frames_dropped.labels(stage="camera").inc(2)
    assert m.value("sard_frames_dropped_total", stage="camera") == 2
    with pytest.raises(KeyError, match="sard_frames_droped_total"):
        m.value("sard_frames_droped_total", stage="camera")


def _module_level_metrics(path: Path) -> list[str]:
    """``Counter(…)``-like calls in ``path`` outside any function or class."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = []
    for stmt in tree.body:
        if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            continue
        for node in ast.walk(stmt):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
                if name in PROMETHEUS_METRICS:
                    found.append(f"{path.relative_to(SARD.parent)}:{node.lineno} {name}(")
    return found


def test_no_module_level_prometheus_metric_in_sard() -> None:
    found = [hit for path in sorted(SARD.rglob("*.py")) for hit in _module_level_metrics(path)]
    assert found == []
