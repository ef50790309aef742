"""Prometheus metrics of the daemon, in a registry of its own (no global state between tests)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

from prometheus_client import (
    REGISTRY,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

if TYPE_CHECKING:
    from sard.telemetry import LinkState

_MS_BUCKETS = (0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28, 2.56, 5.12)


class Metrics:
    """Every metric `/metrics` exports; stages update them, nobody reads them back in code."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.frames = Counter("sard_frames", "Frames received from the camera.", registry=r)
        self.frames_dropped = Counter(
            "sard_frames_dropped", "Frames dropped before detection.", ["stage"], registry=r
        )
        self.frames_processed = Counter(
            "sard_frames_processed", "Frames that went through detection.", registry=r
        )
        self.inference_seconds = Histogram(
            "sard_inference_seconds", "Time of one detect() call.", buckets=_MS_BUCKETS, registry=r
        )
        self.detector_restarts = Counter(
            "sard_detector_restarts", "Executors replaced after a stuck inference.", registry=r
        )
        self.tiles = Gauge("sard_tiles_per_frame", "Detector passes of the last frame.", registry=r)
        self.detections = Counter("sard_detections", "Person detections.", registry=r)
        self.fixes = Counter("sard_fixes", "Ground fixes, by outcome.", ["status"], registry=r)
        self.tracks_confirmed = Counter(
            "sard_tracks_confirmed", "Tracks confirmed as persons.", registry=r
        )
        self.alerts = Counter("sard_alerts", "Alerts by outcome.", ["state"], registry=r)
        self.statustext = Counter("sard_statustext", "STATUSTEXT messages sent.", registry=r)
        self.camera_online = Gauge("sard_camera_online", "1 while frames arrive.", registry=r)
        self.loop_lag = Histogram(
            "sard_loop_lag_seconds", "Event-loop scheduling lag.", buckets=_MS_BUCKETS, registry=r
        )

    def watch_link(self, state: Callable[[], LinkState]) -> None:
        """Export the link's state, stream ages and packet loss, read from ``state()`` at each
        scrape (a gauge set by a periodic task would lag the link by its period)."""
        self.registry.register(_LinkCollector(state))

    def loop_lag_p99(self) -> tuple[float, int]:
        """The loop-lag p99 as the upper edge of its histogram bucket (s), and the count."""
        buckets = [
            (float(s.labels["le"]), s.value)
            for m in self.registry.collect()
            if m.name == "sard_loop_lag_seconds"
            for s in m.samples
            if s.name.endswith("_bucket")
        ]
        total = buckets[-1][1]
        edge = next((le for le, count in buckets if count >= 0.99 * total), float("inf"))
        return edge, int(total)

    def render(self) -> bytes:
        """This service's metrics, then the process-wide default registry: the detector's
        (`sard.detect.metrics`) and prometheus-client's process collector (RSS, open files)."""
        return generate_latest(self.registry) + generate_latest(REGISTRY)


class _LinkCollector(Collector):
    def __init__(self, state: Callable[[], LinkState]) -> None:
        self._state = state

    def describe(self) -> list[object]:
        return []  # collected on demand only: the hub may not be running yet

    def collect(self) -> Iterator[CounterMetricFamily | GaugeMetricFamily]:
        s = self._state()
        yield GaugeMetricFamily(
            "sard_link_up", "1 while the autopilot heartbeat is fresh.", value=int(s.connected)
        )
        age = GaugeMetricFamily(
            "sard_link_stream_age_seconds",
            "Age of the newest sample per stream.",
            labels=["stream"],
        )
        for name, stream in s.streams.items():
            if stream.age_s is not None:
                age.add_metric([name], stream.age_s)
        yield age
        if s.socket is not None:
            yield CounterMetricFamily(
                "sard_link_foreign_datagrams",
                "Datagrams refused because they came from another address than the autopilot's.",
                value=s.socket.foreign,
            )
        if s.loss is None:
            return
        yield CounterMetricFamily(
            "sard_link_packets_duplicated",
            "MAVLink messages that repeated a recent sequence number (duplicated or late).",
            value=s.loss.duplicates,
        )
        yield CounterMetricFamily(
            "sard_link_packets_received",
            "MAVLink messages received from the autopilot (counted by sequence number).",
            value=s.loss.received,
        )
        yield CounterMetricFamily(
            "sard_link_packets_lost",
            "MAVLink messages lost on the way in (sequence-number gaps).",
            value=s.loss.lost,
        )
        if s.loss.window_loss is not None:
            yield GaugeMetricFamily(
                "sard_link_packet_loss_ratio",
                "Lost / (received + lost) over the last 60 s.",
                value=s.loss.window_loss,
            )
