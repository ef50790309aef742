"""Alert payload, schema, offline geocoding, annotation, state dir and session tracking."""

from __future__ import annotations

import base64
import json
import math
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
import pytest
import reverse_geocode
from hypothesis import given
from hypothesis import strategies as st
from structlog.testing import capture_logs

from sard.alerts import payload as pl
from sard.alerts.annotate import Box, annotate, encode_jpeg, nice_length_m
from sard.alerts.geocode import (
    OfflineGeocoder,
    Place,
    bundled_data_dir,
    compass,
    haversine_m,
    initial_bearing_deg,
)
from sard.alerts.session import Session, SessionTracker, new_id
from sard.alerts.state import resolve_state_dir
from sitl.receiver import parse_body

SCHEMA: dict[str, Any] = json.loads(pl.SCHEMA_PATH.read_text(encoding="utf-8"))
VALIDATOR = jsonschema.Draft202012Validator(
    SCHEMA, format_checker=jsonschema.Draft202012Validator.FORMAT_CHECKER
)

ZURICH_PLACE = Place("Zürich", "Zurich", "Switzerland", "CH", 47.37, 8.54, 2300.0, 45.0)


PAYLOAD_ARGS: dict[str, Any] = {
    "alert_id": new_id("alert", 1_765_000_000.0),
    "session_id": new_id("ses", 1_765_000_000.0),
    "track_id": 7,
    "fix": pl.Fix(47.3841, 8.5602, 3.25),
    "confidence": 0.8734,
    "detected_at": 1_765_000_000.25,
    "drone": pl.DronePose(47.3840, 8.5600, 512.3, 30.1, -10.0),
    "persons_in_view": 2,
    "model": "yolox_nano_coco_dyn",
    "place": ZURICH_PLACE,
}


def sample_payload(place: Place | None = ZURICH_PLACE) -> dict[str, Any]:
    return pl.build_payload(**{**PAYLOAD_ARGS, "place": place})


def frame(h: int = 480, w: int = 640) -> np.ndarray[Any, np.dtype[np.uint8]]:
    img = np.full((h, w, 3), 90, np.uint8)
    img[::16, :, 1] = 140
    return img


# -- payload and schema ---------------------------------------------------------------------


def test_schema_is_valid_and_accepts_the_payload() -> None:
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    doc = sample_payload()
    VALIDATOR.validate(doc)
    assert doc["timestamp"] == "2025-12-06T05:46:40.250Z"
    assert doc["drone"]["heading_deg"] == 350.0  # normalised to [0, 360)
    assert doc["nearest_place"]["description"] == "2.3 km NE of Zürich, Zurich, Switzerland"
    assert doc["fix"]["terrain"] is None  # not known: no terrain source given


@pytest.mark.parametrize("terrain", ["dem", "flat-home", "flat-configured", "mixed"])
def test_the_fix_says_what_terrain_it_stood_on(terrain: str) -> None:
    doc = pl.build_payload(**{**PAYLOAD_ARGS, "fix": pl.Fix(47.3841, 8.5602, 3.25, terrain)})
    VALIDATOR.validate(doc)
    assert doc["fix"]["terrain"] == terrain
    with pytest.raises(jsonschema.ValidationError):
        VALIDATOR.validate({**doc, "fix": {**doc["fix"], "terrain": "guessed"}})


@pytest.mark.parametrize("mode", ["base64", "multipart", "none"])
def test_every_body_mode_carries_a_schema_valid_alert(mode: pl.ImageMode) -> None:
    jpeg = encode_jpeg(frame())
    body, content_type = pl.encode_body(sample_payload(), jpeg, mode)
    doc, image = parse_body(body, content_type)
    VALIDATOR.validate(doc)
    if mode == "none":
        assert image is None and doc["image"] is None
        assert content_type == "application/json"
    else:
        assert image == jpeg
        assert doc["image"]["bytes"] == len(jpeg)
    if mode == "multipart":
        assert content_type.startswith("multipart/form-data; boundary=")


def sighting(**kw: Any) -> pl.Sighting:
    fields: dict[str, Any] = {
        "track_id": 7,
        "fix": PAYLOAD_ARGS["fix"],
        "confidence": 0.87,
        "detected_at": PAYLOAD_ARGS["detected_at"],
        "drone": PAYLOAD_ARGS["drone"],
        "detections": [Box(100, 100, 140, 200, 0.87, 7), Box(400, 150, 430, 220, 0.5, 8)],
        "frame": frame(),
        "model": "m",
        "gsd_m": 0.05,
    }
    return pl.Sighting(**{**fields, **kw})


def test_build_alert_makes_the_payload_and_the_annotated_jpeg() -> None:
    ids = PAYLOAD_ARGS["alert_id"], PAYLOAD_ARGS["session_id"]
    payload, jpeg = pl.build_alert(
        *ids, sighting(), place=ZURICH_PLACE, max_width=320, jpeg_quality=80
    )
    VALIDATOR.validate(payload)
    assert payload["persons_in_view"] == 2 and payload["track_id"] == 7
    assert payload["nearest_place"]["name"] == "Zürich"
    assert jpeg is not None
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (240, 320, 3)  # shrunk to max_width


def test_build_alert_without_a_usable_frame_still_makes_the_alert() -> None:
    ids = PAYLOAD_ARGS["alert_id"], PAYLOAD_ARGS["session_id"]
    args: dict[str, Any] = {"place": None, "max_width": 320, "jpeg_quality": 80}
    payload, jpeg = pl.build_alert(*ids, sighting(frame=None), **args)
    assert jpeg is None
    VALIDATOR.validate(payload)
    with capture_logs() as logs:
        broken, jpeg = pl.build_alert(*ids, sighting(frame=np.zeros((4, 4, 4), np.uint8)), **args)
    assert jpeg is None and broken == payload
    assert [e["event"] for e in logs] == ["alert_image_failed"]


def test_operator_copy_is_schema_valid_and_names_the_jpeg() -> None:
    doc = json.loads(pl.operator_copy(sample_payload(place=None), b"\xff\xd8jpeg"))
    VALIDATOR.validate(doc)
    assert doc["image"]["file"] == f"{doc['alert_id']}.jpg"
    assert doc["nearest_place"] is None


def test_schema_rejects_a_broken_payload() -> None:
    doc = sample_payload()
    doc["fix"]["lat"] = 123.0
    with pytest.raises(jsonschema.ValidationError):
        VALIDATOR.validate(doc)
    doc = sample_payload()
    doc["extra"] = 1
    with pytest.raises(jsonschema.ValidationError):
        VALIDATOR.validate(doc)


def test_angles_stay_below_360_after_rounding() -> None:
    assert (
        pl.build_payload(**{**PAYLOAD_ARGS, "drone": pl.DronePose(0, 0, heading_deg=359.97)})[
            "drone"
        ]["heading_deg"]
        == 0.0
    )
    assert (
        pl.build_payload(**{**PAYLOAD_ARGS, "drone": pl.DronePose(0, 0, heading_deg=-1e-20)})[
            "drone"
        ]["heading_deg"]
        == 0.0
    )


def test_unknown_values_become_null_and_stay_schema_valid() -> None:
    doc = pl.build_payload(
        **{
            **PAYLOAD_ARGS,
            "fix": pl.Fix(47.0, 8.0, math.inf),
            "confidence": math.nan,
            "drone": pl.DronePose(math.nan, math.nan),
        }
    )
    VALIDATOR.validate(doc)
    assert doc["fix"]["sigma_m"] is None and doc["confidence"] is None
    assert doc["drone"] == {
        "lat": None, "lon": None, "alt_m": None, "rel_alt_m": None, "heading_deg": None
    }  # fmt: skip
    assert doc["links"]["geo"] == "geo:47.0000000,8.0000000"
    pl.encode_body(doc, None, "none")  # strict JSON: no NaN


@pytest.mark.parametrize(("lat", "lon"), [(math.nan, 8.0), (91.0, 8.0), (47.0, -181.0)])
def test_a_fix_must_be_a_position(lat: float, lon: float) -> None:
    with pytest.raises(ValueError, match="WGS-84"):
        pl.build_payload(**{**PAYLOAD_ARGS, "fix": pl.Fix(lat, lon, 1.0)})


def test_nan_never_reaches_the_wire() -> None:
    doc = sample_payload()
    doc["confidence"] = math.nan
    with pytest.raises(ValueError, match="JSON compliant"):
        pl.encode_body(doc, None, "none")


def test_navigation_links() -> None:
    links = pl.nav_links(-33.8567844, 151.213108, 4.0)
    assert links["geo"] == "geo:-33.8567844,151.2131080;u=4.0"
    assert links["osm"] == (
        "https://www.openstreetmap.org/?mlat=-33.8567844&mlon=151.2131080"
        "#map=19/-33.8567844/151.2131080"
    )
    assert links["google_maps"] == (
        "https://www.google.com/maps/search/?api=1&query=-33.8567844,151.2131080"
    )
    assert pl.nav_links(1.0, 2.0)["geo"] == "geo:1.0000000,2.0000000"


# -- geocoding ------------------------------------------------------------------------------


@pytest.fixture
def no_network(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Any socket connect or urllib fetch during the test fails loudly and is recorded."""
    calls: list[str] = []

    def refuse(*args: object, **kwargs: object) -> None:
        calls.append(repr(args))
        raise AssertionError("network access during offline geocoding")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)
    monkeypatch.setattr(reverse_geocode, "urlopen", refuse)
    return calls


# Run in a child process: (1) an audit hook there proves that no socket is opened and no URL is
# fetched, from import to lookup; (2) the ~150 MB GeoNames index stays out of the test process
# (it would slow every later test's gc.collect()).
GEOCODE_CHILD = r"""
import json, sys

def hook(event, args):
    if event.startswith(("socket.", "urllib.")) and event != "socket.__new__":
        raise SystemExit(f"network: {event} {args!r}")
    if event == "socket.__new__":
        raise SystemExit("network: a socket was created")

sys.addaudithook(hook)
from sard.alerts.geocode import OfflineGeocoder
geo = OfflineGeocoder()
out = []
for lat, lon in [(47.3769, 8.5417), (-33.8568, 151.2153)]:
    p = geo.nearest(lat, lon)
    out.append(None if p is None else [p.country_code, p.name, p.distance_m, p.description])
import reverse_geocode
from sard.alerts.geocode import haversine_m
ranked = []
for lat, lon in [(69.65, 18.96), (78.22, 15.65), (64.1, -21.9), (60.0, 25.5), (-54.8, -68.3)]:
    lib = reverse_geocode.get((lat, lon))
    ranked.append([geo.nearest(lat, lon).distance_m,
                   haversine_m(lib["latitude"], lib["longitude"], lat, lon)])
print(json.dumps({"places": out, "ranked": ranked}))
"""


def test_geocoder_is_offline_and_finds_the_nearest_place() -> None:
    done = subprocess.run(
        [sys.executable, "-c", GEOCODE_CHILD],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr + done.stdout
    result = json.loads(done.stdout)
    zurich, sydney = result["places"]
    # re-ranked by great-circle distance: never farther than the library's own pick
    assert all(ours <= lib + 1e-6 for ours, lib in result["ranked"])
    assert zurich[0] == "CH" and zurich[2] < 5000
    assert sydney[0] == "AU" and sydney[2] < 10000
    assert " of " in zurich[3] or zurich[3].startswith("in ")


def test_geocoder_child_would_catch_network_use() -> None:
    probe = GEOCODE_CHILD.replace(
        "from sard.alerts.geocode", "import socket; socket.socket()\nfrom sard.alerts.geocode"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode != 0 and "network" in done.stderr


def test_geocoder_without_data_reports_none_instead_of_downloading(
    tmp_path: Path, no_network: list[str]
) -> None:
    geo = OfflineGeocoder(data_dir=tmp_path)  # no geocode.gz here
    assert geo.nearest(47.0, 8.0) is None
    assert geo.load() is False
    assert no_network == []
    assert (bundled_data_dir() / "geocode.gz").is_file()


def test_geocoder_refuses_non_finite_coordinates() -> None:
    assert OfflineGeocoder().nearest(math.nan, 8.0) is None


@given(st.floats(-80, 80), st.floats(-179, 179), st.floats(-80, 80), st.floats(-179, 179))
def test_haversine_symmetric_and_bearing_in_range(
    lat1: float, lon1: float, lat2: float, lon2: float
) -> None:
    d12 = haversine_m(lat1, lon1, lat2, lon2)
    assert d12 == pytest.approx(haversine_m(lat2, lon2, lat1, lon1), abs=1e-6)
    assert 0 <= d12 <= math.pi * 6_371_008.8 + 1
    assert 0 <= initial_bearing_deg(lat1, lon1, lat2, lon2) < 360


def test_bearing_and_compass_cardinal_points() -> None:
    assert initial_bearing_deg(0, 0, 1, 0) == pytest.approx(0)
    assert initial_bearing_deg(0, 0, 0, 1) == pytest.approx(90)
    assert initial_bearing_deg(0, 0, -1, 0) == pytest.approx(180)
    assert haversine_m(0, 0, 0, 1) == pytest.approx(111_195, rel=1e-3)
    assert [compass(b) for b in (0, 44, 46, 180, 337.4, 337.6)] == ["N", "NE", "NE", "S", "NW", "N"]


# -- annotation -----------------------------------------------------------------------------


@given(st.floats(1e-3, 1e6))
def test_scale_bar_length_is_a_round_number_just_below_the_space(max_m: float) -> None:
    length = nice_length_m(max_m)
    assert max_m / 2.5 - 1e-9 <= length <= max_m * (1 + 1e-9)
    mantissa = length / 10 ** math.floor(math.log10(length) + 1e-12)
    assert round(mantissa, 6) in (1.0, 2.0, 5.0)


def test_annotate_draws_target_circle_boxes_and_scale_bar() -> None:
    src = frame()
    boxes = [Box(100, 100, 140, 200, 0.91, 7), Box(400, 150, 430, 220, 0.55, 8)]
    img = annotate(
        src, boxes, target_track_id=7, fix_text="47.1, 8.5  1-sigma 2.0 m", sigma_m=2.0, gsd_m=0.05
    )
    assert img.shape == src.shape
    assert np.array_equal(src, frame())  # the caller's frame is untouched
    red = (img[:, :, 2] > 200) & (img[:, :, 1] < 60) & (img[:, :, 0] < 60)
    # the 1-σ circle (radius 40 px) around the target's centre (120, 150)
    assert red[150, 80 - 3 : 80 + 3].any()
    amber = (img[:, :, 2] > 200) & (img[:, :, 1] > 150) & (img[:, :, 0] < 60)
    assert amber[150:220, 398:402].any()  # the other person's box edge
    white_bottom = (img[-30:, :, :] > 240).all(axis=2)
    assert white_bottom.sum() > 100  # the scale bar and its label
    no_scale = annotate(src, boxes, target_track_id=7, fix_text="x", sigma_m=2.0, gsd_m=None)
    assert (no_scale[-30:, :, :] > 240).all(axis=2).sum() < white_bottom.sum()


def test_annotate_shrinks_wide_frames_and_accepts_grey() -> None:
    img = annotate(
        np.zeros((1080, 3840), np.uint8),
        [Box(0, 0, 10, 10, 0.5, None)],
        target_track_id=None,
        fix_text="x",
        sigma_m=1.0,
        gsd_m=0.01,
        max_width=1280,
    )
    assert img.shape == (360, 1280, 3)
    decoded = cv2.imdecode(np.frombuffer(encode_jpeg(img, 80), np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None and decoded.shape == (360, 1280, 3)
    with pytest.raises(ValueError, match="frame must be"):
        annotate(
            np.zeros((4, 4, 4), np.uint8),
            [],
            target_track_id=None,
            fix_text="",
            sigma_m=1.0,
            gsd_m=None,
        )


def test_base64_image_is_the_jpeg() -> None:
    jpeg = encode_jpeg(frame())
    body, _ = pl.encode_body(sample_payload(), jpeg, "base64")
    assert base64.b64decode(json.loads(body)["image"]["data"]) == jpeg


# -- state directory ------------------------------------------------------------------------


def test_state_dir_resolution_order(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("STATE_DIRECTORY", f"{tmp_path}/a:{tmp_path}/b")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert resolve_state_dir(str(tmp_path / "cfg")) == tmp_path / "cfg"
    assert resolve_state_dir(None) == tmp_path / "a"
    monkeypatch.delenv("STATE_DIRECTORY")
    assert resolve_state_dir(None) == tmp_path / "xdg" / "sard"
    monkeypatch.setenv("XDG_DATA_HOME", "relative/ignored")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert resolve_state_dir(None) == tmp_path / "home" / ".local" / "share" / "sard"


# -- sessions -------------------------------------------------------------------------------


class Clock:
    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_session_from_arm_to_disarm() -> None:
    clock = Clock()
    tracker = SessionTracker(clock=clock)
    assert tracker.current is None
    assert tracker.disarmed() is None
    first = tracker.armed()
    assert tracker.armed() is first  # repeated ARMED heartbeats do not start new sessions
    clock.t += 60
    ended = tracker.disarmed()
    assert ended is not None and ended.id == first.id and ended.ended_at == 1060.0
    assert tracker.disarmed() is None
    second = tracker.armed()
    assert second.id != first.id and second.kind == "armed"


def test_session_without_arming_then_arming_starts_a_new_flight() -> None:
    tracker = SessionTracker(clock=Clock())
    unarmed = tracker.start_without_arming()
    assert unarmed.kind == "unarmed" and tracker.start_without_arming() is unarmed
    armed = tracker.armed()
    assert armed.id != unarmed.id and armed.kind == "armed"


def test_session_left_open_by_a_crash_is_resumed_only_when_recent() -> None:
    left = Session("ses_00000000001aaaaaaaaaaaa", "armed", 1000.0)
    clock = Clock(1000.0 + 600)
    assert SessionTracker(clock=clock, resume=left, resume_s=3600).armed().id == left.id
    clock.t = 1000.0 + 7200
    assert SessionTracker(clock=clock, resume=left, resume_s=3600).armed().id != left.id
    unarmed = Session("ses_00000000001bbbbbbbbbbbb", "unarmed", 1000.0)
    clock.t = 1010.0
    assert SessionTracker(clock=clock, resume=unarmed).armed().id != unarmed.id


def test_ids_are_time_ordered_and_unique() -> None:
    ids = [new_id("alert", 1_765_000_000.0 + i) for i in range(50)]
    assert ids == sorted(ids) and len(set(ids)) == 50
    assert all(VALIDATOR.is_valid({**sample_payload(), "alert_id": i}) for i in ids)
