"""The outbox and the sender against a real Standard Webhooks receiver on 127.0.0.1."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import math
import pickle
import re
import secrets
import sqlite3
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import replace
from email.utils import formatdate
from pathlib import Path
from typing import Any, cast

import cv2
import jsonschema
import numpy as np
import pytest
from blockbuster import BlockBuster
from outbox_support import read_outbox
from pydantic import SecretStr
from structlog.contextvars import merge_contextvars
from structlog.testing import capture_logs

from sard.alerts import payload as pl
from sard.alerts.annotate import Box
from sard.alerts.geocode import Place
from sard.alerts.outbox import AlertRow, OutboxStore
from sard.alerts.sender import Signer, backoff_s, classify, parse_retry_after, redact_url
from sard.alerts.service import UNDELIVERED_AFTER_ATTEMPTS, AlertService, Sighting, undelivered
from sard.alerts.session import Session, SessionTracker, new_id
from sard.alerts.state import alerts_dir, outbox_path
from sard.config import parse_config
from sard.config.alerts import AlertsConfig
from sard.errors import ConfigError
from sard.health import HealthReport, Metrics
from sard.service.wiring import SessionAlerts
from sard.telemetry.hub import TelemetryHub
from sitl.autopilot import wait_for
from sitl.receiver import Receiver

SCHEMA = json.loads(pl.SCHEMA_PATH.read_text(encoding="utf-8"))
FRAME = np.full((360, 640, 3), 80, np.uint8)


def make_secret() -> str:
    return "whsec_" + base64.b64encode(secrets.token_bytes(32)).decode()


class NoPlace:
    """A geocoder for tests that are not about geocoding (the real one is tested elsewhere)."""

    def nearest(self, lat: float, lon: float) -> Place | None:
        return None


class FakeTime:
    """Monotonic clock and sleep in one: sleeping advances the clock at once."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    async def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds
        await asyncio.sleep(0)


@pytest.fixture
def secret() -> str:
    return make_secret()


@pytest.fixture
async def rx(secret: str) -> AsyncIterator[Receiver]:
    async with Receiver(secret) as receiver:
        yield receiver


def config(url: str | None, **kw: Any) -> AlertsConfig:
    fields: dict[str, Any] = {"retry_initial_s": 0.01, "retry_max_s": 0.05, "timeout_s": 5.0}
    fields.update(kw)
    return AlertsConfig(webhook_url=url, **fields)


def service(cfg: AlertsConfig, state: Path, secret: str, **kw: Any) -> AlertService:
    kw.setdefault("geocoder", NoPlace())
    return AlertService(cfg, state, secret=SecretStr(secret), **kw)


def sighting(track: int = 1) -> Sighting:
    return Sighting(
        track_id=track,
        fix=pl.Fix(46.5197, 6.6323, 2.5),
        confidence=0.9,
        detected_at=time.time(),
        drone=pl.DronePose(46.5196, 6.6320, 420.0, 30.0, 90.0),
        detections=[Box(100, 100, 140, 200, 0.9, track), Box(300, 120, 330, 190, 0.7, 99)],
        frame=FRAME,
        model="yolox_nano sha256:5d9e2fc4a0b1",
        gsd_m=0.02,
    )


async def raise_one(svc: AlertService, session: str, track: int = 1) -> str | None:
    return await svc.raise_alert(session, sighting(track))


@contextlib.asynccontextmanager
async def sending(svc: AlertService) -> AsyncIterator[asyncio.Task[None]]:
    task = asyncio.create_task(svc.run(), name="alert sender")
    try:
        yield task
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


def sender_waits(svc: AlertService, monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The queued count each time the sender goes back to waiting: it has looked at its queue
    and found nothing to send now. A check that nothing is sent needs this, not a sleep."""
    waits: list[int] = []
    wait = svc._sender._wait

    async def recording(delay: float | None) -> None:
        waits.append(svc.state().queued)
        await wait(delay)

    monkeypatch.setattr(svc._sender, "_wait", recording)
    return waits


def session_id() -> str:
    return new_id("ses", time.time())


# -- delivery ---------------------------------------------------------------------------------


async def test_signed_alert_is_delivered_once_with_its_image(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        alert_id = await raise_one(svc, session_id())
        assert alert_id is not None
        await rx.wait_for(1)
        await wait_for(lambda: svc.state().delivered == 1, 10, "delivered")
    [delivery] = rx.deliveries
    assert delivery.id == alert_id  # webhook-id = alert id
    assert all(a.signature_ok for a in rx.attempts)
    jsonschema.validate(delivery.payload, SCHEMA)
    assert delivery.payload["alert_id"] == alert_id
    assert delivery.payload["persons_in_view"] == 2
    assert delivery.image is not None
    img = cv2.imdecode(np.frombuffer(delivery.image, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == FRAME.shape
    state = svc.state()
    assert (state.queued, state.delivered, state.failed, state.degraded) == (0, 1, 0, None)
    # the operator's copies
    folder = alerts_dir(tmp_path)
    kept = json.loads((folder / f"{alert_id}.json").read_text(encoding="utf-8"))
    jsonschema.validate(kept, SCHEMA)
    assert (folder / f"{alert_id}.jpg").read_bytes() == delivery.image


async def test_multipart_body_is_signed_and_parsed(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    async with service(config(rx.url, image="multipart"), tmp_path, secret) as svc, sending(svc):
        alert_id = await raise_one(svc, session_id())
        await rx.wait_for(1)
    [delivery] = rx.deliveries
    assert delivery.id == alert_id
    assert delivery.content_type.startswith("multipart/form-data")
    assert delivery.image is not None and delivery.image[:2] == b"\xff\xd8"
    jsonschema.validate(delivery.payload, SCHEMA)


async def test_wrong_secret_is_rejected_by_the_receiver_and_kept_queued(
    rx: Receiver, tmp_path: Path
) -> None:
    async with service(config(rx.url), tmp_path, make_secret()) as svc, sending(svc):
        await raise_one(svc, session_id())
        await wait_for(lambda: len(rx.attempts) >= 3, 10, "three attempts")
        state = svc.state()
    assert {(a.status, a.signature_ok) for a in rx.attempts} == {(401, False)}
    assert rx.deliveries == []
    assert state.queued == 1 and state.rejecting is not None and "HTTP 401" in state.rejecting


async def test_503_for_a_while_then_exactly_one_delivery_per_alert(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    cfg = config(rx.url, policy="per_target")
    async with service(cfg, tmp_path, secret) as svc:
        session = session_id()
        ids = {await raise_one(svc, session, track) for track in (1, 2, 3)}
        rx.fail_for(503, 60)  # the receiver is down …
        async with sending(svc):
            await rx.wait_for(0, attempts=5)
            rx.clear_faults()  # … for five attempts (10-50 ms backoff), then up again
            await rx.wait_for(3, within_s=20)
            await wait_for(lambda: svc.state().delivered == 3, 10, "three delivered")
        state = svc.state()
    assert None not in ids and len(ids) == 3
    assert state.queued == 0  # nothing left to send: no later duplicate can arrive
    assert sorted(rx.delivered_ids()) == sorted(i for i in ids if i)
    retried = [a for a in rx.attempts if a.status == 503]
    assert len(retried) >= 5  # the outage was seen
    assert {a.id for a in retried} <= ids  # retries carry the same webhook-id


async def test_a_fixed_number_of_503s_then_one_delivery_each(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    rx.fail_next(503, times=7)
    cfg = config(rx.url, policy="per_target")
    async with service(cfg, tmp_path, secret) as svc:
        session = session_id()
        ids = [await raise_one(svc, session, track) for track in (1, 2)]
        async with sending(svc):
            await rx.wait_for(2, attempts=9, within_s=20)
    assert [a.status for a in rx.attempts].count(503) == 7
    assert sorted(rx.delivered_ids()) == sorted(i for i in ids if i)


async def test_backoff_grows_exponentially_with_jitter_and_caps(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    fake = FakeTime()
    rx.fail_next(503, times=5)
    cfg = config(rx.url, retry_initial_s=1.0, retry_max_s=4.0)
    svc = service(cfg, tmp_path, secret, monotonic=fake, sleep=fake.sleep, rand=lambda: 0.5)
    async with svc, sending(svc):
        await raise_one(svc, session_id())
        await rx.wait_for(1, attempts=6)
    # equal jitter at rand = 0.5: 3/4 of 1, 2, 4, 4, 4 s
    assert fake.sleeps[:5] == pytest.approx([0.75, 1.5, 3.0, 3.0, 3.0])
    assert len(rx.deliveries) == 1


def test_backoff_bounds() -> None:
    for n in range(1, 12):
        d = min(300.0, 1.0 * 2 ** (n - 1))
        assert d / 2 <= backoff_s(n, 1.0, 300.0, 0.0) <= backoff_s(n, 1.0, 300.0, 0.999) < d


async def test_retry_after_seconds_is_honoured(rx: Receiver, secret: str, tmp_path: Path) -> None:
    fake = FakeTime()
    rx.fail_next(429, retry_after="7")
    svc = service(config(rx.url), tmp_path, secret, monotonic=fake, sleep=fake.sleep)
    async with svc, sending(svc):
        await raise_one(svc, session_id())
        await rx.wait_for(1)
    assert [a.status for a in rx.attempts] == [429, 204]
    assert fake.sleeps == pytest.approx([7.0])  # Retry-After, not the 10-50 ms backoff


async def test_retry_after_http_date_is_honoured(rx: Receiver, secret: str, tmp_path: Path) -> None:
    fake = FakeTime()
    rx.fail_next(503, retry_after=formatdate(time.time() + 300, usegmt=True))
    svc = service(config(rx.url), tmp_path, secret, monotonic=fake, sleep=fake.sleep)
    async with svc, sending(svc):
        await raise_one(svc, session_id())
        await rx.wait_for(1)
    assert 270.0 <= fake.sleeps[0] <= 300.0  # 300 s from the date, less the time it took


def test_retry_after_parsing() -> None:
    now = 1_765_000_000.0
    assert parse_retry_after("120", now) == 120.0
    assert parse_retry_after(formatdate(now + 90, usegmt=True), now) == pytest.approx(90, abs=1)
    assert parse_retry_after(formatdate(now - 90, usegmt=True), now) == 0.0
    assert parse_retry_after("10000000", now) == 86400.0
    assert parse_retry_after("soon", now) is None
    assert parse_retry_after("", now) is None
    assert parse_retry_after(None, now) is None


@pytest.mark.parametrize(
    ("status", "kind"),
    [
        (200, "delivered"),
        (204, "delivered"),
        (301, "rejected"),
        (400, "rejected"),
        (401, "rejected"),
        (404, "rejected"),
        (408, "retry"),
        (410, "disabled"),
        (413, "rejected"),
        (422, "rejected"),
        (429, "retry"),
        (500, "retry"),
        (503, "retry"),
    ],
)
def test_status_classification(status: int, kind: str) -> None:
    assert classify(status, None).kind == kind


async def test_410_disables_the_endpoint_and_keeps_the_alerts(
    rx: Receiver, secret: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rx.fail_next(410)
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        waits = sender_waits(svc, monkeypatch)
        first = await raise_one(svc, session_id())
        await wait_for(lambda: svc.state().endpoint_disabled is not None, 10, "disabled")
        second = await raise_one(svc, session_id())
        await wait_for(lambda: waits[-1:] == [2] or len(rx.attempts) > 1, 10, "sender idle")
        assert [a.status for a in rx.attempts] == [410]  # nothing sent while disabled
    # still disabled after a restart
    async with service(config(rx.url), tmp_path, secret) as svc:
        waits = sender_waits(svc, monkeypatch)
        async with sending(svc):
            await wait_for(lambda: waits[-1:] == [2] or len(rx.attempts) > 1, 10, "idle")
            assert svc.state().endpoint_disabled is not None
            assert len(rx.attempts) == 1
            await svc.enable_endpoint()
            await rx.wait_for(2)
    assert first is not None and second is not None
    assert sorted(rx.delivered_ids()) == sorted([first, second])


async def test_other_4xx_keeps_the_alert_queued_and_retries_loudly(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    """A flight has one alert: a 422 is reported (error log, health) but never loses it."""
    rx.fail_next(422, times=3)
    with capture_logs(processors=[merge_contextvars]) as logs:  # the alert id is bound
        async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
            alert_id = await raise_one(svc, session_id())
            await wait_for(lambda: svc.state().rejecting is not None, 10, "rejecting")
            rejecting = svc.state().rejecting
            assert svc.state().queued == 1
            await rx.wait_for(1)
            await wait_for(lambda: svc.state().rejecting is None, 10, "rejecting cleared")
    assert [a.status for a in rx.attempts] == [422, 422, 422, 204]
    assert rx.delivered_ids() == [alert_id]
    rejected = [e for e in logs if e["event"] == "alert_rejected"]
    assert len(rejected) == 3 and rejected[0]["log_level"] == "error"
    assert rejected[0]["alert"] == alert_id
    assert rejecting is not None and "422" in rejecting and alert_id is not None
    stored = await read_outbox(tmp_path, lambda store: store.get_alert(alert_id))
    assert stored is not None and (stored.state, stored.last_status) == ("delivered", 204)


async def test_connection_refused_retries_until_the_receiver_is_up(
    secret: str, tmp_path: Path
) -> None:
    rx = Receiver(secret)
    url = await rx.start()
    await rx.stop()  # the port is closed now: connection refused
    port = int(url.rsplit(":", 1)[1].split("/")[0])
    async with service(config(url), tmp_path, secret) as svc, sending(svc):
        alert_id = await raise_one(svc, session_id())
        await wait_for(lambda: "Connect" in (svc.state().last_error or ""), 10, "refused")
        async with Receiver(secret, port=port) as rx2:
            await rx2.wait_for(1)
            assert rx2.delivered_ids() == [alert_id]


async def test_restart_resends_undelivered_with_the_same_id(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    rx.fail_for(503, 60)
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        alert_id = await raise_one(svc, session_id())
        await rx.wait_for(0, attempts=2)
    rx.clear_faults()
    async with service(config(rx.url), tmp_path, secret) as svc2:
        assert svc2.state().queued == 1
        assert [it.row.body for it in svc2._outbox.items.values()] == [None]  # read when sent
        async with sending(svc2):
            await rx.wait_for(1)
            await wait_for(lambda: svc2.state().queued == 0, 10, "nothing queued")
    assert rx.delivered_ids() == [alert_id]
    assert {a.id for a in rx.attempts} == {alert_id}


async def test_cancel_mid_delivery_keeps_the_row_queued(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    rx.hang_next()
    async with service(config(rx.url), tmp_path, secret) as svc:
        async with sending(svc):
            alert_id = await raise_one(svc, session_id())
            await rx.wait_for(0, attempts=1)
        assert svc.state().queued == 1
    async with service(config(rx.url), tmp_path, secret) as svc2, sending(svc2):
        await rx.wait_for(1)
    assert rx.delivered_ids() == [alert_id]


# -- sessions ---------------------------------------------------------------------------------


async def test_once_per_session(rx: Receiver, secret: str, tmp_path: Path) -> None:
    tracker = SessionTracker()
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        flight = tracker.armed()
        await svc.record_session(flight)
        first = await raise_one(svc, flight.id, 1)
        assert first is not None
        assert await raise_one(svc, flight.id, 2) is None
        assert await raise_one(svc, flight.id, 1) is None
        ended = tracker.disarmed()
        assert ended is not None
        await svc.record_session(ended)
        second_flight = tracker.armed()
        second = await raise_one(svc, second_flight.id, 1)
        assert second is not None and second != first
        await rx.wait_for(2)
        log = await svc._outbox.db(lambda s: s.session_log(flight.id))
    assert sorted(rx.delivered_ids()) == sorted([first, second])
    assert log == [(1, first), (2, None), (1, None)]  # later persons: session log only


async def test_once_per_session_survives_a_restart(secret: str, tmp_path: Path) -> None:
    flight = new_id("ses", time.time())
    async with service(config(None), tmp_path, secret) as svc:
        assert await raise_one(svc, flight, 1) is not None
    async with service(config(None), tmp_path, secret) as svc:
        assert await raise_one(svc, flight, 2) is None
        left_open = await svc.open_session()
    assert left_open is not None and left_open.id == flight  # never disarmed
    assert SessionTracker(resume=left_open).armed().id == flight


async def test_per_target_alerts_once_per_track(rx: Receiver, secret: str, tmp_path: Path) -> None:
    async with service(config(rx.url, policy="per_target"), tmp_path, secret) as svc, sending(svc):
        flight = session_id()
        a = await raise_one(svc, flight, 1)
        b = await raise_one(svc, flight, 2)
        assert await raise_one(svc, flight, 1) is None
        await rx.wait_for(2)
    assert a and b and a != b
    assert sorted(rx.delivered_ids()) == sorted([a, b])


async def test_concurrent_raises_in_one_session_alert_once(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        flight = session_id()
        results = await asyncio.gather(*(raise_one(svc, flight, t) for t in range(5)))
        await rx.wait_for(1)
        await wait_for(lambda: svc.state().queued == 0, 10, "nothing queued")
        state = svc.state()
    assert sum(r is not None for r in results) == 1
    assert (state.delivered, len(rx.deliveries)) == (1, 1)  # and nothing left to send


async def test_without_webhook_alerts_are_kept_as_files_only(secret: str, tmp_path: Path) -> None:
    async with service(config(None), tmp_path, secret) as svc, sending(svc):
        alert_id = await raise_one(svc, session_id())
        state = svc.state()  # counted when raise_alert returns
    assert (state.local, state.queued, state.delivered) == (1, 0, 0)
    assert (alerts_dir(tmp_path) / f"{alert_id}.json").is_file()


# -- storage faults ---------------------------------------------------------------------------


async def test_disk_full_degrades_keeps_sending_and_recovers(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    svc = service(config(rx.url), tmp_path, secret, store_retry_s=0.05)
    async with svc:
        pages = await svc._outbox.db(lambda s: s.page_count())
        await svc._outbox.db(lambda s: s.set_max_page_count(pages))  # the disk is now "full"
        async with sending(svc):
            flight = session_id()
            alert_id = await raise_one(svc, flight)  # no exception escapes
            assert alert_id is not None
            state = svc.state()
            assert state.degraded is not None and "disk full" in state.degraded, state
            assert state.volatile == 1, state
            await rx.wait_for(1)  # delivered from memory all the same
            await wait_for(lambda: svc.state().delivered == 1, 10, "delivered")
            assert await raise_one(svc, flight, 2) is None  # still once per session
            assert "disk full" in (svc.state().degraded or ""), svc.state()
            await svc._outbox.db(lambda s: s.set_max_page_count(1_000_000))  # space freed
            await wait_for(
                lambda: svc.state().degraded is None and svc.state().volatile == 0, 10, "recovered"
            )
            stored = await svc._outbox.db(lambda s: s.get_alert(alert_id), write=False)
    assert stored is not None and stored.state == "delivered", stored
    assert rx.delivered_ids() == [alert_id]


async def test_an_alert_written_late_keeps_its_sessions_kind_and_start(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    """An alert held in memory while the disk was full, and its session row with it, was
    written down later under a made-up session: kind "armed", started at the alert. An
    unarmed run came back as an armed flight, resumable for an hour from the wrong time."""
    svc = service(config(rx.url), tmp_path, secret, store_retry_s=0.05)
    flight = Session(session_id(), "unarmed", time.time() - 600.0)
    async with svc:
        pages = await svc._outbox.db(lambda s: s.page_count())
        await svc._outbox.db(lambda s: s.set_max_page_count(pages))  # full before the session's row
        async with sending(svc):
            alert_id = await svc.raise_alert(
                flight.id,
                sighting(),
                session_kind=flight.kind,
                session_started_at=flight.started_at,
            )
            assert alert_id is not None and svc.state().volatile == 1
            await svc._outbox.db(lambda s: s.set_max_page_count(1_000_000))  # space freed
            await wait_for(lambda: svc.state().volatile == 0, 10, "written down")
    async with service(config(rx.url), tmp_path, secret) as svc:
        assert await svc.open_session() == flight


async def test_alerts_saved_again_after_the_outbox_was_deleted_keep_their_session(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    """The queued alerts re-saved in a new outbox (the old file deleted under the service)
    went the same way: their session came back as an open armed flight started at the alert."""
    rx.fail_for(503, 60)  # the alert is still queued when the file goes
    flight = Session(session_id(), "unarmed", time.time() - 600.0)
    ended = replace(flight, ended_at=time.time() - 60.0)
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        await svc.record_session(flight)
        alert_id = await svc.raise_alert(
            flight.id, sighting(), session_kind=flight.kind, session_started_at=flight.started_at
        )
        assert alert_id is not None
        await svc.record_session(ended)
        await rx.wait_for(0, attempts=1)
        for path in await asyncio.to_thread(lambda: list(tmp_path.glob("outbox.sqlite3*"))):
            path.unlink()
        await wait_for(lambda: "deleted or" in (svc.state().degraded or ""), 10, "noticed")
        await wait_for(lambda: svc.state().volatile == 0, 10, "re-saved")
    pending, session, still_open = await read_outbox(
        tmp_path, lambda s: (s.pending(), s.session(flight.id), s.open_session())
    )
    assert [r.id for r in pending] == [alert_id]
    assert session == ended
    assert still_open is None


async def test_unwritable_alert_files_degrade_but_the_alert_goes_out(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    alerts_dir(tmp_path).parent.mkdir(parents=True, exist_ok=True)
    alerts_dir(tmp_path).write_text("not a folder")
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        alert_id = await raise_one(svc, session_id())
        assert "files" in (svc.state().degraded or "")
        await rx.wait_for(1)
    assert rx.delivered_ids() == [alert_id]


async def test_unopenable_outbox_degrades_instead_of_crashing(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    outbox_path(tmp_path).mkdir(parents=True)  # a folder where the database should be
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        assert "database unavailable" in (svc.state().degraded or "")
        alert_id = await raise_one(svc, session_id())
        await rx.wait_for(1)
    assert rx.delivered_ids() == [alert_id]


# -- the secret ---------------------------------------------------------------------------------


async def test_secret_never_appears_in_logs_files_or_repr(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    raw_key = base64.b64decode(secret.removeprefix("whsec_"))
    rx.fail_next(503)
    with capture_logs(processors=[merge_contextvars]) as logs:
        svc = service(config(rx.url), tmp_path, secret)
        async with svc, sending(svc):
            await raise_one(svc, session_id())
            await rx.wait_for(1)
    text = repr(logs) + repr(svc) + repr(svc.state()) + repr(svc._signer) + repr(svc.config)
    assert secret not in text and secret.removeprefix("whsec_") not in text
    assert_not_in_files(tmp_path, [secret.encode(), raw_key])
    with pytest.raises(TypeError, match="secret"):
        pickle.dumps(svc._signer)


def assert_not_in_files(folder: Path, needles: list[bytes]) -> None:
    files = [p for p in folder.rglob("*") if p.is_file()]
    assert any(p.suffix == ".sqlite3" for p in files)
    for path in files:
        data = path.read_bytes()
        for needle in needles:
            assert needle not in data, path


def test_webhook_urls_are_redacted_in_logs_and_repr(tmp_path: Path) -> None:
    url = "https://hooks.example.com:8443/services/T000/B000/XXXXSECRET?token=abc"
    assert redact_url(url) == "https://hooks.example.com:8443/…"
    assert redact_url("http://127.0.0.1/") == "http://127.0.0.1/"
    svc = service(config(url), tmp_path, make_secret())
    assert "XXXXSECRET" not in repr(svc) and "token" not in repr(svc)


def test_missing_or_malformed_secret_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="signing secret"):
        AlertService(config("http://127.0.0.1:9/x"), tmp_path, secret=None, geocoder=NoPlace())
    with pytest.raises(ConfigError, match="whsec_") as err:
        Signer(SecretStr("hunter2-not-base64!"))
    assert "hunter2" not in str(err.value)


def test_missing_secret_reads_the_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("SARD_WEBHOOK_SECRET", make_secret())
    svc = AlertService(config("http://127.0.0.1:9/x"), tmp_path, geocoder=NoPlace())
    assert svc._signer is not None
    asyncio.run(svc.aclose())


async def test_store_is_wal_and_alert_and_mark_commit_together(secret: str, tmp_path: Path) -> None:
    async with service(config(None), tmp_path, secret) as svc:
        flight = session_id()
        alert_id = await raise_one(svc, flight)
        mode = await svc._outbox.db(lambda s: s._db.execute("PRAGMA journal_mode").fetchone()[0])
        mark = await svc._outbox.db(
            lambda s: s._db.execute(
                "SELECT alerted_id FROM sessions WHERE id = ?", (flight,)
            ).fetchone()[0]
        )
    assert mode == "wal"
    assert mark == alert_id


async def test_caller_cancelled_mid_commit_does_not_strand_the_alert(
    rx: Receiver, secret: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    committed, release = threading.Event(), threading.Event()
    original = OutboxStore.insert_alert

    def slow_insert(self: OutboxStore, *args: Any, **kwargs: Any) -> bool:
        done = original(self, *args, **kwargs)
        committed.set()
        release.wait(5)  # the commit is on disk; its caller is cancelled meanwhile
        return done

    monkeypatch.setattr(OutboxStore, "insert_alert", slow_insert)
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        raising = asyncio.create_task(raise_one(svc, session_id()))
        await wait_for(committed.is_set, 10, "committed")
        raising.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await raising
        release.set()
        await rx.wait_for(1)
    assert len(rx.delivered_ids()) == 1


async def test_an_invalid_fix_is_refused_without_crashing(secret: str, tmp_path: Path) -> None:
    async with service(config(None), tmp_path, secret) as svc:
        refused = await svc.raise_alert(
            session_id(),
            Sighting(
                track_id=1,
                fix=pl.Fix(math.nan, 6.6, 2.0),
                confidence=0.9,
                detected_at=time.time(),
                drone=pl.DronePose(math.nan, math.nan),
                detections=[],
                frame=None,
                model="m sha256:0123456789ab",
            ),
        )
        assert refused is None
        assert await raise_one(svc, session_id()) is not None  # the service goes on


async def test_sqlite_is_owned_by_the_outbox_thread(
    secret: str, tmp_path: Path, blockbuster: BlockBuster
) -> None:
    async with service(config(None), tmp_path, secret) as svc:
        store = svc._outbox.store
        assert store is not None
        execute = blockbuster.functions["sqlite3.Connection.execute"]
        execute.deactivate()  # past the suite's guard: sqlite itself refuses the loop's thread
        try:
            with pytest.raises(sqlite3.ProgrammingError, match="thread"):
                store.counts()
        finally:
            execute.activate()
        owner = await svc._outbox.db(lambda s: threading.current_thread().name)
    assert owner.startswith("sard-outbox")


async def test_a_bad_frame_still_alerts_without_the_image(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    async with service(config(rx.url), tmp_path, secret) as svc, sending(svc):
        alert_id = await svc.raise_alert(
            session_id(),
            Sighting(
                track_id=1,
                fix=pl.Fix(46.5, 6.6, 2.0),
                confidence=0.9,
                detected_at=time.time(),
                drone=pl.DronePose(46.5, 6.6),
                detections=[],
                frame=np.zeros((4, 4, 4), np.uint8),
                model="m sha256:0123456789ab",
            ),
        )
        await rx.wait_for(1)
    [delivery] = rx.deliveries
    assert delivery.id == alert_id and delivery.image is None
    assert delivery.payload["image"] is None


# -- health: an alert that cannot be delivered -------------------------------------------------


async def test_an_alert_the_webhook_does_not_take_makes_health_degraded(
    rx: Receiver, secret: str, tmp_path: Path
) -> None:
    """Issue 16: webhook down, 6 failed attempts, and health said `outbox ok 1 queued`."""
    rx.fail_next(503, times=100)
    cfg = parse_config(
        {
            "service": {"state_dir": str(tmp_path)},
            "alerts": {"webhook_url": rx.url, "retry_initial_s": 0.01, "retry_max_s": 0.05,
                       "geocode": False},
        }
    )  # fmt: skip
    alerts = SessionAlerts(
        cast(TelemetryHub, None), Metrics(), cfg, SecretStr(secret), model="m sha256:0123456789ab"
    )
    async with alerts.service as svc, sending(svc):
        await raise_one(svc, session_id())
        await wait_for(lambda: len(rx.attempts) >= UNDELIVERED_AFTER_ATTEMPTS, 10, "attempts")
        await wait_for(lambda: svc.state().undelivered is not None, 10, "undelivered")
        checks = {c.name: c for c in alerts.checks()}
    webhook = checks["webhook"]
    assert webhook.level == "degraded"
    assert re.fullmatch(
        r"alert alert_\S+ undelivered for \d+ s after \d+ attempt\(s\); last: HTTP 503 \(.*\)",
        webhook.reason,
    ), webhook.reason
    assert HealthReport(tuple(checks.values())).status == "degraded"


def test_undelivered_is_the_oldest_alert_past_its_age_or_its_attempts() -> None:
    def row(name: str, age_s: float, attempts: int, status: int | None = None) -> AlertRow:
        created = 1000.0 - age_s
        return AlertRow(name, "ses", 1, created, "application/json", None, attempts=attempts,
                        last_status=status, last_error="connection refused")  # fmt: skip

    assert undelivered([row("a", 5.0, 1, 503)], 1000.0) is None  # a blip
    assert undelivered([replace(row("a", 5.0, 3), state="delivered")], 1000.0) is None
    down = undelivered([row("new", 1.0, 3), row("old", 35.0, 0)], 1000.0)
    assert down == (
        "alert old undelivered for 35 s after 0 attempt(s); last: no response (connection refused)"
    )
    assert undelivered([row("a", 2.0, 6, 503)], 1000.0) == (
        "alert a undelivered for 2 s after 6 attempt(s); last: HTTP 503 (connection refused)"
    )
