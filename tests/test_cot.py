"""Cursor-on-Target events and the `[tak]` config: what a TAK client reads off sard's markers,
the CE90 of a fix, the sender's bounded hold (newest per marker), and the config's bounds."""

from __future__ import annotations

import math
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
from cot_support import DRONE, NOW
from cot_support import person as _person
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from tls_support import make_pki

from sard.alerts.payload import DronePose
from sard.config import parse_config
from sard.config.tak import TakConfig
from sard.health import Metrics
from sard.integrations.cot import (
    CE90_PER_SIGMA,
    ce90_m,
    drone_event,
    person_event,
    person_uid,
)
from sard.integrations.tak import CotSender
from sard.service.preflight import preflight
from sitl.tak import CotEvent


def _t(iso: str) -> float:
    return datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp()


def test_person_event_carries_the_fix_its_ce90_and_the_alerts_facts() -> None:
    event = CotEvent.parse(person_event(_person(), callsign="sard-1", run="r1", now=NOW))
    assert (event.uid, event.type, event.how) == ("sard-1.person.r1.3", "b-m-p-s-m", "m-g")
    assert (event.lat, event.lon) == (47.39771, 8.54561)  # 7 decimals, not pytak's 4
    assert event.ce == pytest.approx(round(CE90_PER_SIGMA * 4.0, 1))
    assert event.hae == event.le == 9999999.0  # a horizontal fix: TAK puts it on its terrain
    assert _t(event.start) == pytest.approx(NOW - 0.4, abs=1e-3)  # the frame's capture time
    assert _t(event.stale) - _t(event.time) == pytest.approx(600.0)
    assert event.callsign == "sard-1 person 3"
    remarks = event.remarks or ""
    for fact in ("confidence 87%", "sigma_m 4.0", "drone sard-1", "model yolo sha256:0123456789ab",
                 "terrain flat-home", "track 3"):  # fmt: skip
        assert fact in remarks, remarks


def test_a_track_keeps_its_uid_across_updates_and_runs_do_not_collide() -> None:
    first = CotEvent.parse(person_event(_person(), callsign="s", run="a", now=NOW))
    moved = CotEvent.parse(person_event(_person(lat=47.3978), callsign="s", run="a", now=NOW + 1))
    assert first.uid == moved.uid and first.lat != moved.lat  # the marker moves
    assert person_uid("s", "b", 3) != first.uid  # a restarted daemon's track 3 is a new marker


def test_drone_event_has_its_callsign_heading_and_a_short_stale() -> None:
    event = CotEvent.parse(drone_event(DRONE, callsign="sard-1", interval_s=2.0, now=NOW))
    assert (event.uid, event.type, event.callsign) == ("sard-1.uav", "a-f-A-M-F-Q", "sard-1")
    assert (event.lat, event.lon, event.course) == (47.3977, 8.5456, 92.5)
    assert _t(event.stale) - _t(event.time) == pytest.approx(10.0)
    assert "15 m above take-off" in (event.remarks or "")


def test_an_unknown_sigma_is_an_unknown_ce_and_a_bad_position_is_refused() -> None:
    event = CotEvent.parse(person_event(_person(sigma_m=math.inf), callsign="s", run="r"))
    assert event.ce == 9999999.0
    with pytest.raises(ValueError, match="WGS-84"):
        person_event(_person(lat=math.nan), callsign="s", run="r")
    with pytest.raises(ValueError, match="WGS-84"):
        drone_event(DronePose(math.nan, 0.0), callsign="s")


@settings(max_examples=40, deadline=None)
@given(
    sigma=st.floats(0.5, 50.0),
    ratio=st.floats(0.0, 1.0),
    angle=st.floats(0.0, math.pi),
)
def test_ce90_holds_at_least_90_percent_of_any_error_ellipse(
    sigma: float, ratio: float, angle: float
) -> None:
    """``sigma_m`` is the major axis's 1-σ: the circle holds ≥ 90 % whatever the minor axis."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    cov = rot @ np.diag([sigma**2, (ratio * sigma) ** 2]) @ rot.T
    samples = np.random.default_rng(7).multivariate_normal([0, 0], cov, size=40_000)
    inside = float(np.mean(np.hypot(samples[:, 0], samples[:, 1]) <= ce90_m(sigma)))
    assert inside >= 0.90 - 0.005  # Monte Carlo: ±0.0015 at 1σ for 40 000 samples


def _sender(queue_size: int = 3, interval_s: float = 0.0) -> tuple[CotSender, Metrics, list[float]]:
    metrics, now = Metrics(), [100.0]
    cfg = TakConfig(enabled=True, url="tcp://127.0.0.1:9", queue_size=queue_size,
                    person_interval_s=interval_s)  # fmt: skip
    return CotSender(cfg, metrics, drone=lambda: None, clock=lambda: now[0]), metrics, now


def test_the_hold_keeps_the_newest_per_marker_and_drops_the_oldest_marker_counted() -> None:
    sender, metrics, _ = _sender(queue_size=3)
    for track in (1, 2, 1, 1):  # updates of track 1 replace each other: no loss
        sender.offer_person(_person(track))
    assert len(sender._pending) == 2 and metrics.value("sard_cot_dropped_total") == 0
    for track in (3, 4, 5):
        sender.offer_person(_person(track))
    assert [uid.rsplit(".", 1)[1] for uid in sender._pending] == ["3", "4", "5"]
    assert metrics.value("sard_cot_dropped_total") == 2


def test_a_person_is_sent_at_most_once_per_interval() -> None:
    sender, _, now = _sender(queue_size=10, interval_s=1.0)
    sender.offer_person(_person(1))
    sender._pending.clear()
    now[0] += 0.5
    sender.offer_person(_person(1))
    assert not sender._pending
    now[0] += 0.6
    sender.offer_person(_person(1))
    assert len(sender._pending) == 1


def test_health_before_and_after_a_failure() -> None:
    sender, _, _ = _sender()
    assert sender.checks()[0].level == "ok"
    sender._down("cannot connect: [Errno 111] Connection refused")
    check = sender.checks()[0]
    assert check.level == "degraded" and "Connection refused" in check.reason


@pytest.mark.parametrize(
    ("tak", "error"),
    [
        ({"url": "http://tak:8080"}, "scheme must be one of"),
        ({"url": "tcp://tak"}, "HOST:PORT"),
        ({"url": "tcp://tak:8087/path"}, "only SCHEME://HOST:PORT"),
        ({"url": "tls://tak:8089"}, "tls_client_cert"),
        ({"multicast_interface": "eth0"}, "IPv4"),
        ({"person_type": "person"}, "pattern"),
        ({"queue_size": 0}, "greater than or equal"),
        ({"drone_interval_s": 0.01}, "greater than or equal"),
        ({"stale_s": 1e9}, "less than or equal"),
        ({"callsign": "a b"}, "pattern"),
        ({"extra": 1}, "Extra inputs"),
    ],
)
def test_bad_tak_config_is_refused(tak: dict[str, object], error: str) -> None:
    with pytest.raises(ValidationError, match=error):
        TakConfig.model_validate(tak)


def test_tak_is_off_by_default_and_the_default_is_the_sa_group() -> None:
    cfg = parse_config({}).tak
    assert not cfg.enabled
    assert cfg.url == "udp+wo://239.2.3.1:6969" and cfg.multicast and cfg.multicast_ttl == 1
    tls = TakConfig(url="tls://tak:8089", tls_client_cert="c.pem", tls_client_key="k.pem")
    assert tls.scheme == "tls" and not tls.multicast


def test_preflight_names_tak_files_that_do_not_load_and_a_foreign_interface(
    tmp_path: Path,
) -> None:
    pki = make_pki(tmp_path)
    good = {"enabled": True, "url": "tls://127.0.0.1:8089", "tls_client_cert": str(pki.client_cert),
            "tls_client_key": str(pki.client_key), "tls_ca_file": str(pki.ca)}  # fmt: skip
    assert not [e for e in _preflight_tak(good) if e.startswith("tak.")]
    bad = good | {"tls_client_key": str(pki.server_key), "tls_ca_file": str(tmp_path / "no.pem"),
                  "multicast_interface": "192.0.2.1"}  # fmt: skip
    errors = [e for e in _preflight_tak(bad) if e.startswith("tak.")]
    assert [e.split(":")[0] for e in errors] == [
        "tak.tls_client_cert", "tak.tls_ca_file", "tak.multicast_interface"]  # fmt: skip


def _preflight_tak(tak: dict[str, object]) -> list[str]:
    return preflight(parse_config({"tak": tak})).errors
