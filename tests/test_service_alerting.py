"""The whole daemon on loopback: a rendered frame with a person (the demo scene at 15 m), the
fake autopilot, a real webhook receiver verifying signatures. One alert per session, STATUSTEXT
at the autopilot."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

import aiohttp
import cv2
import pytest
from structlog.contextvars import merge_contextvars
from structlog.testing import capture_logs

from sard.config import parse_config
from sard.detect.manifest import sha256_file
from sard.service.wiring import build_service
from sard.telemetry.identity import MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_STANDBY
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.demo import scenario_path
from sitl.receiver import Receiver
from sitl.scenario import Flight, Scenario
from sitl.scene import SceneRenderer, load_scene

pytestmark = pytest.mark.e2e

SECRET = "whsec_" + "c2FyZC10ZXN0LXNlY3JldC0xMjM0NTY3ODkw"
HOVER = Scenario(name="hover", arm_at_s=0.0, flight=Flight(pattern="hover", altitude_m=15.0))

SARD = (1, 191)
"""sard's identity on the fake's vehicle 1."""


async def test_one_alert_per_session_and_statustext(
    model: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    scene = SceneRenderer(load_scene(scenario_path("demo")), width=640, height=360)
    assert cv2.imwrite(str(frames / "0.png"), scene.render(10.0).image)  # one person, 0.7
    monkeypatch.setenv("SARD_WEBHOOK_SECRET", SECRET)
    link = free_udp_port()
    async with Receiver(SECRET) as rx:
        cfg = parse_config(
            {
                "service": {"state_dir": str(tmp_path / "state")},
                "camera": {"source": str(frames), "fps": 5.0, "loop": True, "width": 640,
                           "height": 360},
                "detect": {"model": model, "tiling": "off", "input_size": 640},
                "telemetry": {"connect": f"udpin://127.0.0.1:{link}"},
                "mavlink": {"statustext_interval_s": 1.0},
                # the launch gate off: one static frame shows its person from every height, the
                # climb's first report is the alert's (tests/test_service_launch.py: the gate)
                "alerts": {"webhook_url": rx.url, "retry_initial_s": 0.2, "geocode": False,
                           "require_in_air": False, "min_height_m": 0.0,
                           "exclusion_radius_m": 0.0},
                "health": {"port": 0},
            }
        )  # fmt: skip
        with (
            capture_logs(processors=[merge_contextvars]) as logs,
            FakeAutopilot(f"udpout://127.0.0.1:{link}", scenario=HOVER) as fake,
        ):
            service = build_service(cfg)
            task = asyncio.create_task(service.run(), name="daemon under test")
            try:
                await rx.wait_for(1, within_s=40)
                await wait_for(
                    lambda: any(s.text.startswith("SAR PERSON ") for s in fake.statustexts),
                    10, "STATUSTEXT at the autopilot",
                )  # fmt: skip
                await asyncio.sleep(2.0)  # more frames, more confirmations: still one alert
                async with (
                    aiohttp.ClientSession() as http,
                    http.get(f"http://127.0.0.1:{service.health_port}/healthz") as resp,
                ):
                    health = await resp.json()
            finally:
                service.stop()
                await asyncio.wait_for(task, timeout=10)
        assert len(rx.deliveries) == 1
        gate = next(c for c in health["checks"] if c["name"] == "launch_gate")
        assert gate == {"name": "launch_gate", "level": "ok", "reason": "nothing withheld"}
        payload = rx.deliveries[0].payload
        # sard_statustext_total is what the autopilot received (it counted every report: 143
        # for 15 received); the reports held back by statustext_interval_s are counted apart
        # (the last one sent may still be on its way when the fake stops; one sent while no
        # heartbeat was heard arrives but counts as failed; one handed to MAVSDK as the service
        # stopped is "interrupted": it may still arrive)
        received = len([s for s in fake.statustexts if s.text.startswith("SAR PERSON ")])
        metrics = service.metrics
        sent = metrics.value("sard_statustext_total")
        reports = {o: metrics.value("sard_statustext_reports_total", outcome=o)
                   for o in ("sent", "rate_limited", "failed", "interrupted")}  # fmt: skip
        assert reports["sent"] == sent
        assert reports["interrupted"] <= 1
        assert sent - 1 <= received <= sent + reports["failed"] + reports["interrupted"], (
            received, reports)  # fmt: skip
        assert reports["rate_limited"] > 0
        # the daemon's presence (sard.mavlink.presence), from sard's 1/191: its heartbeat's
        # status left STANDBY once the daemon was ready; the companion's status and its values
        ours = [h.system_status for h in fake.heartbeats if h.source == SARD]
        assert ours and set(ours) <= {MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL}
        assert {MAV_STATE_ACTIVE, MAV_STATE_CRITICAL} & set(ours), ours
        assert fake.computer_status and {c.source for c in fake.computer_status} == {SARD}
        assert {v.name for v in fake.named_values if v.source == SARD} == {"SARD_PERS", "SARD_FPS"}
        # one canonical line per alert, with the whole story; session and track bound through
        # contextvars reach the lines logged inside (the delivery's names its alert too)
        raised = [e for e in logs if e["event"] == "alert_raised"]
        assert len(raised) == 1, [e["event"] for e in logs]
        line = raised[0]
        assert (line["alert"], line["session"], line["track"]) == (
            payload["alert_id"], payload["session_id"], payload["track_id"])  # fmt: skip
        assert line["seen_at"] == payload["timestamp"] and line["model"] == payload["model"]
        # the model by name and hash, never "default" (issue 16 §5): the file config named
        digest = await asyncio.to_thread(sha256_file, Path(model))
        assert payload["model"] == f"{Path(model).stem} sha256:{digest[:12]}"
        delivered = [e for e in logs if e["event"] == "alert_delivered"]
        assert [(e["alert"], e["session"]) for e in delivered] == [
            (payload["alert_id"], payload["session_id"])]  # fmt: skip
        confirmed = [e for e in logs if e["event"] == "person_confirmed"]
        assert confirmed and all("track" in e for e in confirmed)
        assert payload["type"] == "person_found"
        assert payload["links"]["geo"].startswith("geo:")
        assert rx.deliveries[0].id == payload["alert_id"]
    track = f"trk {payload['track_id']} "
    report = next(s for s in fake.statustexts if track in s.text)
    first_chunk = report.chunks[0].rstrip("\0").rstrip(" |")
    assert len(first_chunk) <= 50
    assert re.fullmatch(r"SAR PERSON -?\d+\.\d{6},-?\d+\.\d{6} \d{1,3}%", first_chunk), first_chunk
    lat, lon = (float(x) for x in first_chunk.split()[2].split(","))
    assert abs(lat - payload["fix"]["lat"]) < 2e-6
    assert abs(lon - payload["fix"]["lon"]) < 2e-6
    alert_files = list((tmp_path / "state" / "alerts").glob("*.json"))
    assert [p.stem for p in alert_files] == [payload["alert_id"]]
    assert SECRET not in alert_files[0].read_text(encoding="utf-8")
    await asyncio.get_running_loop().shutdown_default_executor()
