"""The daemon's health: what each check means, from the parts' own state.

`Service.health` hands over what it holds (the model it loaded, the camera's, the link's and the
alerts' state) and this module decides ok / degraded / failed, so the rules are read in one
place and tested without a running daemon.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable, Mapping

import structlog

from sard.camera import CameraState
from sard.config.camera import CameraConfig, Mount
from sard.geo.fusion import Scatter
from sard.geo.intrinsics import Intrinsics
from sard.geo.terrain_check import TerrainComparison
from sard.health import Check, HealthReport
from sard.service.selfcal import ANGLES, SelfCalStatus
from sard.telemetry.camera_proto import CameraGeometry
from sard.telemetry.identity import MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_STANDBY
from sard.telemetry.state import LinkState
from sard.telemetry.streams import SERIES_MESSAGES
from sard.telemetry.udplink import is_udp

log = structlog.get_logger("sard.service")

HIGH_LOSS = 0.5
"""Link health is degraded when at least this share of MAVLink messages was lost (60 s)."""
FOREIGN_S = 60.0
"""Link health is degraded this long after a datagram from a second source was refused."""
MOUNT_GRACE_S = 10.0
"""After the link comes up, a configured gimbal that the autopilot has not announced this long
is a mount mismatch (a present gimbal is seen within ~2 s: MAVSDK asks for its information,
sard for its attitude stream)."""
SCATTER_HINT = "fixes disagree: heading, gimbal or time offset suspect"
"""The reason named when a confirmed track's fixes scatter far beyond their 1-σ."""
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
    mount: Mount = "gimbal",
    disagreeing: Mapping[int, Scatter] | None = None,
    geometry: Check | None = None,
    self_calibration: SelfCalStatus | None = None,
    terrain: Check | None = None,
    centre: Check | None = None,
) -> HealthReport:
    """The report of a daemon whose parts are in these states (None: not started yet);
    ``mount`` is ``camera.mount`` (`mount_health`), ``geometry`` the `geometry_health`,
    ``terrain`` the `terrain_health`, ``centre`` the camera centre's (`sard.service.centre`)."""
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
        checks.append(mount_health(mount, link))
    if geometry is not None:
        checks.append(geometry)
    checks.extend(alerts)
    if disagreeing:
        checks.append(scatter_health(disagreeing))
    if self_calibration is not None:
        checks.append(self_calibration_health(self_calibration))
    checks += [c for c in (terrain, centre) if c is not None]
    return HealthReport(tuple(checks))


def mav_state(report: HealthReport, *, ready: bool) -> int:
    """sard's HEARTBEAT ``system_status``: STANDBY until the daemon is ready (model, link and a
    first frame: systemd's READY=1), then ACTIVE while every check is ok and CRITICAL while any
    is degraded or failed (the ground station shows a component that needs a look)."""
    if not ready:
        return MAV_STATE_STANDBY
    return MAV_STATE_ACTIVE if report.status == "ok" else MAV_STATE_CRITICAL


def mount_health(mount: Mount, link: LinkState, grace_s: float = MOUNT_GRACE_S) -> Check:
    """Does the autopilot agree with ``camera.mount``? Degraded, saying what to set, when a
    gimbal is configured and none was announced (no GIMBAL_MANAGER_INFORMATION, no
    GIMBAL_DEVICE_ATTITUDE_STATUS) ``grace_s`` after the link came up — every person is then
    reported without a fix — or a fixed mount is configured while a gimbal reports (its
    attitude is ignored: the camera may be on it)."""
    gimbal = link.streams.get("gimbal")
    seen = gimbal is not None and gimbal.count > 0
    reporting = seen and gimbal is not None and gimbal.age_s is not None and gimbal.age_s <= grace_s
    if mount == "fixed":
        if link.gimbals or reporting:
            return Check.degraded(
                "mount",
                "camera.mount = fixed, but the autopilot reports a gimbal "
                "(GIMBAL_MANAGER_INFORMATION / GIMBAL_DEVICE_ATTITUDE_STATUS) whose attitude "
                'is ignored: set camera.mount = "gimbal" if the camera is on it',
            )
        return Check.ok("mount", "fixed")
    if link.gimbals or seen:
        return Check.ok("mount", "gimbal")
    up = link.since_change_s
    if link.connected and up is not None and up >= grace_s:
        return Check.degraded(
            "mount",
            f"camera.mount = gimbal, but the autopilot announced no gimbal in {grace_s:g} s "
            "(no GIMBAL_MANAGER_INFORMATION, no GIMBAL_DEVICE_ATTITUDE_STATUS): persons are "
            'reported without a fix; a hard-mounted camera needs camera.mount = "fixed" and '
            "camera.mount_pitch_deg",
        )
    return Check.ok("mount", "gimbal (not announced yet)")


def geometry_health(geometry: CameraGeometry | None, camera: CameraConfig) -> Check | None:
    """Does the configured camera (hfov from ``camera.hfov_deg`` or fx, width, height) agree
    with what a MAVLink camera announced (`CameraGeometry.mismatches`)? Degraded naming each
    difference: the per-frame FOV is then the configured one scaled by the announced zoom, and
    a wrong configured hfov misplaces every fix in proportion. None (no check) while no MAVLink
    camera has announced itself."""
    if geometry is None or not geometry.announced or geometry.component is None:
        return None
    hfov = float(Intrinsics.from_config(camera).hfov_deg[0])
    found = geometry.mismatches(hfov, camera.width, camera.height, camera.fov_tolerance_deg)
    where = f"MAVLink camera {geometry.component[0]}/{geometry.component[1]}"
    if found:
        return Check.degraded(
            "geometry",
            f"configured camera disagrees with {where}: {'; '.join(found)}: "
            "set camera.hfov_deg (or fx/fy), width and height to the camera's",
        )
    latest = geometry.fov.latest()
    now = "" if latest is None else f", hfov now {latest[1][0]:.1f}°"
    return Check.ok("geometry", f"agrees with {where}{now}")


async def warn_on_check(
    check: Callable[[], Check | None], event: str, every_s: float = 1.0
) -> None:
    """A start-up warning for a health rule: ``event`` logged once when ``check`` turns
    degraded (and again with a new reason, or if it clears and comes back)."""
    said: str | None = None
    while True:
        found = check()
        if found is not None and found.level != "ok" and found.reason != said:
            log.warning(event, check=found.name, reason=found.reason)
        said = found.reason if found is not None and found.level != "ok" else None
        await asyncio.sleep(every_s)


def terrain_health(found: TerrainComparison | None, threshold_m: float) -> Check | None:
    """ArduPilot's TERRAIN_REPORT against the DEM and the altitude (`sard.geo.terrain_check`):
    degraded with both numbers when they differ by more than ``threshold_m`` (the DEM, the
    autopilot's terrain database or its altitude is off, and the fixes with it); ok with the
    differences; None (no check) without a DEM, a report, or with the check off."""
    if found is None or threshold_m <= 0:
        return None
    if found.disagrees(threshold_m):
        return Check.degraded(
            "terrain",
            f"{found.describe()}: beyond {threshold_m:g} m: the DEM or the altitude is off",
        )
    return Check.ok(
        "terrain",
        f"agrees with TERRAIN_REPORT: ground {found.ground_diff_m:+.1f} m, "
        f"height above terrain {found.height_diff_m:+.1f} m",
    )


def scatter_health(disagreeing: Mapping[int, Scatter]) -> Check:
    """Degraded, naming the tracks whose fixes disagree (`sard.geo.fusion.scatter_test`): the
    person is found, but where is in doubt by more than the fixes' 1-σ claims."""
    named = ", ".join(
        f"track {tid} (χ²/dof {s.ratio:.1f})" for tid, s in sorted(disagreeing.items())[:5]
    )
    more = f" +{len(disagreeing) - 5} more" if len(disagreeing) > 5 else ""
    return Check.degraded("geo", f"{SCATTER_HINT}: {named}{more}")


def self_calibration_health(status: SelfCalStatus) -> Check:
    """``[geo] self_calibration`` on: ok with the last fit's biases (or why there is none);
    degraded, in ``report`` as in ``apply``, when a fitted bias differs from the one in effect
    by more than ``self_calibration_warn_deg`` and by more than 3 standard errors (the fixes
    are off by that angle: apply it, or write it to ``[camera]``)."""
    fit = status.fit
    if fit is None:
        return Check.ok("self_calibration", "no stationary track seen from enough headings yet")
    if "refused" in fit:
        return Check.ok("self_calibration", f"fit refused: {fit['refused']}")
    fitted, se = fit["fitted"], fit["stderr"]
    named = {p: f"{ANGLES[p]} {fitted[p]:+.1f} ± {se[p]:.1f}°" for p in ANGLES}
    large = [
        named[p]
        for p in ANGLES
        if abs(d := fitted[p] - getattr(status.in_effect, p)) > status.warn_deg
        and abs(d) > 3 * se[p]
    ]
    if large:
        why = f"; not applied: {status.not_applied}" if status.not_applied else ""
        return Check.degraded("self_calibration", f"biases large: {', '.join(large)}{why}")
    done = "applied" if status.applied else "reported"
    return Check.ok("self_calibration", f"{', '.join(named.values())} ({done})")


def link_health(link: LinkState, staleness_s: float) -> Check:
    """No heartbeat: failed; a pose stream not arriving: degraded naming it and its message
    (sard asked for it; the autopilot does not send it); else `link_quality`."""
    if not link.connected:
        why = "" if link.socket is None or link.socket.error is None else f" ({link.socket.error})"
        return Check.failed("link", f"no autopilot heartbeat on {link.url}{why}")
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
        what = "datagrams" if is_udp(link.url) else "connections"
        return Check.degraded(
            "link",
            f"refusing {what} from a second source ({sock.foreign_from}; {sock.foreign} "
            f"so far): only {sock.peer} is accepted",
        )
    ratio = None if link.loss is None else link.loss.window_loss
    if ratio is None:
        return Check.ok("link")
    text = f"packet loss {100 * ratio:.1f} % over the last 60 s"
    return Check.degraded("link", text) if ratio >= HIGH_LOSS else Check.ok("link", text)


async def warn_on_mount_mismatch(
    mount: Mount, state: Callable[[], LinkState], every_s: float = 1.0
) -> None:
    """The start-up warning of `mount_health`: ``camera_mount_mismatch`` once when the mount
    check turns degraded (and again if it clears and comes back), for as long as it runs."""
    said: str | None = None
    while True:
        check = mount_health(mount, state())
        if check.level != "ok" and check.reason != said:
            log.warning("camera_mount_mismatch", mount=mount, reason=check.reason)
        said = check.reason if check.level != "ok" else None
        await asyncio.sleep(every_s)
