"""Flight telemetry for a replay: DJI .SRT or a CSV/JSONL log, on the video's own clock.

Every source becomes a `FlightLog`: samples stamped with video time ``t`` (seconds from the
first frame), looked up per frame with `FlightLog.at` (linear interpolation; angles along the
shorter arc). A frame outside the log's span gets no pose.

CSV/JSONL columns / keys (``t``, ``lat`` and ``lon`` required; the rest optional)::

    t                 video time of the sample, seconds from the first frame
    lat, lon          WGS84 degrees (aliases lat_deg, lon_deg, latitude, longitude)
    alt_m             height above the take-off point (alias rel_alt, alt_rel_m)
    alt_amsl_m        altitude above mean sea level (alias abs_alt)
    yaw_deg           vehicle heading, 0 = north, clockwise (alias heading_deg)
    pitch_deg, roll_deg
    gimbal_pitch_deg  earth frame: 0 = horizon, −90 = nadir
    gimbal_yaw_deg    earth frame, from north (absent: along the vehicle heading)
    gimbal_roll_deg
    focal_len         lens focal length, any unit (DJI: 35 mm equivalent); a change scales the
                      configured field of view by first focal_len / this one
    dzoom_ratio       digital zoom factor (1 = none; DJI's fixed-point 10000 = 1 too); narrows
                      the field of view by the same factor
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from bisect import bisect_right
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from sard.errors import InputError
from sard.replay.limits import MAX_LINE_CHARS, check_rows, check_size, out_of_range
from sard.replay.srt import SrtLog, read_srt

_KEYS = {
    "t": "t", "time": "t", "t_s": "t",
    "lat": "lat", "lat_deg": "lat", "latitude": "lat",
    "lon": "lon", "lon_deg": "lon", "longitude": "lon", "lng": "lon",
    "alt_m": "alt_m", "rel_alt": "alt_m", "alt_rel_m": "alt_m",
    "alt_amsl_m": "alt_amsl_m", "abs_alt": "alt_amsl_m",
    "yaw_deg": "yaw_deg", "heading_deg": "yaw_deg", "yaw": "yaw_deg",
    "pitch_deg": "pitch_deg", "roll_deg": "roll_deg",
    "gimbal_pitch_deg": "gimbal_pitch_deg", "gimbal_yaw_deg": "gimbal_yaw_deg",
    "gimbal_roll_deg": "gimbal_roll_deg",
    "focal_len": "focal_len", "focal_len_mm": "focal_len", "dzoom_ratio": "dzoom_ratio",
    "dzoom": "dzoom_ratio",
}  # fmt: skip
_ANGLES = ("yaw_deg", "pitch_deg", "roll_deg", "gimbal_pitch_deg", "gimbal_yaw_deg",
           "gimbal_roll_deg")  # fmt: skip
_OPTIONAL = ("alt_m", "alt_amsl_m", *_ANGLES, "focal_len", "dzoom_ratio")


@dataclass(frozen=True, slots=True)
class Sample:
    """The vehicle and its camera at video time ``t`` (NaN = not in the log)."""

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float = math.nan
    alt_amsl_m: float = math.nan
    yaw_deg: float = math.nan
    pitch_deg: float = math.nan
    roll_deg: float = math.nan
    gimbal_pitch_deg: float = math.nan
    gimbal_yaw_deg: float = math.nan
    gimbal_roll_deg: float = math.nan
    focal_len: float = math.nan
    dzoom_ratio: float = math.nan
    line: int = 0


@dataclass(slots=True)
class FlightLog:
    """Samples sorted by time, covering video time ``[t_first, t_end]``."""

    samples: list[Sample]
    t_end: float
    source: str
    kind: str
    """``srt``, ``csv`` or ``jsonl``."""
    warnings: list[str] = field(default_factory=list)
    _times: list[float] = field(default_factory=list, repr=False)
    _ref_focal: float = field(default=math.nan, repr=False)

    def __post_init__(self) -> None:
        self._times = [s.t for s in self.samples]
        focal = (s.focal_len for s in self.samples if _positive(s.focal_len))
        self._ref_focal = next(focal, math.nan)

    @property
    def t_first(self) -> float:
        return self.samples[0].t

    def zoom(self, sample: Sample) -> float:
        """How much longer the focal length is at ``sample`` than the configured camera's.

        The configured field of view is taken to hold at the log's first ``focal_len``; a
        digital zoom (``dzoom_ratio``) multiplies on top. 1.0 when the log has neither.
        """
        factor = 1.0
        if _positive(sample.focal_len) and _positive(self._ref_focal):
            factor = sample.focal_len / self._ref_focal
        dzoom = sample.dzoom_ratio
        if _positive(dzoom):
            factor *= dzoom / 10000 if dzoom >= 100 else dzoom  # Mini 2: 10000 = 1×
        return factor

    def at(self, t: float) -> Sample | None:
        """The interpolated sample at video time ``t``; None outside ``[t_first, t_end]``."""
        if not self.samples or t < self.t_first - 1e-9 or t > self.t_end + 1e-9:
            return None
        i = bisect_right(self._times, t) - 1
        if i < 0:
            return self.samples[0]
        a = self.samples[i]
        if i + 1 >= len(self.samples):
            return replace(a, t=t)
        b = self.samples[i + 1]
        span = b.t - a.t
        k = 0.0 if span <= 0 else (t - a.t) / span
        return _lerp(a, b, k, t)


def _positive(x: float) -> bool:
    return math.isfinite(x) and x > 0


def _lerp(a: Sample, b: Sample, k: float, t: float) -> Sample:
    def mix(x: float, y: float) -> float:
        if math.isnan(y):
            return x
        if math.isnan(x):
            return y
        return x + (y - x) * k

    def arc(x: float, y: float) -> float:
        if math.isnan(x) or math.isnan(y):
            return mix(x, y)
        d = (y - x + 180.0) % 360.0 - 180.0
        return x + d * k

    return Sample(
        t=t, lat_deg=mix(a.lat_deg, b.lat_deg), lon_deg=mix(a.lon_deg, b.lon_deg),
        alt_m=mix(a.alt_m, b.alt_m), alt_amsl_m=mix(a.alt_amsl_m, b.alt_amsl_m),
        yaw_deg=arc(a.yaw_deg, b.yaw_deg), pitch_deg=mix(a.pitch_deg, b.pitch_deg),
        roll_deg=mix(a.roll_deg, b.roll_deg),
        gimbal_pitch_deg=mix(a.gimbal_pitch_deg, b.gimbal_pitch_deg),
        gimbal_yaw_deg=arc(a.gimbal_yaw_deg, b.gimbal_yaw_deg),
        gimbal_roll_deg=mix(a.gimbal_roll_deg, b.gimbal_roll_deg),
        focal_len=a.focal_len, dzoom_ratio=a.dzoom_ratio, line=a.line,  # zoom steps, no blend
    )  # fmt: skip


def from_srt(log: SrtLog) -> FlightLog:
    samples = [
        Sample(
            t=s.t_start,
            lat_deg=s.lat_deg,
            lon_deg=s.lon_deg,
            alt_m=s.rel_alt_m,
            alt_amsl_m=s.abs_alt_m,
            yaw_deg=s.heading_deg,
            pitch_deg=s.pitch_deg,
            roll_deg=s.roll_deg,
            gimbal_pitch_deg=s.gimbal_pitch_deg,
            gimbal_yaw_deg=s.gimbal_yaw_deg,
            gimbal_roll_deg=s.gimbal_roll_deg,
            focal_len=s.focal_len,
            dzoom_ratio=s.dzoom_ratio,
            line=s.line,
        )
        for s in log.samples
    ]
    end = max(s.t_end for s in log.samples)
    return FlightLog(samples, end, log.path, "srt", list(log.warnings))


def _float(value: Any) -> float:
    if value is None or (isinstance(value, str) and not value.strip()):
        return math.nan
    if isinstance(value, bool):
        raise ValueError("a boolean is not a number")
    out = float(value)
    if math.isinf(out):
        raise ValueError(f"{value!r} is not finite")
    return out


def _rows_to_log(
    rows: Iterable[tuple[int, Mapping[str, Any]]], source: str, kind: str
) -> FlightLog:
    samples: list[Sample] = []
    warnings: list[str] = []
    for line, row in rows:
        vals: dict[str, float] = {}
        bad = None
        for key, value in row.items():
            name = _KEYS.get(str(key).strip().lower())
            if name is None:
                continue
            try:
                vals[name] = _float(value)
            except (TypeError, ValueError):
                bad = f"{source}:{line}: {key}: not a number: {value!r}"[:200]
                break
            if (why := out_of_range(name, vals[name])) is not None:
                bad = f"{source}:{line}: {why}"
                break
        if bad is None:
            missing = [k for k in ("t", "lat", "lon") if math.isnan(vals.get(k, math.nan))]
            if missing:
                bad = f"{source}:{line}: missing {', '.join(missing)}"
            elif not (-90 <= vals["lat"] <= 90 and -180 <= vals["lon"] <= 180):
                bad = f"{source}:{line}: position out of range"
        if bad is not None:
            warnings.append(bad)
            continue
        samples.append(Sample(
            t=vals["t"], lat_deg=vals["lat"], lon_deg=vals["lon"],
            line=line, **{k: vals[k] for k in _OPTIONAL if k in vals},
        ))  # fmt: skip
    if not samples:
        why = f"; first problem: {warnings[0]}" if warnings else ""
        raise InputError(f"{source}: no usable telemetry row{why}")
    samples.sort(key=lambda s: s.t)
    gaps = sorted(b.t - a.t for a, b in itertools.pairwise(samples))
    step = gaps[len(gaps) // 2] if gaps else 0.0
    return FlightLog(samples, samples[-1].t + step, source, kind, warnings)


def read_csv_log(path: Path) -> FlightLog:
    check_size(path)
    csv.field_size_limit(MAX_LINE_CHARS)
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            if not reader.fieldnames:
                raise InputError(f"{path}: empty CSV (no header)")
            rows = []
            for i, r in enumerate(reader):
                check_rows(str(path), i + 1)
                rows.append((i + 2, r))
    except OSError as err:
        raise InputError(f"{path}: cannot read telemetry: {err.strerror}") from err
    except (UnicodeDecodeError, csv.Error) as err:
        raise InputError(f"{path}: not a CSV telemetry log: {err}") from err
    return _rows_to_log(rows, str(path), "csv")


def read_jsonl_log(path: Path) -> FlightLog:
    rows: list[tuple[int, Mapping[str, Any]]] = []
    warnings: list[str] = []
    check_size(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as err:
        raise InputError(f"{path}: cannot read telemetry: {err.strerror}") from err
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not a JSONL telemetry log: {err}") from err
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        if len(line) > MAX_LINE_CHARS:
            warnings.append(f"{path}:{i}: a line longer than {MAX_LINE_CHARS} characters")
            continue
        check_rows(str(path), len(rows) + 1)
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as err:
            warnings.append(f"{path}:{i}: not JSON: {err.msg}")
            continue
        except RecursionError:
            warnings.append(f"{path}:{i}: JSON nested too deep")
            continue
        if not isinstance(obj, dict):
            warnings.append(f"{path}:{i}: not a JSON object")
            continue
        rows.append((i, obj))
    if not rows:
        why = f"; first problem: {warnings[0]}" if warnings else ""
        raise InputError(f"{path}: no usable telemetry row{why}")
    log = _rows_to_log(rows, str(path), "jsonl")
    log.warnings[:0] = warnings
    return log


def read_flight_log(path: str | Path) -> FlightLog:
    """A .SRT, .csv or .jsonl/.ndjson telemetry file (by suffix) as a `FlightLog`."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such telemetry file")
    suffix = p.suffix.lower()
    if suffix == ".srt":
        return from_srt(read_srt(p))
    if suffix == ".csv":
        return read_csv_log(p)
    if suffix in (".jsonl", ".ndjson", ".json"):
        return read_jsonl_log(p)
    raise InputError(f"{p}: unknown telemetry format (expected .SRT, .csv or .jsonl)")
