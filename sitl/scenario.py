"""Scripted flights for the fake autopilot, and the true pose at any scenario time.

A scenario is a small TOML file (see ``sitl/scenarios/``)::

    name = "orbit"
    autopilot = "ardupilot"          # or "px4": heartbeat flavour and flight-mode numbers
    arm_at_s = 1.0                   # scenario seconds; the vehicle sits on the ground before
    disarm_at_s = 3600.0             # lands at `climb_rate_m_s` so it touches down then
    [origin]                         # home: where the vehicle takes off
    lat_deg = 50.294249
    lon_deg = 18.673323
    alt_amsl_m = 260.0
    [flight]
    pattern = "orbit"                # hover | orbit | lawnmower
    altitude_m = 30.0                # above home
    speed_m_s = 5.0
    gimbal_pitch_deg = -45.0         # hover/lawnmower; an orbit keeps the camera on its centre
    mount = "fixed"                  # optional: no gimbal; the camera is pitched on the body
    mount_pitch_deg = -60.0          # … by this (0 = along the nose, −90 = down when level)
    ...

`pose_at_time` is pure: the fake streams exactly what it returns, and a scene renderer can
draw a frame for the same scenario time that agrees with the telemetry.

Conventions: angles in degrees; yaw 0 = north, clockwise (NED); pitch positive nose-up; gimbal
angles are in the **earth frame** (pitch −90 = nadir, yaw relative to north); scenario time
``t`` is seconds since the fake started (``FakeAutopilot.t0`` is its ``time.monotonic()``).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import pymap3d

Pattern = Literal["hover", "orbit", "lawnmower"]
Mount = Literal["gimbal", "fixed"]
Flavour = Literal["ardupilot", "px4"]
G = 9.80665


class ScenarioError(ValueError):
    """A scenario file is missing, not TOML, or has a bad field (message names the field)."""


@dataclass(frozen=True)
class Origin:
    lat_deg: float = 50.294249
    lon_deg: float = 18.673323
    alt_amsl_m: float = 260.0


@dataclass(frozen=True)
class Flight:
    pattern: Pattern = "hover"
    altitude_m: float = 30.0
    speed_m_s: float = 5.0
    climb_rate_m_s: float = 3.0
    gimbal_pitch_deg: float = -45.0
    heading_deg: float = 0.0
    """Hover: the heading held. Lawnmower: the direction of the first leg."""
    center_north_m: float = 0.0
    center_east_m: float = 0.0
    """Hover position / orbit centre, metres from home. A hover away from home takes off at
    home, climbs, then flies there in a straight line at ``speed_m_s`` (0: it is there from the
    start), as a real launch does: the launch crew is at home, the search is out there."""
    radius_m: float = 40.0
    length_m: float = 100.0
    width_m: float = 60.0
    spacing_m: float = 20.0
    mount: Mount = "gimbal"
    """``fixed``: the vehicle has no gimbal; the camera is hard-mounted at ``mount_pitch_deg``
    on the body, so it turns and tilts with the airframe (``gimbal_pitch_deg`` is unused)."""
    mount_pitch_deg: float = -90.0


@dataclass(frozen=True)
class Scenario:
    name: str = "hover"
    summary: str = ""
    """One line for `sard demo --help` (`sitl.catalog`)."""
    autopilot: Flavour = "ardupilot"
    arm_at_s: float = 0.0
    disarm_at_s: float = 1e9
    origin: Origin = field(default_factory=Origin)
    flight: Flight = field(default_factory=Flight)


@dataclass(frozen=True)
class TruePose:
    """The vehicle and gimbal as they really are at scenario time ``t``."""

    t: float
    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    alt_amsl_m: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    gimbal_roll_deg: float
    gimbal_pitch_deg: float
    gimbal_yaw_deg: float
    """Earth frame: yaw from north, clockwise; pitch −90 = straight down."""
    armed: bool
    in_air: bool


def read_toml(path: str | Path) -> dict[str, Any]:
    """A scenario file's tables; an unreadable file or bad TOML raises `ScenarioError`."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise ScenarioError(f"{p}: cannot read: {err.strerror}") from err
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{p}: not TOML: {err}") from err


def load_scenario(path: str | Path) -> Scenario:
    """Parse a scenario TOML; unknown keys and bad values raise `ScenarioError`."""
    return scenario_from_dict(read_toml(path), source=str(path))


SCENE_TABLES = ("scene", "person", "distractor")
"""Tables a scenario file carries for the scene renderer (`sitl.scene`); the flight ignores them."""


def scenario_from_dict(raw: dict[str, Any], *, source: str = "scenario") -> Scenario:
    top = {k: v for k, v in raw.items() if k not in SCENE_TABLES}
    origin = _section(Origin, top.pop("origin", {}), f"{source}: origin")
    flight = _section(Flight, top.pop("flight", {}), f"{source}: flight")
    sc = _section(Scenario, top, source)
    sc = Scenario(**{**sc.__dict__, "origin": origin, "flight": flight})
    _validate(sc, source)
    return sc


def _section(cls: type[Any], raw: Any, where: str) -> Any:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: expected a table")
    known = {f for f in cls.__dataclass_fields__ if f not in ("origin", "flight")}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ScenarioError(f"{where}: unknown key {unknown[0]!r}")
    for key, value in raw.items():
        default = getattr(cls(), key)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            raw[key] = float(value)
        elif not isinstance(raw[key], type(default)):
            raise ScenarioError(f"{where}.{key}: expected {type(default).__name__}")
    return cls(**raw)


def _validate(sc: Scenario, source: str) -> None:
    f, o = sc.flight, sc.origin
    checks = [
        (sc.autopilot in ("ardupilot", "px4"), "autopilot: ardupilot or px4"),
        (f.pattern in ("hover", "orbit", "lawnmower"), "flight.pattern: hover, orbit or lawnmower"),
        (-90 <= o.lat_deg <= 90 and -180 <= o.lon_deg <= 180, "origin: lat/lon out of range"),
        (0 < f.altitude_m <= 1000, "flight.altitude_m: in (0, 1000]"),
        (0 <= f.speed_m_s <= 50, "flight.speed_m_s: in [0, 50]"),
        (0 < f.climb_rate_m_s <= 20, "flight.climb_rate_m_s: in (0, 20]"),
        (-90 <= f.gimbal_pitch_deg <= 30, "flight.gimbal_pitch_deg: in [-90, 30]"),
        (f.mount in ("gimbal", "fixed"), "flight.mount: gimbal or fixed"),
        (-90 <= f.mount_pitch_deg <= 0, "flight.mount_pitch_deg: in [-90, 0]"),
        (f.radius_m > 0 and f.length_m > 0 and f.width_m >= 0, "flight: sizes must be > 0"),
        (f.spacing_m > 0, "flight.spacing_m: > 0"),
        (sc.disarm_at_s > sc.arm_at_s >= 0, "disarm_at_s must be after arm_at_s >= 0"),
    ]
    for section, values in (("flight", f.__dict__), ("origin", o.__dict__)):
        for key, value in values.items():
            if isinstance(value, float) and not math.isfinite(value):
                raise ScenarioError(f"{source}: {section}.{key}: not a finite number")
    for ok, what in checks:
        if not ok:
            raise ScenarioError(f"{source}: {what}")


def _altitude(sc: Scenario, t: float) -> tuple[float, float]:
    """Height above home and vertical speed (down positive) at ``t``."""
    f = sc.flight
    if not sc.arm_at_s <= t < sc.disarm_at_s:
        return 0.0, 0.0
    up = f.climb_rate_m_s * (t - sc.arm_at_s)
    down = f.climb_rate_m_s * (sc.disarm_at_s - t)
    alt = min(up, down, f.altitude_m)
    if alt == f.altitude_m:
        return alt, 0.0
    return alt, (-f.climb_rate_m_s if up < down else f.climb_rate_m_s)


def _lawnmower_path(f: Flight) -> list[tuple[float, float]]:
    """Boustrophedon corners (north, east) relative to the centre, first leg along heading."""
    legs = max(1, int(f.width_m // f.spacing_m) + 1)
    h = math.radians(f.heading_deg)
    along = (math.cos(h), math.sin(h))
    across = (math.cos(h + math.pi / 2), math.sin(h + math.pi / 2))
    pts: list[tuple[float, float]] = []
    for i in range(legs):
        off = i * f.spacing_m - f.width_m / 2
        ends = (
            (-f.length_m / 2, f.length_m / 2) if i % 2 == 0 else (f.length_m / 2, -f.length_m / 2)
        )
        for a in ends:
            pts.append(
                (
                    f.center_north_m + a * along[0] + off * across[0],
                    f.center_east_m + a * along[1] + off * across[1],
                )
            )
    return pts


def _along_polyline(pts: list[tuple[float, float]], d: float) -> tuple[float, float, float, float]:
    """Position and unit direction at distance ``d`` along ``pts`` travelled back and forth."""
    seg = [math.dist(a, b) for a, b in itertools.pairwise(pts)]
    total = sum(seg)
    if total <= 0:
        return pts[0][0], pts[0][1], 1.0, 0.0
    d %= 2 * total
    forward = d <= total
    if not forward:
        d = 2 * total - d
    for i, s in enumerate(seg):
        a, b = pts[i], pts[i + 1]
        if s > 0 and (d <= s or i == len(seg) - 1):
            k = min(d / s, 1.0)
            n, e = a[0] + k * (b[0] - a[0]), a[1] + k * (b[1] - a[1])
            dn, de = (b[0] - a[0]) / s, (b[1] - a[1]) / s
            return (n, e, dn, de) if forward else (n, e, -dn, -de)
        d -= s
    raise AssertionError("unreachable")  # pragma: no cover


def _hover_transit(sc: Scenario, t: float) -> tuple[float, float, float, float, float]:
    """Hover: north, east, unit direction and speed on the way from home to the hover point
    (climb at home to ``altitude_m`` first; at the point from the start when speed is 0)."""
    f = sc.flight
    far = math.hypot(f.center_north_m, f.center_east_m)
    if far == 0 or f.speed_m_s == 0:
        return f.center_north_m, f.center_east_m, 0.0, 0.0, 0.0
    dn, de = f.center_north_m / far, f.center_east_m / far
    climbed_at = sc.arm_at_s + f.altitude_m / f.climb_rate_m_s
    flown = min(far, max(0.0, f.speed_m_s * (t - climbed_at)))
    moving = 0 < flown < far and t < sc.disarm_at_s
    return dn * flown, de * flown, dn, de, f.speed_m_s if moving else 0.0


def pose_at_time(sc: Scenario, t: float) -> TruePose:
    """The true vehicle pose and gimbal angles at scenario time ``t`` (seconds)."""
    f, o = sc.flight, sc.origin
    alt, vd = _altitude(sc, t)
    in_air = alt > 0.05
    armed = sc.arm_at_s <= t < sc.disarm_at_s
    tau = max(0.0, t - sc.arm_at_s) if in_air else 0.0
    roll = 0.0
    gimbal_pitch = f.gimbal_pitch_deg
    if f.pattern == "orbit":
        omega = f.speed_m_s / f.radius_m
        ang = omega * tau  # clockwise seen from above: north → east
        n = f.center_north_m + f.radius_m * math.cos(ang)
        e = f.center_east_m + f.radius_m * math.sin(ang)
        dn, de = -math.sin(ang), math.cos(ang)
        speed = f.speed_m_s if in_air else 0.0
        yaw = math.degrees(math.atan2(de, dn)) % 360
        roll = math.degrees(math.atan2(speed * speed / f.radius_m, G))
        gimbal_yaw = math.degrees(math.atan2(f.center_east_m - e, f.center_north_m - n)) % 360
        gimbal_pitch = -math.degrees(math.atan2(alt, f.radius_m)) if in_air else 0.0
    elif f.pattern == "lawnmower":
        n, e, dn, de = _along_polyline(_lawnmower_path(f), f.speed_m_s * tau)
        speed = f.speed_m_s if in_air else 0.0
        yaw = math.degrees(math.atan2(de, dn)) % 360
        gimbal_yaw = yaw
    else:
        n, e, dn, de, speed = _hover_transit(sc, t)
        yaw = f.heading_deg % 360
        gimbal_yaw = yaw
    pitch = -0.8 * speed  # a multirotor leans into its travel, ~0.8° per m/s
    roll = roll if in_air else 0.0
    gimbal_roll = 0.0
    if f.mount == "fixed":
        gimbal_yaw, gimbal_pitch, gimbal_roll = _fixed_camera(yaw, pitch, roll, f.mount_pitch_deg)
    lat, lon, h = pymap3d.ned2geodetic(n, e, -alt, o.lat_deg, o.lon_deg, o.alt_amsl_m)
    return TruePose(
        t=t,
        lat_deg=float(lat),
        lon_deg=float(lon),
        alt_rel_m=alt,
        alt_amsl_m=float(h),
        roll_deg=roll,
        pitch_deg=pitch,
        yaw_deg=yaw,
        vn_m_s=speed * dn,
        ve_m_s=speed * de,
        vd_m_s=vd,
        gimbal_roll_deg=gimbal_roll,
        gimbal_pitch_deg=gimbal_pitch,
        gimbal_yaw_deg=gimbal_yaw,
        armed=armed,
        in_air=in_air,
    )


def _fixed_camera(
    yaw: float, pitch: float, roll: float, mount_pitch: float
) -> tuple[float, float, float]:
    """Earth-frame (yaw, pitch, roll) of a camera pitched ``mount_pitch`` on a body at
    ``(yaw, pitch, roll)``: the ZYX angles of ``R_body·Ry(mount_pitch)``, built here from the
    axes (not from `sard.geo`, which the scene checks)."""
    y, p, r, m = (math.radians(a) for a in (yaw, pitch, roll, mount_pitch))
    cy, sy, cp, sp = math.cos(y), math.sin(y), math.cos(p), math.sin(p)
    cr, sr = math.cos(r), math.sin(r)
    # body axes in NED: forward, right, down (the columns of Rz(y)·Ry(p)·Rx(r))
    fwd = (cp * cy, cp * sy, -sp)
    right = (sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp)
    down = (cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp)
    # the camera's axes: the body's turned by the mount pitch about the body's right axis
    cam_fwd = tuple(math.cos(m) * a - math.sin(m) * b for a, b in zip(fwd, down, strict=True))
    cam_down = tuple(math.sin(m) * a + math.cos(m) * b for a, b in zip(fwd, down, strict=True))
    g_pitch = math.degrees(math.asin(max(-1.0, min(1.0, -cam_fwd[2]))))
    g_yaw = math.degrees(math.atan2(cam_fwd[1], cam_fwd[0])) % 360
    g_roll = math.degrees(math.atan2(right[2], cam_down[2]))
    return g_yaw, g_pitch, g_roll
