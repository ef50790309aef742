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
    initial_bearing_deg,
)
from sard.alerts.session import Session, SessionTracker, new_id
from sard.alerts.state import resolve_state_dir
from sard.detect.detector import model_label
from sard.earth import distance_m
from sard.geo.engine import box_anchor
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
    "model": "yolox_nano_coco_dyn sha256:5d9e2fc4a0b1",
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
        "model": "m sha256:0123456789ab",
        "gsd_m": 0.05,
    }
    return pl.Sighting(**{**fields, **kw})


IDS = PAYLOAD_ARGS["alert_id"], PAYLOAD_ARGS["session_id"]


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


def test_a_person_without_a_fix_alerts_with_fix_null_the_reason_and_the_drone() -> None:
    """Confirmed but not located (no camera pose): ``fix`` null, ``no_fix_reason``, and the
    links go to the drone's position — where to look; the schema takes it."""
    ids = PAYLOAD_ARGS["alert_id"], PAYLOAD_ARGS["session_id"]
    why = "no pose: gimbal: no sample received"
    seen = sighting(fix=None, no_fix_reason=why, gsd_m=None)
    assert seen.where == (47.3840, 8.5600)
    payload, jpeg = pl.build_alert(*ids, seen, place=None, max_width=320, jpeg_quality=80)
    VALIDATOR.validate(payload)
    assert payload["fix"] is None and payload["no_fix_reason"] == why
    assert payload["drone"]["lat"] == 47.384 and payload["drone"]["rel_alt_m"] == 30.1
    assert payload["links"]["geo"] == "geo:47.3840000,8.5600000"
    assert jpeg is not None  # the frame still shows the person
    # and with the drone's position unknown too: no links, still a valid alert
    lost = sighting(fix=None, drone=pl.DronePose(math.nan, math.nan), no_fix_reason=why)
    assert lost.where is None
    payload, _ = pl.build_alert(*ids, lost, place=None, max_width=320, jpeg_quality=80)
    VALIDATOR.validate(payload)
    assert payload["links"] is None and payload["drone"]["lat"] is None
    # with a fix, no reason
    assert sample_payload()["no_fix_reason"] is None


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


@pytest.mark.parametrize("model", ["default", "/opt/sard/models/yolo11n.onnx", "m sha256:XYZ"])
def test_the_schema_wants_the_models_name_and_hash(model: str) -> None:
    """Issue 16 §5: the daemon sent ``"default"``, the demo a path."""
    assert not VALIDATOR.is_valid({**sample_payload(), "model": model})


def test_the_model_label_is_the_file_stem_and_the_sha256_prefix() -> None:
    digest = "7265e141ffdebd0b2e49aeb14af054510c546e54e7610c7fc4ff4f23221d8465"
    label = model_label(Path("/x/models/rgb/yolo11n-wise-rgb.onnx"), digest)
    assert label == "yolo11n-wise-rgb sha256:7265e141ffde"
    assert model_label(Path("my model v2.onnx"), digest) == "my_model_v2 sha256:7265e141ffde"
    VALIDATOR.validate({**sample_payload(), "model": label})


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
from sard.earth import distance_m
ranked = []
for lat, lon in [(69.65, 18.96), (78.22, 15.65), (64.1, -21.9), (60.0, 25.5), (-54.8, -68.3)]:
    lib = reverse_geocode.get((lat, lon))
    ranked.append([geo.nearest(lat, lon).distance_m,
                   distance_m((lib["latitude"], lib["longitude"]), (lat, lon))])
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
    d12 = distance_m((lat1, lon1), (lat2, lon2))
    assert d12 == pytest.approx(distance_m((lat2, lon2), (lat1, lon1)), abs=1e-6)
    assert 0 <= d12 <= math.pi * 6_371_008.8 + 1
    assert 0 <= initial_bearing_deg(lat1, lon1, lat2, lon2) < 360


def test_bearing_and_compass_cardinal_points() -> None:
    assert initial_bearing_deg(0, 0, 1, 0) == pytest.approx(0)
    assert initial_bearing_deg(0, 0, 0, 1) == pytest.approx(90)
    assert initial_bearing_deg(0, 0, -1, 0) == pytest.approx(180)
    assert distance_m((0, 0), (0, 1)) == pytest.approx(111_195, rel=1e-3)
    assert [compass(b) for b in (0, 44, 46, 180, 337.4, 337.6)] == ["N", "NE", "NE", "S", "NW", "N"]


# -- annotation -----------------------------------------------------------------------------


@given(st.floats(1e-3, 1e6))
def test_scale_bar_length_is_a_round_number_just_below_the_space(max_m: float) -> None:
    length = nice_length_m(max_m)
    assert max_m / 2.5 - 1e-9 <= length <= max_m * (1 + 1e-9)
    mantissa = length / 10 ** math.floor(math.log10(length) + 1e-12)
    assert round(mantissa, 6) in (1.0, 2.0, 5.0)


def _red(img: np.ndarray[Any, np.dtype[np.uint8]]) -> np.ndarray[Any, np.dtype[np.bool_]]:
    return (img[:, :, 2] > 200) & (img[:, :, 1] < 60) & (img[:, :, 0] < 60)


def _white(img: np.ndarray[Any, np.dtype[np.uint8]]) -> np.ndarray[Any, np.dtype[np.bool_]]:
    return np.asarray((img > 240).all(axis=2), dtype=np.bool_)


def test_annotate_draws_boxes_and_leaves_the_callers_frame() -> None:
    src = frame()
    boxes = [Box(100, 100, 140, 200, 0.91, 7), Box(400, 150, 430, 220, 0.55, 8)]
    img = annotate(
        src, boxes, target_track_id=7, fix_text="47.1, 8.5  1-sigma 2.0 m", sigma_m=2.0, gsd_m=0.05
    )
    assert img.shape == src.shape
    assert np.array_equal(src, frame())  # the caller's frame is untouched
    amber = (img[:, :, 2] > 200) & (img[:, :, 1] > 150) & (img[:, :, 0] < 60)
    assert amber[150:220, 398:402].any()  # the other person's box edge


def test_the_uncertainty_circle_is_centred_on_the_feet_the_fix_locates() -> None:
    """Issue 16 §5: the circle was drawn at the box centre; the fix is the box's bottom-centre
    (`box_anchor(..., "bottom")`). Read back from the pixels: the circle's left and right
    extremes give its centre's x, the row of its leftmost pixels its centre's y."""
    box = Box(300, 200, 340, 300, 0.8, 7)
    (u,), (v,), _ = box_anchor([[box.x1, box.y1, box.x2, box.y2]], "bottom")
    img = annotate(np.zeros((480, 640, 3), np.uint8), [box], target_track_id=7, fix_text="",
                   sigma_m=5.0, gsd_m=0.05)  # fmt: skip  # radius 100 px
    ys, xs = np.nonzero(_red(img))
    left = xs.min()
    centre = ((xs.min() + xs.max()) / 2, ys[xs == left].mean())
    assert centre == pytest.approx((u, v), abs=2.0)
    assert (xs.max() - xs.min()) / 2 == pytest.approx(100, abs=3)  # sigma / gsd


def _bar(img: np.ndarray[Any, np.dtype[np.uint8]]) -> tuple[int, int, int]:
    """(row, first column, length) of the longest horizontal run of white pixels."""
    best = (0, 0, 0)
    for row, line in enumerate(_white(img)):
        padded = np.concatenate([[False], line, [False]]).astype(np.int8)
        starts, ends = np.nonzero(np.diff(padded) == 1)[0], np.nonzero(np.diff(padded) == -1)[0]
        for x0, x1 in zip(starts, ends, strict=True):
            if x1 - x0 > best[2]:
                best = (row, int(x0), int(x1 - x0))
    return best


@pytest.mark.parametrize("feet", [(450, 200), (150, 350), (600, 470)])
def test_the_scale_bar_is_drawn_at_the_person_whose_scale_it_is(feet: tuple[int, int]) -> None:
    """The GSD holds at the person, so the bar is there (it was in the bottom-left corner,
    where an oblique frame's scale is another): a 1/2/5 × 10^k m run of white pixels just
    under the feet (above the box when the feet are at the frame's bottom edge)."""
    x, y = feet
    box = Box(x - 15, y - 80, x + 15, y, 0.8, 7)
    gsd = 0.05
    img = annotate(np.zeros((480, 640, 3), np.uint8), [box], target_track_id=7, fix_text="",
                   sigma_m=1.0, gsd_m=gsd)  # fmt: skip
    row, x0, length = _bar(img)
    assert length > 20
    assert x0 + length / 2 == pytest.approx(min(x, 640 - length / 2 - 4), abs=3)
    if y + 30 < 480:
        assert y < row < y + 30
    else:
        assert y - 80 - 40 < row < y - 80
    metres = length * gsd  # the bar's ends are line caps and ticks: a few pixels over
    assert any(0 <= metres - m <= 5 * gsd for m in (1, 2, 5, 10, 20)), metres
    no_scale = annotate(np.zeros((480, 640, 3), np.uint8), [box], target_track_id=7,
                        fix_text="", sigma_m=1.0, gsd_m=None)  # fmt: skip
    assert _bar(no_scale)[2] < 20


def test_the_target_label_shows_the_payloads_confidence_not_the_box_score() -> None:
    """The label read 0.61 (this frame's box) while the payload said 0.83 (the track's)."""

    def drawn(score: float, confidence: float) -> np.ndarray[Any, np.dtype[np.uint8]]:
        return annotate(frame(), [Box(100, 100, 140, 200, score, 7)], target_track_id=7,
                        fix_text="x", sigma_m=1.0, gsd_m=0.05, confidence=confidence)  # fmt: skip

    assert np.array_equal(drawn(0.61, 0.83), drawn(0.83, 0.83))
    assert not np.array_equal(drawn(0.61, 0.83), drawn(0.61, 0.61))
    payload, _ = pl.build_alert(*IDS, sighting(), place=None, max_width=640, jpeg_quality=95)
    assert payload["confidence"] == 0.87  # what the label of build_alert's JPEG shows


@pytest.mark.parametrize(("up_deg", "north"), [(0, (0, -1)), (90, (-1, 0)), (180, (0, 1)),
                                               (270, (1, 0)), (45, (-0.707, -0.707))])  # fmt: skip
def test_the_north_arrow_points_north(up_deg: float, north: tuple[float, float]) -> None:
    """Image-up on the ground bears ``up_deg``: north is that angle anticlockwise from up. Read
    from the needle: its red (north) half lies that way from its white half."""
    grey = np.full((480, 640, 3), 90, np.uint8)
    img = annotate(grey, [], target_track_id=None, fix_text="", sigma_m=1.0, gsd_m=None,
                   image_up_deg=up_deg)  # fmt: skip
    corner = img[:120, 480:]
    drawn = (corner != 90).any(axis=2).astype(np.uint8)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(drawn)
    needle = labels == 1 + np.argmax(stats[1:, cv2.CC_STAT_AREA])  # the disc, not the "N"
    red_y, red_x = np.nonzero(_red(corner) & needle)  # not the red "N" beside the disc
    white_y, white_x = np.nonzero(_white(corner) & needle)
    direction = np.array([red_x.mean() - white_x.mean(), red_y.mean() - white_y.mean()])
    direction /= np.linalg.norm(direction)
    assert direction == pytest.approx(north, abs=0.1)
    none = annotate(grey, [], target_track_id=None, fix_text="", sigma_m=1.0, gsd_m=None)
    assert not _white(none[:120, 480:]).any()


def test_the_jpeg_carries_the_utc_time_and_the_altitude() -> None:
    """A second line under the fix: two alerts a minute apart, or 30 m apart in height, differ
    there and only there."""
    assert pl.image_info(1_765_000_000.25, pl.DronePose(1, 1, 512.3, 30.1)) == (
        "2025-12-06 05:46:40 UTC  alt 30 m above take-off, 512 m AMSL"
    )
    assert pl.image_info(1_765_000_000.25, pl.DronePose(1, 1)) == "2025-12-06 05:46:40 UTC"

    def jpeg_of(**kw: Any) -> np.ndarray[Any, np.dtype[np.uint8]]:
        _, jpeg = pl.build_alert(*IDS, sighting(**kw), place=None, max_width=640,
                                 jpeg_quality=100)  # fmt: skip
        assert jpeg is not None
        return np.asarray(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR), np.uint8)

    base = jpeg_of()
    for other in (
        jpeg_of(detected_at=PAYLOAD_ARGS["detected_at"] + 60),
        jpeg_of(drone=pl.DronePose(47.3840, 8.5600, 542.3, 60.1, -10.0)),
    ):
        rows = np.nonzero((np.abs(base.astype(int) - other).max(axis=2) > 40).any(axis=1))[0]
        assert rows.size and rows.min() > 30 and rows.max() < 70, rows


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
