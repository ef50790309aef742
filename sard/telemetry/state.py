"""What the link looks like from outside: the snapshot `TelemetryHub.state` hands to health,
metrics and the CLI, and the error a command on a down link raises."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from sard.errors import RuntimeFailure
from sard.telemetry.seqloss import LossStats
from sard.telemetry.udplink import LinkCounters

if TYPE_CHECKING:
    from sard.telemetry.buffer import Series


class LinkDown(RuntimeFailure):
    """No autopilot is connected (yet, or any more)."""


@dataclass(frozen=True, slots=True)
class StreamState:
    count: int
    rejected: int
    age_s: float | None
    """Seconds since the newest sample; ``None`` before the first."""
    rate_hz: float


@dataclass(frozen=True, slots=True)
class LinkState:
    """A snapshot for health and metrics (`TelemetryHub.state`)."""

    url: str
    connected: bool
    fresh: bool
    """Every stream a pose needs has a sample within ``staleness_s`` of now (GPS_RAW_INT's
    fix report: within ``gps_staleness_s``)."""
    connects: int
    """Times the autopilot (re)appeared; > 1 means the link dropped and came back."""
    since_change_s: float | None
    streams: dict[str, StreamState]
    armed: bool | None
    in_air: bool | None
    flight_mode: str | None
    fix_type: int | None
    satellites: int | None
    home: tuple[float, float, float] | None
    """Home lat, lon (deg), AMSL altitude (m)."""
    heading_deg: float | None
    loss: LossStats | None = None
    """MAVLink packet loss from sequence gaps (`sard.telemetry.seqloss`); ``None`` when off."""
    socket: LinkCounters | None = None
    """What the link's socket or stream refused (`udplink`, `streamlink`); ``None`` before it
    is open."""
    stale: tuple[str, ...] = ()
    """The pose streams that are not arriving (none when `fresh`)."""
    gimbals: int = 0
    """Gimbals the autopilot announced (GIMBAL_MANAGER_INFORMATION, MAVSDK's gimbal list);
    with the gimbal stream's count, what the mount check of health compares the config with."""
    clocks: dict[str, float] = field(default_factory=dict)
    """Each sender's clock offset, ``"SYS/COMP"`` → monotonic − ``time_boot_ms`` (s, least
    delay included; `sard.telemetry.clock`); empty with ``timestamps = "arrival"``."""
    unaligned: int = 0
    """Pose samples stamped on arrival for want of a ``time_boot_ms``."""

    @property
    def healthy(self) -> bool:
        return self.connected and self.fresh

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["healthy"] = self.healthy
        if self.loss is not None:
            d["loss"]["loss"] = self.loss.loss
            d["loss"]["window_loss"] = self.loss.window_loss
        return d


def stream_states(
    series: Mapping[str, Series[Any]], now: float, needed: Mapping[str, float]
) -> tuple[dict[str, StreamState], tuple[str, ...]]:
    """Each series' state at ``now``, and the ``needed`` streams (name → the age past which it
    is stale) that are stale or have never arrived: what `LinkState.stale` names."""
    streams: dict[str, StreamState] = {}
    for name, s in series.items():
        latest = s.latest()
        age = None if latest is None else now - latest[0]
        streams[name] = StreamState(s.count, s.rejected, age, s.rate_hz(now))
    stale = tuple(n for n, limit in needed.items() if (a := streams[n].age_s) is None or a > limit)
    return streams, stale
