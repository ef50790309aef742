"""The daemon's session record and `sard session list|export`: bounded, round-trips, clear errors;
a live daemon against the fake autopilot leaves a record that exports to GPX, KML and GeoJSON
that real parsers read back with the person where the alert put it."""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections import deque
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_integrations_mapfiles import T0, check_geojson, check_gpx, check_kml, haversine_m

from sard.alerts.session import Session
from sard.camera import Frame
from sard.cli.main import main
from sard.config import parse_config
from sard.integrations.mapfiles import MapPerson, PathPoint
from sard.integrations.sessions import (
    MAX_PERSONS,
    MAX_RECORD_PATH,
    SessionRecord,
    list_records,
    prune_records,
    read_record,
    write_record,
)
from sard.service.pipeline import FrameOutcome
from sard.service.reports import PersonReport
from sard.service.sessionlog import SessionLog
from sard.service.wiring import build_service
from sard.telemetry.hub import TelemetryHub
from sard.track import GroundPoint, Track
from sard.track.tracker import FrameResult
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.demo import scenario_path
from sitl.receiver import Receiver
from sitl.scenario import Flight, Scenario
from sitl.scene import SceneRenderer, load_scene

pytestmark = pytest.mark.integrations

SECRET = "whsec_" + "c2FyZC10ZXN0LXNlY3JldC0xMjM0NTY3ODkw"
HOVER = Scenario(name="hover", arm_at_s=0.0, flight=Flight(pattern="hover", altitude_m=15.0))


def person(track: int, lat: float = 47.0, lon: float = 8.0) -> MapPerson:
    return MapPerson(track, lat, lon, 3.0, 0.8, T0, None, (lat, lon, 20.0))


def test_the_path_stays_bounded_and_keeps_the_whole_flight() -> None:
    rec = SessionRecord("ses_a", "armed", T0)
    kept = [rec.waypoint(PathPoint(47 + i * 1e-6, 8.0, 10.0, T0 + i)) for i in range(20_000)]
    assert len(rec.path) < MAX_RECORD_PATH
    assert rec.path[0].at == T0  # the start of the flight is still there
    assert rec.path[-1].at is not None and rec.path[-1].at > T0 + 20_000 - 2 * rec.path_interval_s
    assert rec.path_interval_s > 1.0
    assert sum(kept) > len(rec.path)  # points were thinned, not refused from the start


def test_persons_update_in_place_and_are_bounded() -> None:
    rec = SessionRecord("ses_a", "armed", T0)
    for _ in range(3):
        rec.person(person(1))
    rec.person(person(1, lat=47.1))
    assert len(rec.persons) == 1
    assert rec.persons[1].updates == 4 and rec.persons[1].lat_deg == 47.1
    for k in range(2, MAX_PERSONS + 10):
        rec.person(person(k))
    assert len(rec.persons) == MAX_PERSONS
    assert rec.persons_dropped == 9  # tracks 1 … MAX_PERSONS + 9


def test_the_record_round_trips(tmp_path: Path) -> None:
    rec = SessionRecord("ses_b", "unarmed", T0, T0 + 60, model="rgb sha256:0123")
    rec.person(person(4))
    rec.waypoint(PathPoint(47.0, 8.0, math.nan, T0))
    back = read_record(write_record(tmp_path, rec))
    assert back.export() == rec.export()
    assert (back.ended_at, back.kind) == (T0 + 60, "unarmed")
    assert not list(tmp_path.glob("sessions/.*"))  # no temp file left


def test_old_records_are_pruned(tmp_path: Path) -> None:
    for k in range(5):
        write_record(tmp_path, SessionRecord(f"ses_{k}", "armed", T0 + k))
    assert prune_records(tmp_path, keep=3) == 2
    assert [p.stem for p in list_records(tmp_path)] == ["ses_2", "ses_3", "ses_4"]


def test_unknown_and_broken_sessions_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    state = str(tmp_path)
    assert main(["session", "export", "ses_nope", "--format", "gpx", "--state-dir", state]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sard: error: no session 'ses_nope'") and err.count("\n") == 1
    write_record(tmp_path, SessionRecord("ses_1a", "armed", T0))
    write_record(tmp_path, SessionRecord("ses_1b", "armed", T0 + 1))
    assert main(["session", "export", "ses_1", "--format", "kml", "--state-dir", state]) == 2
    assert "matches 2 sessions" in capsys.readouterr().err
    (tmp_path / "sessions" / "ses_2.json").write_text("{not json")
    assert main(["session", "export", "ses_2", "--format", "kml", "--state-dir", state]) == 2
    err = capsys.readouterr().err
    assert "not a session record" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as usage:  # argparse's usage error: one line, exit 2
        main(["session", "export", "ses_1a", "--format", "svg", "--state-dir", state])
    assert usage.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert main(["session", "list", "--state-dir", state, "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["session"] for r in rows] == ["ses_1a", "ses_1b", "ses_2"]
    assert "error" in rows[2]


def test_export_to_stdout_and_by_prefix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = SessionRecord("ses_0123abc", "armed", T0)
    rec.person(person(5))
    write_record(tmp_path, rec)
    assert main(["session", "export", "ses_0123", "--format", "geojson",
                 "--state-dir", str(tmp_path)]) == 0  # fmt: skip
    check_geojson(capsys.readouterr().out.encode(), [rec.persons[5]])
    assert main(["session", "export", "last", "--format", "gpx", "--state-dir", str(tmp_path)]) == 0
    check_gpx(capsys.readouterr().out.encode(), [rec.persons[5]], None)


async def test_a_live_flight_leaves_a_record_that_exports(
    model: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    scene = SceneRenderer(load_scene(scenario_path("demo")), width=640, height=360)
    assert cv2.imwrite(str(frames / "0.png"), scene.render(10.0).image)  # one person
    monkeypatch.setenv("SARD_WEBHOOK_SECRET", SECRET)
    link = free_udp_port()
    state = tmp_path / "state"
    async with Receiver(SECRET) as rx:
        cfg = parse_config(
            {
                "service": {"state_dir": str(state)},
                "camera": {"source": str(frames), "fps": 5.0, "loop": True, "width": 640,
                           "height": 360},
                "detect": {"model": model, "tiling": "off", "input_size": 640},
                "telemetry": {"connect": f"udpin://127.0.0.1:{link}"},
                "alerts": {"webhook_url": rx.url, "retry_initial_s": 0.2, "geocode": False,
                           "require_in_air": False, "min_height_m": 0.0,
                           "exclusion_radius_m": 0.0},
                "health": {"port": 0},
            }
        )  # fmt: skip
        with FakeAutopilot(f"udpout://127.0.0.1:{link}", scenario=HOVER):
            service = build_service(cfg)
            task = asyncio.create_task(service.run(), name="daemon under test")
            try:
                await rx.wait_for(1, within_s=40)
                (log,) = [s for s in service._sinks if isinstance(s, SessionLog)]

                def recorded() -> bool:
                    rec = log.record
                    return rec is not None and bool(rec.persons) and len(rec.path) >= 2 and (
                        log.written > 0)  # fmt: skip

                await wait_for(recorded, 20, "a person and a path in the session record")
            finally:
                service.stop()
                await asyncio.wait_for(task, timeout=10)
    payload = rx.deliveries[0].payload
    fix, session = payload["fix"], payload["session_id"]
    assert service.processor is not None
    (track,) = [t for t in service.processor.tracker.tracks if t.track_id == payload["track_id"]]
    assert track.position is not None

    def export(fmt: str) -> tuple[int, bytes]:
        out = tmp_path / f"flight.{fmt}"
        code = main(["session", "export", session, "--format", fmt, "--state-dir", str(state),
                     "--out", str(out)])  # fmt: skip
        return code, out.read_bytes() if code == 0 else b""

    rec = await asyncio.to_thread(read_record, state / "sessions" / f"{session}.json")
    (found,) = rec.persons.values()
    assert found.track_id == payload["track_id"]
    # the track's latest fused fix (a frame more may have been fused after the last update the
    # log took); the alert's first fix was from lower in the climb: within their 3-σ
    end = track.position
    assert haversine_m(found.lat_deg, found.lon_deg, end.lat_deg, end.lon_deg) < end.sigma_m
    near = 3 * (fix["sigma_m"] + found.sigma_m)
    assert haversine_m(found.lat_deg, found.lon_deg, fix["lat"], fix["lon"]) < near
    assert found.confidence > 0.3 and found.sigma_m > 0 and found.updates >= 1
    assert found.seen_at is not None and abs(found.seen_at - rec.started_at) < 120
    assert len(rec.path) >= 2 and rec.ended_at is None  # stopped mid-flight: still "running"
    files = {fmt: await asyncio.to_thread(export, fmt) for fmt in ("gpx", "kml", "geojson")}
    assert {fmt: code for fmt, (code, _) in files.items()} == {"gpx": 0, "kml": 0, "geojson": 0}
    check_gpx(files["gpx"][1], [found], None)  # a hover: its repeated positions are left out
    check_kml(files["kml"][1], [found])
    check_geojson(files["geojson"][1], [found])
    await asyncio.get_running_loop().shutdown_default_executor()


def report(track_id: int, lat: float | None, t_capture: float) -> PersonReport:
    """A confirmed person as the tracking stage hands it over (None: confirmed, not located)."""
    track = Track(track_id, (0, 0, 10, 10), t_capture - 1, t_capture, deque([0.9]), deque([True]),
                  confirmed=True, hits=5)  # fmt: skip
    where = None if lat is None else GroundPoint(lat, 8.0, np.eye(2), 2.5)
    frame = Frame(np.zeros((4, 4, 3), np.uint8), 1, t_capture, "test")
    outcome = FrameOutcome(t_capture, [], None, FrameResult([], [], [], []), None)
    return PersonReport(track, where, frame, outcome, None, 0.9)


def recording(log: SessionLog) -> SessionRecord | None:
    """The open record (a call: mypy must not keep an earlier narrowing of the attribute)."""
    return log.record


async def test_the_log_follows_sessions_and_survives_a_refusing_disk(tmp_path: Path) -> None:
    """A session that ends gets its end time; the next one its own record; a disk that refuses
    the record turns the check degraded and the record is written once it takes it again."""
    hub = TelemetryHub(parse_config({}).telemetry)  # never started: no position, no path
    now = time.time()
    current: list[Session | None] = [None]
    blocked = tmp_path / "state"
    blocked.write_text("a file where the state directory should be")
    log = SessionLog(blocked, hub, lambda: current[0])
    await log.step()
    assert recording(log) is None  # outside a session nothing is recorded
    log.offer(report(1, 47.0, time.monotonic()))  # queued: the session opening next takes it
    current[0] = Session("ses_a", "armed", now)
    log.offer(report(2, 47.1, time.monotonic()))
    log.offer(report(2, None, time.monotonic()))  # an update without a fix: counted only
    await log.step(final=True)
    assert log.record is not None and sorted(log.record.persons) == [1, 2]
    assert log.record.unlocated_updates == 1
    (check,) = log.checks()
    assert check.level == "degraded" and "cannot write" in check.reason
    await asyncio.to_thread(blocked.unlink)
    current[0] = Session("ses_a", "armed", now, ended_at=now + 30)  # disarmed
    await log.step()
    assert recording(log) is None and log.checks()[0].level == "ok"
    ended = await asyncio.to_thread(read_record, blocked / "sessions" / "ses_a.json")
    assert ended.ended_at == now + 30 and sorted(ended.persons) == [1, 2]
    assert ended.persons[2].lat_deg == 47.1 and ended.persons[2].updates == 1
    current[0] = Session("ses_b", "armed", now + 60)
    log.offer(report(7, 46.0, time.monotonic()))
    await log.step(final=True)
    b = await asyncio.to_thread(read_record, blocked / "sessions" / "ses_b.json")
    assert list(b.persons) == [7] and b.ended_at is None
    await asyncio.get_running_loop().shutdown_default_executor()
