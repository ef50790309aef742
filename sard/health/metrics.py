"""Prometheus metrics of the daemon, in one registry of its own, injected where they are recorded.

No module-level metric anywhere: a `Metrics` is made per `Service` (so tests and a demo beside a
daemon share nothing), and what runs without a daemon (`sard detect`, replay, bench) records
nothing. The detector itself stays free of metrics: its `DetectResult` says what a frame cost
(decision, passes, time), and the daemon records it here (`detected`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    GCCollector,
    Histogram,
    PlatformCollector,
    ProcessCollector,
    generate_latest,
)
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

if TYPE_CHECKING:
    from sard.detect.detector import DetectResult
    from sard.telemetry import LinkState

_MS_BUCKETS = (0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32, 0.64, 1.28, 2.56, 5.12)
_DETECT_BUCKETS = (0.01, 0.025, 0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4)
"""Up to 6.4 s: a frame cut at the daemon's 5 s time budget still lands in a bucket."""
_PASS_BUCKETS = (1, 2, 3, 4, 5, 7, 9, 13, 17, 25, 33, 65)
_SAMPLE_SUFFIXES = ("", "_total", "_sum", "_count", "_bucket", "_created")


LINK_COUNTERS = (
    # (LinkState part, its field, metric, help): the link's counters, each exported when present
    ("socket", "foreign", "sard_link_foreign_datagrams",
     "Datagrams (UDP) or connections (tcpin) refused: from another address than the autopilot's."),
    ("socket", "junk", "sard_link_junk_bytes",
     "TCP and serial: bytes that were not part of a CRC-valid MAVLink frame, dropped."),
    ("socket", "unsent", "sard_link_unsent_bytes",
     "TCP and serial: MAVSDK's bytes dropped because too many waited for the wire."),
    ("loss", "duplicates", "sard_link_packets_duplicated",
     "MAVLink messages that repeated a recent sequence number (duplicated or late)."),
    ("loss", "received", "sard_link_packets_received",
     "MAVLink messages received from the autopilot (counted by sequence number)."),
    ("loss", "lost", "sard_link_packets_lost",
     "MAVLink messages lost on the way in (sequence-number gaps)."),
)  # fmt: skip


class Metrics:
    """Every metric `/metrics` exports; stages update them, code reads them only in tests and
    reports (`value`)."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        # RSS, open files, CPU; Python version; GC, as the default registry has them: in a
        # registry of their own, read only at a scrape (/proc), never by `value`
        self._runtime = CollectorRegistry(auto_describe=False)
        for collector in (ProcessCollector, PlatformCollector, GCCollector):
            collector(registry=self._runtime)
        self.frames = Counter("sard_frames", "Frames received from the camera.", registry=r)
        self.frames_dropped = Counter(
            "sard_frames_dropped",
            "Frames dropped, by stage: camera (newer frames came while the detector was busy), "
            "camera_size (far larger than configured), detector (the call got stuck), track "
            "(tracking behind).",
            ["stage"],
            registry=r,
        )
        self.frames_processed = Counter(
            "sard_frames_processed", "Frames that went through detection.", registry=r
        )
        self.detect_frames = Counter(
            "sard_detect_frames",
            "Frames run through the detector, by tiling decision.",
            ["decision"],
            registry=r,
        )
        self.detect_passes = Counter(
            "sard_detect_passes", "session.run calls (tiles + full-frame passes).", registry=r
        )
        self.detect_seconds = Histogram(
            "sard_detect_seconds",
            "Wall time of one detect() call.",
            buckets=_DETECT_BUCKETS,
            registry=r,
        )
        self.detect_tiles = Histogram(
            "sard_detect_tiles", "Passes per frame.", buckets=_PASS_BUCKETS, registry=r
        )
        self.detector_restarts = Counter(
            "sard_detector_restarts", "Executors replaced after a stuck inference.", registry=r
        )
        self.detections = Counter("sard_detections", "Person detections.", registry=r)
        self.detections_masked = Counter(
            "sard_detections_masked",
            "Detections dropped by an image mask (detect.masks) before tracking.",
            registry=r,
        )
        self.fixes = Counter("sard_fixes", "Ground fixes, by outcome.", ["status"], registry=r)
        self.fix_terrain = Counter(
            "sard_fix_terrain",
            "Ground fixes made, by terrain source (dem, flat-home, flat-configured).",
            ["terrain"],
            registry=r,
        )
        self.tracks_confirmed = Counter(
            "sard_tracks_confirmed", "Tracks confirmed as persons.", registry=r
        )
        self.tracks_held = Counter(
            "sard_tracks_held",
            "Tracks seen often enough to confirm whose median score stayed below "
            "track.min_median_score (each once; not reported as persons).",
            registry=r,
        )
        self.persons_unlocated = Counter(
            "sard_persons_unlocated",
            "Confirmed persons reported without a fix (no camera pose, or no ground "
            "intersection), each track once: STATUSTEXT and alert carry the drone's position.",
            registry=r,
        )
        self.tracks_disagreeing = Counter(
            "sard_tracks_disagreeing",
            "Times a confirmed track's fixes began to scatter far beyond their 1-sigma (a "
            "heading, gimbal or time offset suspect).",
            registry=r,
        )
        self.reports_dropped = Counter(
            "sard_reports_dropped",
            "Confirmed-person updates dropped from a full queue, by queue: mavlink (the autopilot "
            "link behind; the alert is raised apart from this queue) and outcomes (the demo's and "
            "tests' tap).",
            ["queue"],
            registry=r,
        )
        self.alerts = Counter("sard_alerts", "Alerts by outcome.", ["state"], registry=r)
        self.alerts_withheld = Counter(
            "sard_alerts_withheld",
            "Confirmed people the launch gate held back (each track once per reason): "
            "on_ground, below_min_height, near_home.",
            ["reason"],
            registry=r,
        )
        self.statustext = Counter(
            "sard_statustext",
            "Person STATUSTEXTs sent with the autopilot link up (what the autopilot received).",
            registry=r,
        )
        self.statustext_reports = Counter(
            "sard_statustext_reports",
            "Confirmed-person reports by what became of their STATUSTEXT: sent, rate_limited "
            "(the same track within mavlink.statustext_interval_s), off (the operator's "
            "SARD_STXT is 0) or failed (link down, timeout).",
            ["outcome"],
            registry=r,
        )
        self.marks = Counter(
            "sard_marks",
            "Target marks (ROI or waypoint) by outcome: ok, failed (the autopilot or the link), "
            "aborted (the mission changed during the transfer; nothing uploaded).",
            ["outcome"],
            registry=r,
        )
        self.marks_refused = Counter(
            "sard_marks_refused",
            "Marks refused (each track once per reason): switch_off (SARD_MARK 0), rc_switch "
            "(mavlink.mark_rc_channel low or unknown), disarmed, mode (not in "
            "mavlink.mark_modes), mission_changed.",
            ["reason"],
            registry=r,
        )
        self.params_refused = Counter(
            "sard_params_refused",
            "PARAM_SETs to sard's component refused (out of bounds), by parameter.",
            ["param"],
            registry=r,
        )
        self.cot_events = Counter(
            "sard_cot_events",
            "Cursor-on-Target events written to the [tak] transport, by kind: person, drone.",
            ["kind"],
            registry=r,
        )
        self.cot_dropped = Counter(
            "sard_cot_dropped",
            "CoT events dropped unsent: more markers waited for the TAK server than "
            "[tak] queue_size (the oldest went).",
            registry=r,
        )
        self.camera_online = Gauge("sard_camera_online", "1 while frames arrive.", registry=r)
        self.self_calibration_fits = Counter(
            "sard_self_calibration_fits",
            "In-flight self-calibration fits, by outcome (fitted, refused).",
            ["outcome"],
            registry=r,
        )
        self.self_calibration_bias = Gauge(
            "sard_self_calibration_bias_degrees",
            "The last self-calibration fit's bias (whole, not a correction), by parameter.",
            ["parameter"],
            registry=r,
        )
        self.self_calibration_stderr = Gauge(
            "sard_self_calibration_stderr_degrees",
            "The last self-calibration fit's standard error, by parameter.",
            ["parameter"],
            registry=r,
        )
        self.self_calibration_applied = Gauge(
            "sard_self_calibration_applied",
            "1 once a self-calibration fit is applied to the fixes (geo.self_calibration = apply).",
            registry=r,
        )
        self.loop_lag = Histogram(
            "sard_loop_lag_seconds", "Event-loop scheduling lag.", buckets=_MS_BUCKETS, registry=r
        )

    def detected(self, result: DetectResult) -> None:
        """One frame through the detector: its tiling decision, passes, time and detections."""
        self.detect_frames.labels(decision=result.plan.reason).inc()
        self.detect_passes.inc(result.tiles)
        self.detect_tiles.observe(result.tiles)
        self.detect_seconds.observe(result.ms / 1000)
        self.detections.inc(len(result))

    def value(self, name: str, **labels: str) -> float:
        """The current value of the sample ``name`` (``sard_frames_total``,
        ``sard_detect_seconds_count``…) with ``labels``; 0 for a labelled series not yet
        counted, `KeyError` for a name no metric here has."""
        found = self.registry.get_sample_value(name, labels)
        if found is not None:
            return found
        if any(name == m.name + s for m in self.registry.collect() for s in _SAMPLE_SUFFIXES):
            return 0.0
        raise KeyError(f"no metric has a sample {name!r}")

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
        """Every metric, in the text exposition format."""
        return generate_latest(self.registry) + generate_latest(self._runtime)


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
        for part, field, name, text in LINK_COUNTERS:
            if (source := getattr(s, part)) is not None:
                yield CounterMetricFamily(name, text, value=getattr(source, field))
        if s.loss is not None and s.loss.window_loss is not None:
            yield GaugeMetricFamily(
                "sard_link_packet_loss_ratio",
                "Lost / (received + lost) over the last 60 s.",
                value=s.loss.window_loss,
            )
