"""Offline replay of a recorded flight: video + DJI .SRT (or CSV/JSONL) → fixes, tracks, report.

Public API: `read_srt` / `parse_srt_text` (DJI .SRT, tolerant, warnings ``file:line: reason``),
`read_flight_log` (SRT, CSV or JSONL → `FlightLog`), `replay` (the run, through
`sard.service.pipeline.FrameProcessor`), `write_report` (report.html + PNG figures).
See docs/replay.md.
"""

from sard.replay.srt import SrtLog, SrtSample, parse_srt_text, read_srt
from sard.replay.telemetry import FlightLog, Sample, read_flight_log

__all__ = [
    "FlightLog",
    "Sample",
    "SrtLog",
    "SrtSample",
    "parse_srt_text",
    "read_flight_log",
    "read_srt",
]
