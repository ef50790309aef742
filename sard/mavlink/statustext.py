"""STATUSTEXT wording, severity mapping and rate limiting (pure, no I/O).

MAVLink's STATUSTEXT carries 50 characters; MAVSDK (``ServerUtility.send_status_text``) splits a
longer text into 50-character chunks itself (MAVLink 2 ``id``/``chunk_seq``). Ground stations
that do not reassemble chunks show each one on its own, so the first chunk must stand alone:
`person_text` pads the headline to 49 characters, ends chunk 1 with ``|`` and puts the details
in chunk 2 onwards::

    SAR PERSON 50.294249,18.673323 92%               |trk 17 sigma 3.2m alt 0m
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Hashable

from mavsdk.plugins.server_utility import StatusTextType

from sard.errors import InputError

CHUNK = 50
"""Characters per STATUSTEXT message."""
MAX_TEXT = 200
"""Longest text sard sends (four chunks); longer text is cut."""

SEVERITY: dict[str, StatusTextType] = {
    "emergency": StatusTextType.EMERGENCY,
    "alert": StatusTextType.ALERT,
    "critical": StatusTextType.CRITICAL,
    "error": StatusTextType.ERROR,
    "warning": StatusTextType.WARNING,
    "notice": StatusTextType.NOTICE,
    "info": StatusTextType.INFO,
    "debug": StatusTextType.DEBUG,
}
"""Config name → MAVSDK type; on the wire MAVSDK sends MAV_SEVERITY (emergency 0 … debug 7)."""

MAV_SEVERITY: dict[str, int] = {
    "emergency": 0,
    "alert": 1,
    "critical": 2,
    "error": 3,
    "warning": 4,
    "notice": 5,
    "info": 6,
    "debug": 7,
}


def severity(name: str) -> StatusTextType:
    try:
        return SEVERITY[name]
    except KeyError:
        raise InputError(
            f"unknown STATUSTEXT severity {name!r}: one of {', '.join(SEVERITY)}"
        ) from None


def clean(text: str) -> str:
    """ASCII only (a GCS decodes the 50 bytes as ASCII), no control characters, ≤ MAX_TEXT."""
    out = "".join(c if 32 <= ord(c) < 127 else "?" for c in text.replace("\n", " "))
    return out[:MAX_TEXT]


def person_headline(lat_deg: float, lon_deg: float, confidence: float) -> str:
    """``SAR PERSON <lat>,<lon> <pct>%`` with 6 decimals (≈ 0.1 m): at most 37 characters."""
    if not (math.isfinite(lat_deg) and -90 <= lat_deg <= 90):
        raise InputError(f"latitude {lat_deg!r} is not in [-90, 90]")
    if not (math.isfinite(lon_deg) and -180 <= lon_deg <= 180):
        raise InputError(f"longitude {lon_deg!r} is not in [-180, 180]")
    if not (math.isfinite(confidence) and 0 <= confidence <= 1):
        raise InputError(f"confidence {confidence!r} is not in [0, 1]")
    return f"SAR PERSON {lat_deg:.6f},{lon_deg:.6f} {round(confidence * 100):d}%"


def person_text(
    lat_deg: float,
    lon_deg: float,
    confidence: float,
    *,
    sigma_m: float | None = None,
    track_id: int | str | None = None,
    alt_m: float | None = None,
    extra: str = "",
) -> str:
    """The full report: the headline alone in chunk 1, the details in the following chunks."""
    head = person_headline(lat_deg, lon_deg, confidence)
    details: list[str] = []
    if track_id is not None:
        details.append(f"trk {track_id}")
    if sigma_m is not None and math.isfinite(sigma_m):
        details.append(f"sigma {sigma_m:.1f}m")
    if alt_m is not None and math.isfinite(alt_m):
        details.append(f"alt {alt_m:.0f}m")
    if extra:
        details.append(extra)
    if not details:
        return head
    return clean(head.ljust(CHUNK - 1) + "|" + " ".join(details))


def unlocated_text(
    confidence: float,
    *,
    drone: tuple[float, float] | None,
    track_id: int | str | None = None,
    alt_m: float | None = None,
    reason: str = "",
) -> str:
    """A person confirmed but not located: ``SAR PERSON position unknown <pct>%`` alone in
    chunk 1, then the drone's own position (where to look), the track and the reason::

        SAR PERSON position unknown 92%                  |trk 3 drone 50.294249,18.673323
        alt 12m no pose: gimbal: no sample received       (one line on the wire)
    """
    if not (math.isfinite(confidence) and 0 <= confidence <= 1):
        raise InputError(f"confidence {confidence!r} is not in [0, 1]")
    head = f"SAR PERSON position unknown {round(confidence * 100):d}%"
    details: list[str] = []
    if track_id is not None:
        details.append(f"trk {track_id}")
    if drone is not None and all(math.isfinite(v) for v in drone):
        details.append(f"drone {drone[0]:.6f},{drone[1]:.6f}")
    else:
        details.append("drone position unknown")
    if alt_m is not None and math.isfinite(alt_m):
        details.append(f"alt {alt_m:.0f}m")
    if reason:
        details.append(reason)
    return clean(head.ljust(CHUNK - 1) + "|" + " ".join(details))


def chunks(text: str) -> list[str]:
    """How the text is split on the wire (MAVSDK's behaviour, checked against the fake)."""
    return [text[i : i + CHUNK] for i in range(0, len(text), CHUNK)] or [""]


class RateLimiter:
    """At most one message per ``interval_s`` per key (a track id); the clock is injected."""

    def __init__(self, interval_s: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.interval_s = interval_s
        self._clock = clock
        self._last: dict[Hashable, float] = {}
        self.suppressed = 0

    def allow(self, key: Hashable) -> bool:
        """`ready` and, if so, `take` (one call: a message goes out now)."""
        if not self.ready(key):
            self.suppressed += 1
            return False
        self.take(key)
        return True

    def ready(self, key: Hashable) -> bool:
        """Whether a message about ``key`` may go out now (nothing is counted)."""
        last = self._last.get(key)
        return last is None or self._clock() - last >= self.interval_s

    def take(self, key: Hashable) -> None:
        """A message about ``key`` goes out now."""
        self._last[key] = self._clock()
        if len(self._last) > 4096:  # forget the oldest targets of a very long flight
            for k in sorted(self._last, key=self._last.__getitem__)[:1024]:
                del self._last[k]
