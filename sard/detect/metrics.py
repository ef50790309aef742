"""Prometheus metrics of the detector (default registry; the health endpoint exports it)."""

from __future__ import annotations

from prometheus_client import Counter, Histogram

FRAMES = Counter(
    "sard_detect_frames", "Frames run through the detector, by tiling decision.", ["decision"]
)
PASSES = Counter("sard_detect_passes", "session.run calls (tiles + full-frame passes).")
LATENCY = Histogram(
    "sard_detect_seconds",
    "Wall time of one detect() call.",
    buckets=(0.01, 0.025, 0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2),
)
TILES = Histogram(
    "sard_detect_tiles", "Passes per frame.", buckets=(1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 65)
)
DROPPED = Counter("sard_detect_dropped_frames", "Frames replaced by a newer one before inference.")
