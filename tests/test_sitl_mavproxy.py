"""End to end through a real ground station: fake autopilot ↔ MAVProxy ↔ sard.

MAVProxy (PyPI ``mavproxy``) runs headless as the GCS/router, from its own venv (its
dependencies clash with opencv-python-headless): ``$SARD_MAVPROXY`` or
``.venv-mavproxy/bin/mavproxy.py``. No modules are loaded (``--default-modules=""``), so it
neither downloads parameters nor fetches terrain; all traffic stays on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil

from sard.config import parse_config
from sard.config.link import MavlinkConfig, TelemetryConfig
from sard.mavlink import MavlinkOut
from sard.telemetry import TelemetryHub
from sitl.autopilot import FakeAutopilot, free_udp_port, wait_for
from sitl.demo import run_demo

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.e2e


def _mavproxy() -> Path:
    env = os.environ.get("SARD_MAVPROXY")
    path = Path(env) if env else REPO / ".venv-mavproxy" / "bin" / "mavproxy.py"
    if not path.is_file():
        pytest.skip(
            f"MAVProxy not installed at {path} (python3 -m venv .venv-mavproxy && "
            ".venv-mavproxy/bin/pip install --no-deps mavproxy pymavlink pyserial numpy "
            "defusedxml pynmeagps; or set SARD_MAVPROXY)"
        )
    return path


@pytest.fixture
def gcs(tmp_path: Path) -> Iterator[tuple[int, int, Path]]:
    """MAVProxy listening for the autopilot on one port and forwarding to sard on another."""
    exe = _mavproxy()
    vehicle_port, sard_port = free_udp_port(), free_udp_port()
    tlog = tmp_path / "gcs.tlog"
    proc = subprocess.Popen(
        [
            str(exe),
            f"--master=udpin:127.0.0.1:{vehicle_port}",
            f"--out=udpout:127.0.0.1:{sard_port}",
            "--daemon",
            "--non-interactive",
            "--default-modules=",
            f"--logfile={tlog}",
            f"--state-basedir={tmp_path}",
        ],
        cwd=tmp_path,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        yield vehicle_port, sard_port, tlog
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def _tlog_texts(tlog: Path) -> list[tuple[int, int, int, str]]:
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    try:
        out = []
        while (m := log.recv_match(type="STATUSTEXT")) is not None:
            out.append((m.get_srcSystem(), m.get_srcComponent(), m.severity, m.text))
        return out
    finally:
        log.close()


async def test_statustext_through_mavproxy(gcs: tuple[int, int, Path]) -> None:
    vehicle_port, sard_port, tlog = gcs
    with FakeAutopilot(f"udpout://127.0.0.1:{vehicle_port}") as fake:
        cfg = TelemetryConfig(connect=f"udpin://127.0.0.1:{sard_port}", connect_timeout_s=10.0)
        async with TelemetryHub(cfg) as hub:
            await hub.wait_connected(timeout_s=15.0)
            await wait_for(lambda: hub.state().fresh, 10.0, "telemetry through MAVProxy")
            out = MavlinkOut(hub, MavlinkConfig(severity="alert"))
            report = await out.report_person(50.294249, 18.673323, 0.92, sigma_m=3.2, track_id=17)
            assert report.sent
            await wait_for(lambda: fake.statustexts, 5.0, "the STATUSTEXT at the autopilot")
            await wait_for(
                lambda: any(t[3].startswith("SAR PERSON") for t in _tlog_texts(tlog)),
                5.0,
                "the STATUSTEXT in MAVProxy's tlog",
            )
        await asyncio.get_running_loop().shutdown_default_executor()
    assert fake.statustexts[0].text == report.text
    ours = [t for t in _tlog_texts(tlog) if t[1] != 1]  # not from the autopilot component
    assert ours[0][2:] == (1, "SAR PERSON 50.294249,18.673323 92%".ljust(49) + "|")
    assert ours[1][3] == "trk 17 sigma 3.2m"


async def test_whole_demo_through_mavproxy(
    gcs: tuple[int, int, Path], model: str, tmp_path: Path
) -> None:
    """The demo flight with MAVProxy between the autopilot and sard: the service's own
    STATUSTEXT reaches the autopilot and the ground station, and the alert is delivered."""
    vehicle_port, sard_port, tlog = gcs
    base = parse_config({"detect": {"model": model}, "alerts": {"geocode": False}})
    summary = await run_demo(
        workdir=tmp_path / "demo", scale=0.5, deadline_s=60, base=base,
        relay=(vehicle_port, sard_port),
    )  # fmt: skip
    assert summary.passed, summary.reasons
    seen = [t for t in _tlog_texts(tlog) if t[1] != 1 and t[3].startswith("SAR PERSON")]
    assert seen, "MAVProxy's tlog has no SAR PERSON STATUSTEXT from sard"
    assert any(t.startswith(seen[0][3].rstrip("| ").rstrip()) for t in summary.statustext_received)
