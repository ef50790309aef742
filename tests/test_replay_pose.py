"""A replayed frame's camera pose goes the daemon's way: its `Geolocator`, datum and terrain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sard.config import parse_config
from sard.geo.engine import Geolocator
from sard.geo.frames import ArrayLike, FloatArray
from sard.replay.run import camera_pose
from sard.replay.telemetry import Sample
from sard.service.pipeline import CameraPose, FrameProcessor
from sard.service.poses import camera_pose as daemon_pose
from sard.telemetry.buffer import Pose

LAT, LON = 50.2944, 18.6734


class Slope:
    """Terrain rising 1 m per 10⁻⁴ degree of latitude north of `LAT`, 300 m there."""

    def elevation_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
        lat = np.broadcast_to(np.asarray(lat_deg, np.float64), np.shape(lon_deg))
        return 300.0 + (np.atleast_1d(lat) - LAT) * 1e4


def _geolocator(datum: str, gimbal_frame: str = "earth") -> Geolocator:
    cfg = parse_config(
        {
            "geo": {"datum": datum, "ground_elevation_m": 250.0},
            "camera": {"gimbal_frame": gimbal_frame, "heading_bias_deg": 1.5},
        }
    )
    return Geolocator.from_config(cfg.geo, cfg.camera, terrain=Slope())


def _sample(
    lat: float, alt_m: float = 20.0, alt_amsl_m: float = 330.0, yaw_deg: float = 30.0
) -> Sample:
    return Sample(0.0, lat, LON, alt_m=alt_m, alt_amsl_m=alt_amsl_m, yaw_deg=yaw_deg,
                  pitch_deg=2.0, roll_deg=-1.0)  # fmt: skip


def _pose(s: Sample) -> Pose:
    """The daemon's telemetry pose of the same moment, without a gimbal stream."""
    return Pose(s.t, s.lat_deg, s.lon_deg, s.alt_m, s.alt_amsl_m, (1.0, 0.0, 0.0, 0.0),
                s.yaw_deg, s.pitch_deg, s.roll_deg, None, None, None, None, 3, 12, 0.0)  # fmt: skip


def _posed(found: CameraPose | str) -> CameraPose:
    assert isinstance(found, CameraPose), found
    return found


@pytest.mark.parametrize("north_deg", [0.0, 0.001])
def test_the_height_comes_from_the_geolocators_terrain_as_in_the_daemon(north_deg: float) -> None:
    geo = _geolocator("amsl")
    s = _sample(LAT + north_deg)
    replayed = _posed(camera_pose(s, geo, -90.0))
    ground = 300.0 + north_deg * 1e4  # the slope, not `ground_elevation_m` (250)
    assert replayed.alt_m == pytest.approx(330.0 - ground)
    assert replayed.alt_m == daemon_pose(_pose(s), geo).alt_m


def test_a_relative_datum_takes_the_height_above_take_off() -> None:
    geo = _geolocator("relative")
    assert _posed(camera_pose(_sample(LAT + 0.001), geo, -90.0)).alt_m == 20.0


def test_replay_and_daemon_give_one_orientation_with_the_calibration() -> None:
    geo = _geolocator("relative", gimbal_frame="earth")  # the daemon's camera mounted as DJI's
    s = _sample(LAT)
    replayed = _posed(camera_pose(s, geo, -90.0)).orientation.matrix
    np.testing.assert_allclose(replayed, daemon_pose(_pose(s), geo).orientation.matrix, atol=1e-12)
    # a log's gimbal angles are earth-framed whatever the daemon's camera mount
    body = _posed(camera_pose(s, _geolocator("relative", gimbal_frame="body"), -90.0))
    np.testing.assert_allclose(body.orientation.matrix, replayed, atol=1e-12)


def test_the_replay_builds_its_poses_with_the_processors_geolocator() -> None:
    cfg = parse_config({"geo": {"datum": "amsl", "ground_elevation_m": 250.0}})
    geo = FrameProcessor(cfg).geolocator
    assert _posed(camera_pose(_sample(LAT), geo, -90.0)).alt_m == 80.0


@pytest.mark.parametrize(
    ("datum", "missing", "why"),
    [
        ("amsl", {"alt_amsl_m": math.nan}, "no AMSL altitude in the log (datum = amsl)"),
        ("relative", {"alt_m": math.nan}, "no height above take-off in the log (rel_alt)"),
        ("relative", {"yaw_deg": math.nan}, "no heading in the log"),
    ],
)
def test_a_sample_without_what_the_pose_needs_says_why(
    datum: str, missing: dict[str, float], why: str
) -> None:
    found = camera_pose(_sample(LAT, **missing), _geolocator(datum), -90.0)
    assert isinstance(found, str) and found.startswith(why)


def test_no_terrain_under_the_vehicle_says_so() -> None:
    class Hole(Slope):
        def elevation_m(self, lat_deg: ArrayLike, lon_deg: ArrayLike) -> FloatArray:
            return np.full(np.shape(np.atleast_1d(lat_deg)), np.nan)

    cfg = parse_config({"geo": {"datum": "amsl"}})
    geo = Geolocator.from_config(cfg.geo, cfg.camera, terrain=Hole())
    assert camera_pose(_sample(LAT), geo, -90.0) == (
        f"no terrain elevation at {LAT:.6f}, {LON:.6f} (datum = amsl)"
    )
