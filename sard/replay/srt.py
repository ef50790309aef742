"""DJI .SRT flight telemetry: one subtitle cue per video frame (or per second on older models).

Accepted variants (see docs/replay.md, "SRT formats"):

* Air 3S / Mini 4 / Mavic 3 style: ``FrameCnt: 1, DiffTime: 33ms``, a timestamp line, and
  bracketed ``[key: value]`` fields — ``latitude``, ``longtitude`` [sic] or ``longitude``,
  ``rel_alt``/``abs_alt`` (several pairs may share one bracket), ``drone_heading``;
* enterprise models (M30/M3E/Matrice): ``[gb_yaw: … gb_pitch: … gb_roll: …]`` gimbal angles,
  ``[drone_yaw: … drone_pitch: … drone_roll: …]``, ``focal_len``, ``dzoom_ratio``;
* Mavic 2 / Air 2 style: ``SrtCnt : 1``, spaces around colons (``[latitude : 22.1]``),
  ``altitude`` (AMSL) instead of ``abs_alt``, HTML ``<font>`` tags;
* older Phantom / Mavic Pro / Mini 2: ``GPS(lon,lat,alt)`` or ``GPS (lon, lat, alt)``,
  ``BAROMETER:12.3`` or ``H 20.5m`` (height above take-off); ``HOME(lon,lat)`` and
  ``DiffTime`` are ignored (the timecode gives each cue's time).

A cue that cannot be used (no timecode, a number that does not parse, no position, a position
of 0,0 = no GPS fix) is skipped with a warning ``file:line: reason``; parsing goes on.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from sard.errors import InputError
from sard.replay.limits import MAX_LINE_CHARS, check_rows, check_size, out_of_range

_TIMECODE = re.compile(
    r"^\s*(\d+):(\d{2}):(\d{2})[,.](\d{1,3})\s*-->\s*(\d+):(\d{2}):(\d{2})[,.](\d{1,3})\s*$"
)
_TAG = re.compile(r"<[^>]*>")
_BRACKET = re.compile(r"\[([^\[\]]*)\]")
_PAIR = re.compile(r"([A-Za-z_][A-Za-z0-9_.]*)\s*:\s*([^\s,\]]+)")
_GPS = re.compile(
    r"GPS\s*\(\s*([-+\d.]+)\s*,\s*([-+\d.]+)\s*(?:,\s*([-+\d.]+)\s*(?:m)?)?\)", re.IGNORECASE
)
_BARO = re.compile(r"BAROMETER\s*:\s*([-+\d.]+)", re.IGNORECASE)
_HEIGHT = re.compile(r"(?:^|[\s,])H\s+([-+\d.]+)\s*m\b")
_COUNT = re.compile(r"(?:FrameCnt|SrtCnt)\s*:\s*(\d+)", re.IGNORECASE)
_STAMP = re.compile(
    r"(\d{4})[-./](\d{2})[-./](\d{2})[ T](\d{2}):(\d{2}):(\d{2})(?:[.,](\d{1,6}))?(?:[,.]\d+)?"
)

_ALIASES = {
    "longtitude": "longitude",
    "long": "longitude",
    "lon": "longitude",
    "lat": "latitude",
    "altitude": "abs_alt",
    "gb_yaw": "gimbal_yaw",
    "gb_pitch": "gimbal_pitch",
    "gb_roll": "gimbal_roll",
    "gimbal_yaw_deg": "gimbal_yaw",
    "drone_yaw": "drone_heading",
    "heading": "drone_heading",
}
_NUMERIC = {
    "latitude", "longitude", "rel_alt", "abs_alt", "drone_heading", "drone_pitch", "drone_roll",
    "gimbal_yaw", "gimbal_pitch", "gimbal_roll", "focal_len", "dzoom_ratio",
}  # fmt: skip


@dataclass(frozen=True, slots=True)
class SrtSample:
    """One usable cue: video time span (s) and the telemetry it carries (NaN = absent)."""

    t_start: float
    t_end: float
    line: int
    """Line number (1-based) of the cue's timecode in the file."""
    lat_deg: float
    lon_deg: float
    rel_alt_m: float = math.nan
    abs_alt_m: float = math.nan
    heading_deg: float = math.nan
    pitch_deg: float = math.nan
    roll_deg: float = math.nan
    gimbal_yaw_deg: float = math.nan
    """DJI reports the gimbal yaw in the earth frame (from north), like the drone's heading."""
    gimbal_pitch_deg: float = math.nan
    gimbal_roll_deg: float = math.nan
    focal_len: float = math.nan
    dzoom_ratio: float = math.nan
    frame: int | None = None
    timestamp: datetime | None = None


@dataclass(slots=True)
class SrtLog:
    samples: list[SrtSample]
    warnings: list[str] = field(default_factory=list)
    path: str = ""


def _num(text: str) -> float:
    value = float(text.rstrip("m").rstrip(","))
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not finite")
    return value


def _seconds(h: str, m: str, s: str, ms: str) -> float:
    return int(h) * 3600 + int(m) * 60 + int(s) + int(ms.ljust(3, "0")) / 1000


def _cue(path: str, line_no: int, lines: list[str]) -> SrtSample | str:
    """Parse one cue's lines (timecode first); return a sample or the reason it is bad."""
    tc = _TIMECODE.match(lines[0])
    if not tc:
        return f"{path}:{line_no}: no timecode 'HH:MM:SS,mmm --> HH:MM:SS,mmm'"
    t0 = _seconds(*tc.group(1, 2, 3, 4))
    t1 = _seconds(*tc.group(5, 6, 7, 8))
    body = _TAG.sub(" ", "\n".join(lines[1:]))
    vals: dict[str, float] = {}
    for inner in _BRACKET.findall(body):
        for key, raw in _PAIR.findall(inner):
            name = _ALIASES.get(key.lower(), key.lower())
            if name not in _NUMERIC:
                continue
            try:
                vals[name] = _num(raw)
            except ValueError:
                return f"{path}:{line_no}: {key}: not a number: {raw!r}"
            if (why := out_of_range(name, vals[name])) is not None:
                return f"{path}:{line_no}: {why}"
    try:
        gps = _GPS.search(body)
        if gps and "latitude" not in vals:
            # Older DJI firmware writes GPS(longitude, latitude, altitude).
            vals["longitude"], vals["latitude"] = _num(gps.group(1)), _num(gps.group(2))
        baro = _BARO.search(body) or _HEIGHT.search(body)
        if baro and "rel_alt" not in vals:
            vals["rel_alt"] = _num(baro.group(1))
            if (why := out_of_range("rel_alt", vals["rel_alt"])) is not None:
                return f"{path}:{line_no}: {why}"
    except ValueError as err:
        return f"{path}:{line_no}: {err}"
    if "latitude" not in vals or "longitude" not in vals:
        return f"{path}:{line_no}: no latitude/longitude"
    lat, lon = vals["latitude"], vals["longitude"]
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        return f"{path}:{line_no}: position out of range ({lat}, {lon})"
    if lat == 0 and lon == 0:
        return f"{path}:{line_no}: position 0, 0 (no GPS fix)"
    count = _COUNT.search(body)
    stamp = _STAMP.search(body)
    when = None
    if stamp:
        y, mo, d, hh, mm, ss, frac = stamp.groups()
        try:
            when = datetime(int(y), int(mo), int(d), int(hh), int(mm), int(ss),
                            int((frac or "0").ljust(6, "0")[:6]))  # fmt: skip
        except ValueError:
            when = None
    nan = math.nan
    return SrtSample(
        t_start=t0, t_end=max(t1, t0), line=line_no, lat_deg=lat, lon_deg=lon,
        rel_alt_m=vals.get("rel_alt", nan), abs_alt_m=vals.get("abs_alt", nan),
        heading_deg=vals.get("drone_heading", nan), pitch_deg=vals.get("drone_pitch", nan),
        roll_deg=vals.get("drone_roll", nan), gimbal_yaw_deg=vals.get("gimbal_yaw", nan),
        gimbal_pitch_deg=vals.get("gimbal_pitch", nan),
        gimbal_roll_deg=vals.get("gimbal_roll", nan), focal_len=vals.get("focal_len", nan),
        dzoom_ratio=vals.get("dzoom_ratio", nan),
        frame=int(count.group(1)) if count else None, timestamp=when,
    )  # fmt: skip


def parse_srt_text(text: str, path: str = "<srt>") -> SrtLog:
    """Parse SRT text; bad cues become warnings, not errors."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    samples: list[SrtSample] = []
    warnings: list[str] = []
    i = 0
    n = len(lines)
    while i < n:
        if not lines[i].strip():
            i += 1
            continue
        start = i
        while i < n and lines[i].strip():
            i += 1
        block = lines[start:i]
        if any(len(line) > MAX_LINE_CHARS for line in block):
            warnings.append(f"{path}:{start + 1}: a line longer than {MAX_LINE_CHARS} characters")
            continue
        check_rows(path, len(samples) + 1)
        # A cue is "<index>\n<timecode>\n<text…>"; tolerate a missing index line.
        first = 1 if block[0].strip().lstrip("\ufeff").isdigit() and len(block) > 1 else 0
        res = _cue(path, start + first + 1, block[first:])
        if isinstance(res, str):
            warnings.append(res)
        else:
            samples.append(res)
    samples.sort(key=lambda s: s.t_start)
    return SrtLog(samples, warnings, path)


def read_srt(path: str | Path) -> SrtLog:
    """Read and parse a DJI .SRT; a missing, unreadable or cue-less file is `InputError`."""
    p = Path(path)
    check_size(p, "SRT")
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise InputError(f"{p}: cannot read SRT: {err.strerror}") from err
    for enc in ("utf-8-sig", "utf-16", "latin-1"):
        try:
            text = raw.decode(enc)
        except UnicodeDecodeError:
            continue
        if enc == "utf-16" and not raw.startswith((b"\xff\xfe", b"\xfe\xff")):
            continue
        break
    else:  # pragma: no cover - latin-1 decodes anything
        raise InputError(f"{p}: not a text file")
    if "\x00" in text:
        raise InputError(f"{p}: not an SRT file (binary data)")
    log = parse_srt_text(text, str(p))
    if not log.samples:
        why = f"; first problem: {log.warnings[0]}" if log.warnings else ""
        raise InputError(f"{p}: no usable telemetry cue in the SRT{why}")
    return log
