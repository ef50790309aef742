"""GPX, KML and GeoJSON of a flight, read back by real parsers (gpxpy, fastkml, geojson, shapely);
the uncertainty circle's geometry as a property; `sard replay` writing all three."""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from pathlib import Path
from typing import Any

import geojson
import gpxpy
import pytest
import shapely.geometry
from fastkml import kml
from fastkml.features import Placemark
from hypothesis import given, settings
from hypothesis import strategies as st
from test_replay_run import SCENE, run_replay

from sard.integrations.mapfiles import (
    CIRCLE_VERTICES,
    MAX_PATH_POINTS,
    MapExport,
    MapPerson,
    PathPoint,
    circle_ring,
    decimate,
    to_geojson,
    to_gpx,
    to_kml,
)
from sitl.scene import SceneRenderer, scene_from_dict, write_dji_srt, write_video

pytestmark = pytest.mark.integrations

T0 = 1_797_000_000.0  # 2026-12-10
PERSONS = [
    MapPerson(3, 47.3977419, 8.5455939, 2.4, 0.91, T0 + 12.5, None, (47.3978, 8.5456, 15.0), 7),
    MapPerson(8, -33.8567844, 151.2152967, 11.0, 0.55, T0 + 40.0, None, None, 1),
]
PATH = [PathPoint(47.3977 + i * 1e-5, 8.5455 + i * 2e-5, 15.0, T0 + i) for i in range(50)]
EXPORT = MapExport("ses_test", PERSONS, PATH)


def haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance on the mean sphere, written apart from the module under test."""
    r = 6_371_008.8
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))


def check_gpx(data: bytes, persons: list[MapPerson], path_points: int | None) -> None:
    gpx = gpxpy.parse(data.decode())
    assert gpx.version == "1.1"
    got = {w.name: w for w in gpx.waypoints}
    assert set(got) == {p.name for p in persons}
    for p in persons:
        w = got[p.name]
        assert w.description is not None
        assert (w.latitude, w.longitude) == pytest.approx((p.lat_deg, p.lon_deg), abs=1e-7)
        assert f"sigma_m {p.sigma_m:.1f}" in w.description
        assert f"confidence {p.confidence:.2f}" in w.description
        assert f"track {p.track_id}" in w.description
        if p.seen_at is not None:
            assert w.time is not None
            assert w.time.timestamp() == pytest.approx(p.seen_at, abs=1e-3)
    if path_points is not None:
        (trk,) = gpx.tracks
        assert len(trk.segments[0].points) == path_points


def check_kml(data: bytes, persons: list[MapPerson]) -> None:
    doc = kml.KML.parse(io.BytesIO(data), validate=True)  # the OGC KML 2.2 XSD
    marks = list(_placemarks(doc))
    points = {
        m.name: m for m in marks if m.geometry is not None and m.geometry.geom_type == "Point"
    }
    assert set(points) == {p.name for p in persons}
    for p in persons:
        geom = points[p.name].geometry
        assert (geom.y, geom.x) == pytest.approx((p.lat_deg, p.lon_deg), abs=1e-7)
        for level in (1, 2):
            (ring,) = [m for m in marks if m.name.startswith(f"{p.name}: {level}-sigma")]
            coords = list(ring.geometry.exterior.coords)
            assert coords[0] == coords[-1]
            lon, lat = coords[len(coords) // 3][:2]
            assert haversine_m(p.lat_deg, p.lon_deg, lat, lon) == pytest.approx(
                level * p.sigma_m, rel=0.01
            )
        if p.seen_at is not None:
            when = points[p.name].times.timestamp.dt
            assert when.timestamp() == pytest.approx(p.seen_at, abs=1e-3)


def _placemarks(obj: Any) -> Any:
    for f in getattr(obj, "features", []) or []:
        if isinstance(f, Placemark):
            yield f
        else:
            yield from _placemarks(f)


def check_geojson(data: bytes, persons: list[MapPerson]) -> dict[str, Any]:
    doc = geojson.loads(data.decode())
    assert doc.is_valid, doc.errors()
    raw: dict[str, Any] = json.loads(data)
    points = {f["properties"]["name"]: f for f in raw["features"]
              if f["properties"]["kind"] == "person"}  # fmt: skip
    assert set(points) == {p.name for p in persons}
    for p in persons:
        lon, lat = points[p.name]["geometry"]["coordinates"]  # RFC 7946: lon, lat
        assert (lat, lon) == pytest.approx((p.lat_deg, p.lon_deg), abs=1e-7)
        props = points[p.name]["properties"]
        assert props["sigma_m"] == pytest.approx(p.sigma_m, abs=0.01)
        assert props["confidence"] == pytest.approx(p.confidence, abs=1e-4)
        assert props["track"] == p.track_id
    for f in raw["features"]:
        shape = shapely.geometry.shape(f["geometry"])
        assert shape.is_valid
        if f["properties"]["kind"] == "uncertainty":
            assert shape.exterior.is_ccw
    return raw


def test_the_three_formats_carry_every_person_and_the_path() -> None:
    check_gpx(to_gpx(EXPORT), PERSONS, len(PATH))
    check_kml(to_kml(EXPORT), PERSONS)
    raw = check_geojson(to_geojson(EXPORT), PERSONS)
    (path,) = [f for f in raw["features"] if f["properties"]["kind"] == "path"]
    assert path["geometry"]["coordinates"][0] == [PATH[0].lon_deg, PATH[0].lat_deg]
    assert len(path["properties"]["times"]) == len(PATH)


def test_a_long_flight_is_decimated_to_the_bound() -> None:
    long_path = [PathPoint(10 + i * 1e-6, 20.0, math.nan, T0 + i) for i in range(30_000)]
    export = MapExport("long", PERSONS[:1], long_path)
    check_gpx(to_gpx(export), PERSONS[:1], MAX_PATH_POINTS)
    kept = decimate(long_path)
    assert len(kept) == MAX_PATH_POINTS
    assert (kept[0], kept[-1]) == (long_path[0], long_path[-1])
    assert [p.at for p in kept] == sorted({p.at or 0.0 for p in kept})  # in order, no repeats


def test_a_hover_repeats_no_position() -> None:
    hover = [PathPoint(47.0, 8.0, 10.0, T0 + i) for i in range(10)] + PATH[:1]
    export = MapExport("hover", PERSONS[:1], hover)
    check_gpx(to_gpx(export), PERSONS[:1], 2)
    raw = check_geojson(to_geojson(export), PERSONS[:1])  # shapely: a valid, non-degenerate line
    assert [f for f in raw["features"] if f["properties"]["kind"] == "path"]
    still = MapExport("still", PERSONS[:1], hover[:-1])
    assert not [f for f in check_geojson(to_geojson(still), PERSONS[:1])["features"]
                if f["properties"]["kind"] == "path"]  # fmt: skip
    check_kml(to_kml(still), PERSONS[:1])


def test_no_persons_no_path_is_still_a_valid_file() -> None:
    empty = MapExport("empty", [], [])
    assert gpxpy.parse(to_gpx(empty).decode()).waypoints == []
    assert list(_placemarks(kml.KML.parse(io.BytesIO(to_kml(empty)), validate=True))) == []
    assert geojson.loads(to_geojson(empty).decode()).is_valid


@settings(max_examples=200, deadline=None)
@given(
    lat=st.floats(-85, 85),
    lon=st.floats(-179, 179),
    radius=st.floats(0.05, 5000),
)
def test_the_circle_is_closed_ccw_and_at_the_radius(lat: float, lon: float, radius: float) -> None:
    ring = circle_ring(lat, lon, radius)
    assert len(ring) == CIRCLE_VERTICES + 1
    assert ring[0] == ring[-1]
    for x, y in ring:
        assert haversine_m(lat, lon, y, x) == pytest.approx(radius, rel=0.01)
    # counter-clockwise (RFC 7946 §3.1.6): a positive shoelace area in a local east-north frame
    # (metres, so a ring of centimetres near a pole is not lost in degrees)
    k = math.cos(math.radians(lat))
    xy = [((x - lon) * k, y - lat) for x, y in ring]
    area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in itertools.pairwise(xy))
    assert area > 0
    assert shapely.geometry.Polygon(xy).exterior.is_ccw


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The replay tests' rendered orbit around one standing person (8 frames) and its SRT."""
    root = tmp_path_factory.mktemp("clip")
    c = write_video(SceneRenderer(scene_from_dict(SCENE)), root / "clip.avi", 2.0, 3.6, fps=5.0)
    return {"video": c.video, "srt": write_dji_srt(c.poses, root / "clip.SRT", c.fps)}


def test_replay_writes_the_three_map_files(
    clip: dict[str, Path], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    code, summary, _ = run_replay(
        capsys, "--video", str(clip["video"]), "--srt", str(clip["srt"]), "--out", str(out),
        "--no-annotate",
    )  # fmt: skip
    assert code == 0
    assert sorted(Path(p).name for p in summary["map_files"]) == [
        "persons.geojson", "persons.gpx", "persons.kml"]  # fmt: skip
    (track,) = summary["tracks"]
    with (out / "tracks.csv").open() as fh:
        (row,) = [r for r in csv.DictReader(fh) if r["confirmed"] == "1"]
    person = MapPerson(track["track"], track["lat"], track["lon"], track["sigma_m"],
                       float(row["median_score"]))  # fmt: skip
    check_gpx((out / "persons.gpx").read_bytes(), [person], summary["frames_with_pose"])
    check_kml((out / "persons.kml").read_bytes(), [person])
    check_geojson((out / "persons.geojson").read_bytes(), [person])
