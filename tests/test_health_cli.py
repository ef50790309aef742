"""`sard health`: daemon mode over HTTP, and --standalone against real peers on loopback."""

from __future__ import annotations

import asyncio
import json
import re
import socket
from pathlib import Path

import cv2
import numpy as np
import pytest
import structlog
from aiohttp import web

from sard.cli import health as health_cmd
from sard.cli.main import main
from sard.config import SardConfig, parse_config
from sard.health import Check, HealthReport, Metrics, serve_health
from sard.health.addr import advertised, read_addr, write_addr
from sard.health.standalone import check_camera, standalone_report
from sitl.autopilot import FakeAutopilot, free_udp_port


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_config(path: Path, body: str) -> Path:
    path.write_text(body, encoding="utf-8")
    return path


def test_unreachable_daemon_is_unhealthy_exit_3(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = free_tcp_port()
    cfg = write_config(tmp_path / "c.toml", f"[health]\nport = {port}\n")
    assert main(["health", "--config", str(cfg), "--json", "--timeout", "2"]) == 3
    report = json.loads(capsys.readouterr().out)
    assert report["status"] == "failed"
    assert report["checks"][0]["name"] == "daemon"
    assert f"127.0.0.1:{port}" in report["checks"][0]["reason"]


def test_running_daemon_answers(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A real health server in a thread-free way: serve it, then run the CLI in a thread."""
    port = free_tcp_port()
    cfg = write_config(tmp_path / "c.toml", f"[health]\nport = {port}\n")
    report = HealthReport((Check.ok("camera"), Check.degraded("outbox", "disk full")))

    async def scenario() -> int:
        async with serve_health(lambda: report, Metrics(), "127.0.0.1", port):
            return await asyncio.to_thread(main, ["health", "--config", str(cfg)])

    assert asyncio.run(scenario()) == 0
    out = capsys.readouterr().out
    assert "outbox  degraded  disk full" in out
    assert out.strip().endswith("status: degraded")


async def test_standalone_all_checks_against_real_peers(model: str, tmp_path: Path) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "0.png"), np.full((120, 160, 3), 90, np.uint8))
    link = free_udp_port()
    hook = web.Application()
    runner = web.AppRunner(hook)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    hook_port = runner.addresses[0][1]
    cfg = parse_config(
        {
            "service": {"state_dir": str(tmp_path / "state")},
            "camera": {"source": str(frames), "width": 160, "height": 120},
            "detect": {"model": model, "input_size": 160},
            "telemetry": {"connect": f"udpin://127.0.0.1:{link}"},
            "alerts": {"webhook_url": f"http://127.0.0.1:{hook_port}/hook"},
        }
    )
    try:
        with FakeAutopilot(f"udpout://127.0.0.1:{link}"):
            report = await standalone_report(cfg)
        levels = {c.name: c.level for c in report.checks}
        assert levels == dict.fromkeys(
            ("config", "model", "camera", "autopilot", "webhook", "outbox"), "ok"
        ), report.problems()
        await runner.cleanup()
        # the webhook endpoint goes away; the outbox directory becomes a file
        (tmp_path / "blocker").write_text("x", encoding="utf-8")
        broken = cfg.model_copy(
            update={
                "service": cfg.service.model_copy(update={"state_dir": str(tmp_path / "blocker")})
            }
        )
        report = await standalone_report(broken, skip=frozenset({"model", "camera", "autopilot"}))
        failing = {c.name for c in report.checks if c.level == "failed"}
        assert failing == {"webhook", "outbox"}
        assert not report.healthy
    finally:
        await runner.cleanup()


def test_without_config_the_deployed_config_names_the_port(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 16: `sard health` asked 8787 while the daemon ran on its configured port, and the
    reason was aiohttp's (`… ssl:default [Connect call failed …]`)."""
    port = free_tcp_port()
    deployed = write_config(tmp_path / "sard.toml", f"[health]\nport = {port}\n")
    monkeypatch.setattr(health_cmd, "DEFAULT_CONFIG", deployed)
    assert main(["health", "--json", "--timeout", "2"]) == 3
    [check] = json.loads(capsys.readouterr().out)["checks"]
    assert check["reason"] == (
        f"no daemon answering on 127.0.0.1:{port} (port from {deployed}; --config FILE names "
        "another)"
    )
    report = HealthReport((Check.ok("camera"),))

    async def scenario() -> int:
        async with serve_health(lambda: report, Metrics(), "127.0.0.1", port):
            return await asyncio.to_thread(main, ["health"])

    assert asyncio.run(scenario()) == 0
    assert capsys.readouterr().out.strip().endswith("status: ok")


def test_without_config_the_running_daemon_s_state_dir_names_its_address(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 16: `sard health` without `--config` asked 8787 while the daemon listened on the
    port it bound; the daemon tells it now through `health.addr` in its state directory."""
    monkeypatch.setattr(health_cmd, "DEFAULT_CONFIG", tmp_path / "absent.toml")
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))  # this user's: nothing there
    state = tmp_path / "state"  # the unit's StateDirectory, as `sudo sard health` reads it
    state.mkdir()
    monkeypatch.setattr(health_cmd, "UNIT_STATE_DIR", state)
    report = HealthReport((Check.ok("camera"),))

    async def scenario() -> int:
        async with (
            serve_health(lambda: report, Metrics(), "127.0.0.1", 0) as port,
            advertised(state, "127.0.0.1", port),
        ):
            assert read_addr(state) == ("127.0.0.1", port)
            return await asyncio.to_thread(main, ["health"])

    assert asyncio.run(scenario()) == 0
    assert capsys.readouterr().out.strip().endswith("status: ok")
    assert not (state / "health.addr").exists()  # removed when the daemon stops
    stale = free_tcp_port()  # a daemon killed -9 leaves its file: nobody answers there
    write_addr(state, "127.0.0.1", stale)
    assert main(["health", "--json", "--timeout", "2"]) == 3
    [check] = json.loads(capsys.readouterr().out)["checks"]
    assert check["reason"] == (
        f"no daemon answering on 127.0.0.1:{stale} (port from {state / 'health.addr'}; "
        "--config FILE names another)"
    )
    for junk in ("10.0.0.1:80\n", "127.0.0.1:0\n", "127.0.0.1\n", "x" * 500):
        (state / "health.addr").write_text(junk)
        assert read_addr(state) is None, junk  # never trusted to name another host


async def test_standalone_reports_an_absent_camera_device_at_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Issue 16: `--standalone` waited 10 s for a frame from a /dev/video device that is not
    there (preflight already warned): a stat says so at once, no reader is started."""
    started: list[str] = []

    def reader(cfg: object) -> None:
        started.append("reader")
        raise AssertionError("a camera reader was started for an absent device")

    monkeypatch.setattr("sard.health.standalone.open_source", reader)
    check = await check_camera(parse_config({"camera": {"source": "/dev/video97"}}))
    assert check.level == "failed"
    assert check.reason == "/dev/video97: no such device (not plugged in?)"
    assert started == []


def test_standalone_says_what_run_would_refuse_and_shows_its_progress(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Issue 16: `--standalone` said ok for a webhook without its secret (`run` exits 2), ran
    24.6 s without a word, and a JSON log line (`camera_lost`) landed in its table."""
    monkeypatch.delenv("SARD_WEBHOOK_SECRET", raising=False)
    monkeypatch.delenv("CREDENTIALS_DIRECTORY", raising=False)
    cfg = write_config(
        tmp_path / "c.toml",
        f'[service]\nstate_dir = "{tmp_path / "state"}"\n'
        '[camera]\nsource = "/dev/video99"\n'
        '[alerts]\nwebhook_url = "http://127.0.0.1:9/hook"\n',
    )
    argv = ["health", "--standalone", "--config", str(cfg), "--skip", "autopilot"]
    monkeypatch.setattr("sard.health.standalone.check_camera", _camera_lost)
    assert main([*argv, "--skip", "model"]) == 3
    out, err = capsys.readouterr()
    rows = {line.split()[0]: line for line in out.splitlines()[2:-1]}
    assert rows["config"].split()[1] == "failed"
    assert "alerts.webhook_url: needs a signing secret" in rows["config"]
    assert "{" not in out and "camera_lost" not in out + err  # no log line, in or out
    progress = err.splitlines()
    assert [line.split(" … ")[0] for line in progress] == [
        f"sard: checking {name}" for name in ("config", "camera", "webhook", "outbox")
    ]
    assert re.fullmatch(r"sard: checking camera … failed \(\d+\.\d s\)", progress[1]), progress


async def _camera_lost(cfg: SardConfig) -> Check:
    """The camera check as it goes with a device absent: the reader logs `camera_lost`."""
    structlog.get_logger("sard.camera").warning("camera_lost", source=cfg.camera.source)
    return Check.failed("camera", f"{cfg.camera.source}: no such device")
