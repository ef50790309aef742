"""Known truth over terrain: a person on a 10 % slope, and one in a valley seen over a ridge.

The drone flies past each person; every frame's box is where the person's feet and head
project (with 1 px of noise), its pose is what the daemon builds from telemetry (height above
home, AMSL altitude). Through the daemon's per-frame core (`FrameProcessor`: geolocation,
tracking, fusion) with ``[geo] dem`` the confirmed track's fused fix is within 1 m; without
it (flat at the home altitude) the same frames err by tens of metres. The numbers are those
of docs/geolocation.md's terrain section.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest
from dem_support import LocalTerrain, write_geotiff

from sard.config import SardConfig, parse_config
from sard.detect.postprocess import Detection
from sard.geo.camera import project
from sard.geo.fix import Fixes
from sard.geo.frames import orientation_from_angles
from sard.geo.fusion import fuse_fixes
from sard.service.pipeline import CameraPose, FrameProcessor, fuse_points
from sard.track import GroundPoint, Track, ground_distance_m

LAT0, LON0 = 46.52, 7.96
PERSON_M = 1.7
Surface = Callable[[np.ndarray, np.ndarray], np.ndarray]


def slope(n: Any, e: Any) -> Any:
    """10 % up to the east."""
    return 800.0 + 0.10 * e + 0 * n


def valley(n: Any, e: Any) -> Any:
    """A valley along north (floor 600 m at e = 0) with a ridge 90 m high at e = −120 m."""
    return 600.0 + 0.0015 * e * e + 90.0 * np.exp(-(((e + 120.0) / 25.0) ** 2)) + 0 * n


@dataclass(frozen=True)
class Scene:
    surface: Surface
    home_ne: tuple[float, float]
    """Take-off point (metres from the person)."""
    flight_height_m: float
    """Above home."""
    path: Callable[[float], tuple[float, float]]
    """Drone north/east (m) at frame fraction 0..1."""


SCENES = {
    # A pass 150 m down the slope from the person, 90 m above a take-off point 300 m down it
    # (an orbit would hide the flat bias from the fused fix: it points outwards all round).
    "slope": Scene(slope, (0.0, -300.0), 90.0, lambda f: (-80 + 160 * f, -150.0)),
    # Past the ridge, 100 m above a take-off point beyond it, looking over it into the valley.
    "ridge": Scene(valley, (0.0, -300.0), 100.0, lambda f: (-60 + 120 * f, -220.0)),
}  # fmt: skip


def _dem(tmp_path: Path, scene: Scene) -> tuple[Path, LocalTerrain]:
    local = LocalTerrain(LAT0, LON0, scene.surface)

    def height(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        return scene.surface(*local.local(lat, lon))

    tif = write_geotiff(tmp_path / "dem.tif", height, south=LAT0 - 0.01, west=LON0 - 0.01,
                        size_deg=0.02, pixels=400)  # fmt: skip
    return tif, local


Frames = list[tuple[CameraPose, Detection]]


def _frames(
    cfg: SardConfig, scene: Scene, local: LocalTerrain, n_frames: int = 12
) -> tuple[Frames, GroundPoint]:
    """(pose, detection) per frame, and the person's truth."""
    rng = np.random.default_rng(5)
    person_h = float(scene.surface(np.zeros(1), np.zeros(1))[0])
    home_amsl = float(scene.surface(np.array([scene.home_ne[0]]), np.array([scene.home_ne[1]]))[0])
    ins = FrameProcessor(cfg).intrinsics(cfg.camera.width, cfg.camera.height)
    out: Frames = []
    for k in range(n_frames):
        n, e = scene.path(k / n_frames)
        lat, lon = local.latlon(n, e)
        amsl = home_amsl + scene.flight_height_m
        ned = [pymap3d.geodetic2ned(LAT0, LON0, person_h + dz, lat, lon, amsl) for dz in
               (0.0, PERSON_M)]  # fmt: skip
        (pn, pe, pd), (_, _, hd) = ned
        yaw = math.degrees(math.atan2(pe, pn))
        pitch = -math.degrees(math.atan2(pd, math.hypot(pn, pe))) + 3.0
        orient = orientation_from_angles(yaw, gimbal_pitch_deg=pitch)
        pose = CameraPose(k * 0.2, lat, lon, scene.flight_height_m, orient, yaw, amsl)
        u, v, ok = project([pn, pn], [pe, pe], [pd, hd], orient, ins)
        assert ok.all()
        u, v = u + rng.normal(0, 1, 2), v + rng.normal(0, 1, 2)
        half = abs(v[0] - v[1]) * 0.2
        out.append((pose, Detection((u[0] - half, v[1], u[0] + half, v[0]), 0.8, 0)))
    return out, GroundPoint(LAT0, LON0, np.eye(2), 0.0)


def _fly(cfg: SardConfig, frames: Frames) -> tuple[list[Fixes], list[Track]]:
    proc = FrameProcessor(cfg)
    fixes: list[Fixes] = []
    confirmed: list[Track] = []
    for pose, det in frames:
        out = proc.process(pose.t, width=cfg.camera.width, height=cfg.camera.height,
                           detections=[det], pose=pose)  # fmt: skip
        assert out.fixes is not None
        fixes.append(out.fixes)
        confirmed += out.update.newly_confirmed
    return fixes, confirmed


def _fused_error(fixes: list[Fixes], truth: GroundPoint) -> float:
    lat = np.concatenate([f.est_lat for f in fixes])
    lon = np.concatenate([f.est_lon for f in fixes])
    cov = np.concatenate([f.cov for f in fixes])
    fused = fuse_fixes(lat, lon, cov, gate_chi2=1e9)
    return ground_distance_m(GroundPoint(fused.lat, fused.lon, np.eye(2), 0), truth)


@pytest.mark.parametrize("name", ["slope", "ridge"])
def test_fused_fix_within_1_m_with_the_dem_where_flat_errs_10_m(tmp_path: Path, name: str) -> None:
    scene = SCENES[name]
    tif, local = _dem(tmp_path, scene)
    cfg_dem = parse_config({"geo": {"dem": [str(tif)]}})
    frames, truth = _frames(cfg_dem, scene, local)

    fixes, confirmed = _fly(cfg_dem, frames)
    assert all(f.ok.all() for f in fixes)
    assert {str(s) for f in fixes for s in (f.terrain if f.terrain is not None else [])} == {"dem"}
    assert len(confirmed) == 1
    track = confirmed[0]
    assert track.fused is not None
    assert track.fused.terrain == "dem"  # what the alert's fix.terrain says
    dem_error = ground_distance_m(track.fused, truth)
    assert dem_error < 1.0

    flat_cfg = SardConfig()
    flat_fixes, _ = _fly(flat_cfg, frames)
    assert all(str(f.terrain[0]) == "flat-home" for f in flat_fixes if f.terrain is not None)
    flat_error = _fused_error([f for f in flat_fixes if f.ok.all()], truth)
    assert flat_error >= 10.0
    frame_errors = [
        ground_distance_m(GroundPoint(f.est_lat[0], f.est_lon[0], np.eye(2), 0), truth)
        for f in flat_fixes if f.ok.all()
    ]  # fmt: skip
    assert np.median(frame_errors) >= 10.0


def test_the_ridge_hides_the_valley_floor_behind_it(tmp_path: Path) -> None:
    """The bottom of the frame looks at the ridge's face: the fix is on the ridge, not in the
    valley behind it where the same ray would go on to."""
    scene = SCENES["ridge"]
    tif, local = _dem(tmp_path, scene)
    cfg = parse_config({"geo": {"dem": [str(tif)]}})
    frames, _ = _frames(cfg, scene, local, n_frames=1)
    pose = frames[0][0]
    geo = FrameProcessor(cfg).geolocator
    w, h = cfg.camera.width, cfg.camera.height
    fixes = geo.fix_pixels(pose.lat_deg, pose.lon_deg, pose.alt_m, w / 2, h - 1,
                           orientation=pose.orientation, alt_amsl_m=pose.alt_amsl_m)  # fmt: skip
    assert fixes.ok.all()
    assert fixes.ground_alt_m is not None
    assert fixes.ground_alt_m[0] > 640  # on the ridge (floor 600 m)
    _, e, _ = pymap3d.geodetic2ned(fixes.est_lat[0], fixes.est_lon[0], 0, LAT0, LON0, 0)
    assert -150 < e < -100  # the ridge at e = −120 m


def test_a_point_fused_from_dem_and_flat_fixes_says_mixed() -> None:
    def point(terrain: str | None) -> GroundPoint:
        return GroundPoint(LAT0, LON0, np.eye(2), 1.0, terrain)

    dem = fuse_points([point("dem"), point("dem")], 9.21, 0.0)
    assert dem is not None and dem.terrain == "dem"
    mixed = fuse_points([point("dem"), point("flat-home")], 9.21, 0.0)
    assert mixed is not None and mixed.terrain == "mixed"
