"""A sloping scene: the renderer draws the ground plane and the persons on it, its DEM says the
same heights, and a planted person's feet pixel geolocates onto the person with that DEM
(centimetres) where flat ground errs by 12 m."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pymap3d
import pytest

from sard.config import SardConfig, parse_config
from sard.geo.dem import Dem
from sard.service.pipeline import FrameProcessor
from sitl.scene import SceneRenderer, load_scene
from sitl.scene.terrain import has_terrain, write_scene_dem

SLOPE = Path(__file__).resolve().parents[1] / "sitl" / "scenarios" / "slope.toml"
HOVER_T = 40.0
"""Scenario time when the drone hovers over its spot."""


def test_the_scene_dem_is_the_renderers_ground(tmp_path: Path) -> None:
    spec = load_scene(SLOPE)
    assert has_terrain(spec)
    dem = Dem.open([write_scene_dem(spec, tmp_path / "dem.tif")])
    o = spec.scenario.origin
    rng = np.random.default_rng(0)
    north, east = rng.uniform(-300, 300, 50), rng.uniform(-300, 300, 50)
    lat, lon, _ = pymap3d.ned2geodetic(north, east, 0, o.lat_deg, o.lon_deg, 0)
    renderer = SceneRenderer(spec, width=320, height=180)
    expected = [o.alt_amsl_m - renderer.ground_down(n, e) for n, e in zip(north, east, strict=True)]
    np.testing.assert_allclose(dem.elevation_m(lat, lon), expected, atol=0.01)
    dem.close()


def test_a_sloping_ground_point_projects_back_to_its_pixel() -> None:
    renderer = SceneRenderer(load_scene(SLOPE), width=320, height=180)
    view = renderer.view(renderer.render(HOVER_T).pose)
    for u, v in [(160, 90), (10, 170), (300, 20)]:
        point = view.ground_point(u, v)
        assert point is not None
        down = renderer.ground_down(*point)
        uv, _ = view.project([[point[0], point[1], down]])
        assert uv[0] == pytest.approx([u, v], abs=1e-6)
        h = view.ground_homography() @ np.array([point[0], point[1], 1.0])
        assert h[:2] / h[2] == pytest.approx([u, v], abs=1e-6)


def test_the_planted_persons_feet_geolocate_onto_it_with_the_dem(tmp_path: Path) -> None:
    spec = load_scene(SLOPE)
    st = spec.settings
    frame = SceneRenderer(spec, width=960, height=540).render(HOVER_T)
    (truth,) = frame.persons
    assert truth.in_view and truth.feet_px is not None
    u, v = truth.feet_px
    pose = frame.pose
    dem = write_scene_dem(spec, tmp_path / "dem.tif")
    errors = {}
    for name, cfg in {
        "dem": parse_config({"geo": {"dem": [str(dem)]}}),
        "flat": SardConfig(),
    }.items():
        geo = FrameProcessor(
            parse_config({**cfg.model_dump(mode="json"), "camera": {
                "width": 960, "height": 540, "hfov_deg": st.hfov_deg, "vfov_deg": st.vfov_deg}})
        ).geolocator  # fmt: skip
        orient = geo.orientation_from_angles(pose.yaw_deg, gimbal_pitch_deg=pose.gimbal_pitch_deg)
        fixes = geo.fix_pixels(pose.lat_deg, pose.lon_deg, pose.alt_rel_m, u, v,
                               orientation=orient, alt_amsl_m=pose.alt_amsl_m)  # fmt: skip
        assert fixes.ok.all()
        n, e, _ = pymap3d.geodetic2ned(fixes.est_lat[0], fixes.est_lon[0], 0,
                                       truth.lat_deg, truth.lon_deg, 0)  # fmt: skip
        errors[name] = float(np.hypot(n, e))
    assert errors["dem"] < 0.05
    assert errors["flat"] >= 10.0
