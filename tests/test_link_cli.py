"""`sard link probe|send-text` in-process against the fake autopilot (thread and subprocess)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from link_support import fake_fixture

from sard.cli.main import main
from sard.logs import configure_logging
from sitl.autopilot import FakeAutopilot, free_udp_port

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.e2e


@pytest.fixture(autouse=True)
def _restore_logging() -> Iterator[None]:
    """`main()` points structlog at pytest's capture stream, closed after the test; later tests
    logging from MAVSDK's or the hub's tasks would then fail on a closed file."""
    yield
    configure_logging("warning", stream=sys.__stderr__)


fake = fake_fixture()


def test_probe_json_reports_every_stream(
    fake: FakeAutopilot, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        ["link", "probe", "--connect", f"udpin://127.0.0.1:{fake.port}", "--timeout", "8", "--json"]
    )
    snap = json.loads(capsys.readouterr().out)
    assert code == 0, snap["missing"]
    assert snap["ok"] and snap["missing"] == [] and snap["link"]["connected"]
    assert snap["pose"]["fix_type"] == 3
    assert abs(snap["pose"]["lat_deg"] - fake.scenario.origin.lat_deg) < 1e-3
    assert snap["pose"]["gimbal_pitch_deg"] == pytest.approx(-45.0, abs=0.5)


def test_probe_table(fake: FakeAutopilot, capsys: pytest.CaptureFixture[str]) -> None:
    url = f"udpin://127.0.0.1:{fake.port}"
    assert main(["link", "probe", "--connect", url, "--timeout", "8"]) == 0
    out = capsys.readouterr().out
    assert "connected=True" in out and "gimbal (earth frame)" in out and "attitude" in out


def test_probe_without_autopilot_fails_fast(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_udp_port()
    t0 = time.monotonic()
    code = main(["link", "probe", "--connect", f"udpin://127.0.0.1:{port}", "--timeout", "1"])
    assert code == 1 and time.monotonic() - t0 < 5
    assert "no autopilot heartbeat" in capsys.readouterr().err


@pytest.mark.parametrize("url", ["udp://127.0.0.1:14540", "http://x", ""])
def test_bad_url_is_a_usage_error(url: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["link", "probe", "--connect", url, "--timeout", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sard: error: --connect") and err.count("\n") == 1


def test_send_text_reaches_the_fake_process(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    port = free_udp_port()
    record = tmp_path / "record.json"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl.autopilot",
            "--connect",
            f"udpout://127.0.0.1:{port}",
            "--scenario",
            str(REPO / "sitl" / "scenarios" / "orbit.toml"),
            "--record",
            str(record),
            "--duration",
            "60",
        ],
        cwd=REPO,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        code = main(
            [
                "link",
                "send-text",
                "SAR TEST hello from sard",
                "--severity",
                "warning",
                "--connect",
                f"udpin://127.0.0.1:{port}",
                "--timeout",
                "20",
            ]
        )
        assert code == 0 and "sent (warning)" in capsys.readouterr().out
        proc.send_signal(signal.SIGTERM)  # the fake writes its record and exits 0
        _, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    texts = json.loads(record.read_text(encoding="utf-8"))["statustexts"]
    assert [(t["text"], t["severity"]) for t in texts] == [("SAR TEST hello from sard", 4)]
