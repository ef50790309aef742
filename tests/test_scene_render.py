"""The scene renderer agrees with sard.geo: planted persons come back where they were planted."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sard.geo.fix import ground_fix
from sard.geo.frames import orientation_from_angles
from sard.geo.intrinsics import Intrinsics
from sitl.scenario import ScenarioError, TruePose, pose_at_time
from sitl.scene import SceneCamera, SceneRenderer, View, camera_axes, scene_from_dict
from sitl.scene.ground import Ground
from sitl.scene.source import SceneSource
from sitl.scene.video import write_dji_srt, write_video

SMALL = {"width": 320, "height": 180, "ground_res_m": 0.1, "extent_m": 45.0}


def scene(alt: float = 20.0, pitch: float = -45.0, **extra: Any) -> dict[str, Any]:
    return {
        "name": "test",
        "flight": {"pattern": "hover", "altitude_m": alt, "gimbal_pitch_deg": pitch,
                   "climb_rate_m_s": 20.0, "heading_deg": 30.0},
        "scene": {**SMALL, "seed": 5},
        "person": [
            {"north_m": 17.0, "east_m": 10.0, "pose": "standing"},
            {"north_m": 14.0, "east_m": 4.0, "pose": "sitting"},
            {"north_m": 20.0, "east_m": 14.0, "pose": "lying", "heading_deg": 70.0},
        ],
        "distractor": [{"north_m": 15.0, "east_m": 12.0, "kind": "bag"},
                       {"north_m": 18.0, "east_m": 6.0, "kind": "rock"},
                       {"north_m": 12.0, "east_m": 9.0, "kind": "shadow", "size_m": 1.7}],
        **extra,
    }  # fmt: skip


def sard_fix(pose: TruePose, cam: SceneCamera, u: float, v: float) -> tuple[float, float]:
    """sard.geo's inverse: the pixel's ground point from the pose as the fake streams it."""
    orient = orientation_from_angles(
        pose.yaw_deg,
        gimbal_pitch_deg=pose.gimbal_pitch_deg,
        gimbal_yaw_deg=pose.gimbal_yaw_deg - pose.yaw_deg,
        gimbal_roll_deg=pose.gimbal_roll_deg,
    )
    ins = Intrinsics.from_fov(cam.width, cam.height, cam.hfov_deg, cam.vfov_deg)
    fixes = ground_fix(
        pose.lat_deg, pose.lon_deg, pose.alt_rel_m, u, v, orientation=orient, intrinsics=ins
    )
    assert fixes.ok.all(), fixes.reason
    return float(fixes.est_lat[0]), float(fixes.est_lon[0])


def dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    n, e, _ = pymap3d.geodetic2ned(lat1, lon1, 0.0, lat2, lon2, 0.0)
    return float(math.hypot(n, e))


@pytest.mark.parametrize(("alt", "pitch"), [(15.0, -45.0), (25.0, -60.0), (30.0, -90.0)])
def test_feet_pixels_geolocate_back_to_the_planted_positions(alt: float, pitch: float) -> None:
    spec = scene(alt, pitch)
    if pitch == -90.0:  # bring the persons under the camera
        for p in spec["person"]:
            p["north_m"] -= 14.0
            p["east_m"] -= 8.0
    r = SceneRenderer(scene_from_dict(spec))
    frame = r.render(5.0)
    assert frame.pose.alt_rel_m == alt
    seen = [p for p in frame.persons if p.in_view]
    assert len(seen) == 3
    for p in seen:
        assert p.feet_px is not None
        lat, lon = sard_fix(frame.pose, r.camera, *p.feet_px)
        assert dist_m(lat, lon, p.lat_deg, p.lon_deg) < 0.03


@settings(max_examples=60, deadline=None)
@given(
    yaw=st.floats(0, 360),
    pitch=st.floats(-90, -20),
    roll=st.floats(-15, 15),
    alt=st.floats(5, 120),
    u=st.floats(0.05, 0.95),
    v=st.floats(0.05, 0.95),
)
def test_projection_inverts_sard_geo_ray_cast(
    *, yaw: float, pitch: float, roll: float, alt: float, u: float, v: float
) -> None:
    """Two independent pinholes: sard.geo's ray cast, then this renderer's projection."""
    cam = SceneCamera(1920, 1080, 76.0, 49.0)
    orient = orientation_from_angles(yaw, gimbal_pitch_deg=pitch, gimbal_roll_deg=roll)
    ins = Intrinsics.from_fov(cam.width, cam.height, cam.hfov_deg, cam.vfov_deg)
    fixes = ground_fix(0.0, 0.0, alt, u * cam.width, v * cam.height, orientation=orient,
                       intrinsics=ins, max_range_m=1e6)  # fmt: skip
    if not fixes.ok[0]:
        return  # the pixel looks above the horizon
    view = View(cam, np.array([0.0, 0.0, -alt]), camera_axes(yaw, pitch, roll))
    uv, z = view.project([[fixes.north_m[0], fixes.east_m[0], 0.0]])
    assert z[0] > 0
    assert uv[0, 0] == pytest.approx(u * cam.width, abs=1e-6 * cam.width)
    assert uv[0, 1] == pytest.approx(v * cam.height, abs=1e-6 * cam.width)


def test_a_ground_marker_is_drawn_where_sard_geo_says_it_is() -> None:
    """The rasterisation (homography, half-pixel shifts) is right, not only the algebra."""
    spec = scene_from_dict(scene(15.0, -60.0, person=[], distractor=[]))
    r = SceneRenderer(spec, width=640, height=360)
    res, extent = 0.01, 40.0
    size = round(2 * extent / res)
    tex = np.full((size, size, 3), 40, np.uint8)
    pose = pose_at_time(spec.scenario, 5.0)
    n0, e0 = 9.37, 3.81  # the marker's centre, metres from the origin
    i, j = round((e0 + extent) / res), round((extent - n0) / res)
    tex[j - 10 : j + 10, i - 10 : i + 10] = 255  # 0.2 m square centred on (n0, e0)
    r.ground = Ground((tex,), res, extent)
    img = r.render_pose(pose).image.astype(np.float64)[:, :, 1]
    w = np.clip(img - 40, 0, None)
    ys, xs = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    u, v = (w * (xs + 0.5)).sum() / w.sum(), (w * (ys + 0.5)).sum() / w.sum()
    lat, lon = sard_fix(pose, r.camera, u, v)
    lat0, lon0, _ = pymap3d.ned2geodetic(n0, e0, 0, spec.scenario.origin.lat_deg,
                                         spec.scenario.origin.lon_deg, 0)  # fmt: skip
    assert dist_m(lat, lon, float(lat0), float(lon0)) < 0.05


def test_standing_persons_stand_up_and_lying_ones_lie_down() -> None:
    r = SceneRenderer(scene_from_dict(scene(15.0, -45.0)), width=960, height=540)
    frame = r.render(5.0)
    standing, _, lying = frame.persons
    assert standing.box is not None and lying.box is not None and standing.feet_px is not None
    x1, y1, x2, y2 = standing.box
    assert (y2 - y1) > 2.0 * (x2 - x1)  # a billboard, not a squashed decal
    assert abs(y2 - standing.feet_px[1]) < 2.0
    assert abs((x1 + x2) / 2 - standing.feet_px[0]) < 2.0
    lx1, ly1, lx2, ly2 = lying.box
    assert (lx2 - lx1) > (ly2 - ly1)  # seen from its side at 70° off the camera's heading


def test_rendering_is_deterministic_and_seeded() -> None:
    a = SceneRenderer(scene_from_dict(scene())).render(5.0).image
    b = SceneRenderer(scene_from_dict(scene())).render(5.0).image
    other = scene()
    other["scene"]["seed"] = 6
    c = SceneRenderer(scene_from_dict(other)).render(5.0).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_horizon_in_view_is_sky_not_mirrored_ground() -> None:
    r = SceneRenderer(scene_from_dict(scene(10.0, -10.0)))
    img = r.render(5.0).image
    assert np.abs(img[0].astype(int) - [235, 215, 190]).max() <= 2  # top row: sky colour
    assert img[-1, :, 1].mean() > img[-1, :, 0].mean()  # bottom row: green ground


def test_scene_tables_are_validated() -> None:
    with pytest.raises(ScenarioError, match=r"person\[0\]: unknown key 'colour'"):
        scene_from_dict(scene(person=[{"north_m": 1.0, "colour": "#ff0000"}]))
    with pytest.raises(ScenarioError, match=r"person\[0\].pose"):
        scene_from_dict(scene(person=[{"pose": "flying"}]))
    with pytest.raises(ScenarioError, match="not both"):
        scene_from_dict(scene(person=[{"north_m": 1.0, "lat_deg": 50.0, "lon_deg": 18.0}]))
    with pytest.raises(ScenarioError, match=r"distractor\[0\].kind"):
        scene_from_dict(scene(distractor=[{"kind": "car"}]))
    with pytest.raises(ScenarioError, match=r"scene.width: expected an integer"):
        scene_from_dict(scene(scene={"width": 1.5}))
    with pytest.raises(ScenarioError, match="flight"):  # the flight is still sitl.scenario's
        scene_from_dict({"flight": {"pattern": "zigzag"}})
    with pytest.raises(ScenarioError, match=r"scene\.palette: rgb or thermal"):
        scene_from_dict(scene(scene={"palette": "infrared"}))


def test_thermal_palette_is_grey_with_a_dim_ground_and_warm_people() -> None:
    raw = scene(scene={"palette": "thermal", "width": 320, "height": 256},
                person=[{"north_m": 17.0, "east_m": 10.0, "shirt": "#f0f0f0",
                         "trousers": "#e0e0e0", "skin": "#ffffff"}], distractor=[])  # fmt: skip
    r = SceneRenderer(scene_from_dict(raw))
    frame = r.render(5.0)
    img = frame.image
    assert (img[..., 0] == img[..., 1]).all() and (img[..., 1] == img[..., 2]).all()
    box = frame.persons[0].box
    assert box is not None
    x0, y0, x1, y1 = (round(v) for v in box)
    person = img[y0:y1, x0:x1, 0]
    ground = np.concatenate([img[:y0, :, 0].ravel(), img[y1:, :, 0].ravel()])
    assert np.percentile(ground, 99) < 110  # the ground stays cool and dim
    assert person.max() > 200  # the body is warm


def test_persons_may_be_placed_by_lat_lon() -> None:
    spec = scene_from_dict(scene())
    p = spec.persons[0]
    again = scene_from_dict(scene(person=[{"lat_deg": p.lat_deg, "lon_deg": p.lon_deg}]))
    assert again.persons[0].north_m == pytest.approx(p.north_m, abs=1e-3)
    assert again.persons[0].east_m == pytest.approx(p.east_m, abs=1e-3)


def test_clip_video_sidecar_and_srt(tmp_path: Path) -> None:
    r = SceneRenderer(scene_from_dict(scene()))
    clip = write_video(r, tmp_path / "clip.avi", 4.0, 5.0, fps=5.0)
    cap = cv2.VideoCapture(str(clip.video))
    frames = 0
    while cap.read()[0]:
        frames += 1
    cap.release()
    assert frames == len(clip.poses) == 5
    lines = clip.truth.read_text().splitlines()
    assert len(lines) == 5 and '"persons"' in lines[0]
    srt = write_dji_srt(clip.poses, tmp_path / "clip.SRT", clip.fps)
    text = srt.read_text()
    assert text.count("-->") == 5 and "gb_pitch: -45.0" in text
    folder = write_video(r, tmp_path / "frames", 4.0, 4.4, fps=5.0)
    assert len(list(folder.video.glob("*.jpg"))) == 2


class StepClock:
    def __init__(self, t: float) -> None:
        self.t = t

    def monotonic(self) -> float:
        return self.t

    def wait(self, stop: Any, seconds: float) -> bool:
        self.t += seconds
        return False


def test_live_source_renders_the_fake_clock_time() -> None:
    r = SceneRenderer(scene_from_dict(scene()))
    clock = StepClock(1000.0)
    src = SceneSource(r, t0=990.0, clock=clock)
    src.open()
    got = src.read()
    assert got is not None and got.t_capture == 1000.0
    assert src.last is not None and src.last.t == pytest.approx(10.0)
    assert np.array_equal(got.image, r.render(10.0).image)
    src.close()


def test_resolution_override_keeps_the_geometry() -> None:
    spec = scene_from_dict(scene())
    small = SceneRenderer(spec).render(5.0)
    big = SceneRenderer(replace(spec, settings=replace(spec.settings, width=640, height=360)))
    f = big.render(5.0)
    for a, b in zip(small.persons, f.persons, strict=True):
        assert a.feet_px is not None and b.feet_px is not None
        assert b.feet_px[0] == pytest.approx(2 * a.feet_px[0])
        assert b.feet_px[1] == pytest.approx(2 * a.feet_px[1])
