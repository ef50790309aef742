"""The daemon's health: what each check means, from the parts' own state.

`Service.health` hands over what it holds (the model it loaded, the camera's, the link's and the
alerts' state) and this module decides ok / degraded / failed, so the rules are read in one
place and tested without a running daemon.
"""

from __future__ import annotations

from collections.abc import Iterable

from sard.camera import CameraState
from sard.health import Check, HealthReport
from sard.telemetry.identity import MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_STANDBY
from sard.telemetry.state import LinkState
from sard.telemetry.streams import SERIES_MESSAGES

HIGH_LOSS = 0.5
"""Link health is degraded when at least this share of MAVLink messages was lost (60 s)."""
FOREIGN_S = 60.0
"""Link health is degraded this long after a datagram from a second source was refused."""
POSE_STREAMS = ("position", "attitude", "gimbal", "gps")
"""The streams a camera pose is made of (GPS_RAW_INT: the fix a pose is checked against): one
not arriving degrades the link, named with its MAVLink message."""


def daemon_health(
    *,
    model: str | None,
    slow: str | None,
    camera: CameraState | None,
    link: LinkState | None,
    staleness_s: float,
    alerts: Iterable[Check] = (),
) -> HealthReport:
    """The report of a daemon whose parts are in these states (None: not started yet)."""
    if model is None:
        checks = [Check.failed("model", "not loaded")]
    elif slow is not None:
        checks = [Check.degraded("model", f"{model}: {slow}")]
    else:
        checks = [Check.ok("model", model)]
    if camera is not None:
        checks.append(
            Check.ok("camera") if camera.online else Check.failed("camera", camera.reason)
        )
    if link is not None:
        checks.append(link_health(link, staleness_s))
    checks.extend(alerts)
    return HealthReport(tuple(checks))


def mav_state(report: HealthReport, *, ready: bool) -> int:
    """sard's HEARTBEAT ``system_status``: STANDBY until the daemon is ready (model, link and a
    first frame: systemd's READY=1), then ACTIVE while every check is ok and CRITICAL while any
    is degraded or failed (the ground station shows a component that needs a look)."""
    if not ready:
        return MAV_STATE_STANDBY
    return MAV_STATE_ACTIVE if report.status == "ok" else MAV_STATE_CRITICAL


def link_health(link: LinkState, staleness_s: float) -> Check:
    """No heartbeat: failed; a pose stream not arriving: degraded naming it and its message
    (sard asked for it; the autopilot does not send it); else `link_quality`."""
    if not link.connected:
        return Check.failed("link", f"no autopilot heartbeat on {link.url}")
    if not link.fresh:
        stale = list(link.stale) or [
            n
            for n, s in link.streams.items()
            if n in POSE_STREAMS and (s.age_s is None or s.age_s > staleness_s)
        ]
        named = [f"{n} ({SERIES_MESSAGES[n]})" if n in SERIES_MESSAGES else n for n in stale]
        return Check.degraded("link", f"stale streams: {', '.join(named)}")
    return link_quality(link)


def link_quality(link: LinkState) -> Check:
    """A fresh link: ok with its packet loss; degraded when most messages are lost or while a
    second source sends to the link's port (refused, but someone is there: a spoofer or a
    second ground station configured onto the autopilot's port)."""
    sock = link.socket
    if sock is not None and sock.foreign_age_s is not None and sock.foreign_age_s <= FOREIGN_S:
        return Check.degraded(
            "link",
            f"refusing datagrams from a second source ({sock.foreign_from}; {sock.foreign} "
            f"so far): only {sock.peer} is accepted",
        )
    ratio = None if link.loss is None else link.loss.window_loss
    if ratio is None:
        return Check.ok("link")
    text = f"packet loss {100 * ratio:.1f} % over the last 60 s"
    return Check.degraded("link", text) if ratio >= HIGH_LOSS else Check.ok("link", text)
