"""MAVProxy/pymavlink link spellings are read as MAVSDK URLs, with one line saying so (issue 16 §5).

`udp:127.0.0.1:14550`, `tcp:HOST:PORT` and `/dev/ttyAMA0,921600` — what MAVProxy's
``--master`` and ArduPilot's companion-computer pages spell — were refused with "use
udpin://…". Now the config reads them (`sard.config.linkurl`), pymavlink's meaning kept (checked
against pymavlink itself where its side venv is installed), and `sard check`, `sard run`'s
preflight and `sard link` say what each became.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.cli.main import main
from sard.config import SardConfig
from sard.config.link import TelemetryConfig
from sard.config.linkurl import MAVPROXY_BAUD, read_link_url
from sard.logs import configure_logging
from sard.service.preflight import preflight
from sitl.autopilot import FakeAutopilot, free_udp_port

REPO = Path(__file__).resolve().parents[1]

SPELLINGS = [
    ("udp:127.0.0.1:14550", "udpin://127.0.0.1:14550", "MAVProxy's udp: listens"),
    ("udpin:0.0.0.0:14550", "udpin://0.0.0.0:14550", "MAVProxy's udpin: listens"),
    ("udpout:192.168.1.10:14550", "udpout://192.168.1.10:14550", "MAVProxy's udpout: sends"),
    ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760", "MAVProxy's tcp: connects out"),
    ("tcpin:0.0.0.0:5760", "tcpin://0.0.0.0:5760", "MAVProxy's tcpin: listens"),
    ("/dev/ttyAMA0,921600", "serial:///dev/ttyAMA0:921600", "pymavlink's DEVICE,BAUD"),
    ("/dev/ttyS0:115200", "serial:///dev/ttyS0:115200", "MAVProxy's DEVICE:BAUD"),
    ("/dev/ttyACM0", f"serial:///dev/ttyACM0:{MAVPROXY_BAUD}", "MAVProxy's default 57600"),
    ("127.0.0.1:14550", "udpin://127.0.0.1:14550", "bare HOST:PORT listens"),
]


@pytest.mark.parametrize(("given_as", "url", "why"), SPELLINGS)
def test_a_mavproxy_spelling_is_read_as_the_mavsdk_url(given_as: str, url: str, why: str) -> None:
    cfg = TelemetryConfig(connect=given_as)
    assert cfg.connect == url
    assert cfg.connect_note is not None
    assert cfg.connect_note.startswith(f"{given_as} read as {url} (") and why in cfg.connect_note


@pytest.mark.parametrize(
    "url", ["udpin://127.0.0.1:14540", "udpout://10.0.0.1:14550", "serial:///dev/ttyTHS1:921600"]
)
def test_a_mavsdk_url_is_kept_without_a_note(url: str) -> None:
    cfg = TelemetryConfig(connect=url)
    assert (cfg.connect, cfg.connect_note) == (url, None)


@pytest.mark.parametrize(
    ("bad", "says"),
    [
        ("udp://127.0.0.1:14540", "use udpin://HOST:PORT"),  # MAVSDK's udp://: never connects
        ("udpbcast:192.168.1.255:14550", "udpbcast: has no MAVSDK equivalent"),
        ("tcp:127.0.0.1", "tcp:127.0.0.1: expected HOST:PORT"),
        ("udp:127.0.0.1:0", "udp:127.0.0.1:0: expected HOST:PORT"),
        ("/dev/ttyAMA0,fast", "/dev/ttyAMA0,fast: expected serial:///dev/DEVICE:BAUD"),
        # a typo for 921600: termios has no such rate, and the daemon could not set it
        ("/dev/ttyAMA0,92160", "92160 is not a serial rate this system has"),
        ("serial:///dev/ttyS0:100000", "100000 is not a serial rate this system has"),
        ("COM3", "use udpin://HOST:PORT"),
    ],
)
def test_what_cannot_be_read_says_why_in_one_line(bad: str, says: str) -> None:
    with pytest.raises(ValueError, match=re.escape(says)) as err:
        read_link_url(bad)
    assert "\n" not in str(err.value)


hosts = st.one_of(
    st.ip_addresses(v=4).map(str), st.sampled_from(["localhost", "fc.local", "autopilot"])
)
ports = st.integers(1, 65535)


@given(host=hosts, port=ports, prefix=st.sampled_from(["udp", "udpin", "udpout", "tcp", "tcpin"]))
def test_network_spellings_keep_host_and_port_and_pymavlinks_direction(
    host: str, port: int, prefix: str
) -> None:
    url, note = read_link_url(f"{prefix}:{host}:{port}")
    scheme = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcpout"}
    assert url == f"{scheme.get(prefix, 'tcpin')}://{host}:{port}"
    assert note is not None and note.count("\n") == 0
    assert read_link_url(url) == (url, None)  # the MAVSDK URL reads as itself


@given(
    name=st.from_regex(r"/dev/(ttyS|ttyAMA|ttyACM|ttyUSB|ttyTHS)[0-9]{1,2}", fullmatch=True),
    baud=st.sampled_from([9600, 57600, 115200, 460800, 921600, 1500000]),
    sep=st.sampled_from([",", ":"]),
)
def test_serial_spellings_keep_device_and_baud(name: str, baud: int, sep: str) -> None:
    url, note = read_link_url(f"{name}{sep}{baud}")
    assert url == f"serial://{name}:{baud}" and note is not None
    assert read_link_url(name)[0] == f"serial://{name}:{MAVPROXY_BAUD}"
    assert read_link_url(url) == (url, None)


def _pymavlink_python() -> Path:
    python = REPO / ".venv-mavproxy" / "bin" / "python"
    if not python.exists():
        pytest.skip(f"pymavlink's side venv not installed at {python} (see test_sitl_mavproxy)")
    return python


PYMAVLINK_DIRECTIONS = """
import json, socket, sys
from pymavlink import mavutil
out = {}
for spelling in sys.argv[1:]:
    listener = None
    if spelling.startswith("tcp:"):  # tcp: connects out: give it something to connect to
        listener = socket.create_server(("127.0.0.1", int(spelling.rsplit(":", 1)[1])))
    conn = mavutil.mavlink_connection(spelling)
    if isinstance(conn, mavutil.mavudp):
        out[spelling] = "listen" if conn.udp_server else "send"
    elif isinstance(conn, mavutil.mavtcpin):
        out[spelling] = "listen"
    elif isinstance(conn, mavutil.mavtcp):
        out[spelling] = "connect"
    conn.close()
    if listener is not None:
        listener.close()
print(json.dumps(out))
"""


def test_the_mapping_keeps_what_pymavlink_itself_does_with_each_spelling() -> None:
    """pymavlink (`mavutil.mavlink_connection`) opens each spelling; sard's URL must face the
    same way: udpin/tcpin listen, udpout sends, tcpout connects."""
    python = _pymavlink_python()
    spellings = [f"{p}:127.0.0.1:{free_udp_port()}" for p in ("udp", "udpin", "udpout")]
    spellings += [f"tcpin:127.0.0.1:{free_udp_port()}", f"tcp:127.0.0.1:{free_udp_port()}"]
    spellings.append(f"127.0.0.1:{free_udp_port()}")
    proc = subprocess.run(
        [str(python), "-c", PYMAVLINK_DIRECTIONS, *spellings],
        capture_output=True, text=True, timeout=60, check=True,
        env={**os.environ, "MAVLINK20": "1"},
    )  # fmt: skip
    pymavlink = json.loads(proc.stdout.strip().splitlines()[-1])
    direction = {"udpin": "listen", "tcpin": "listen", "udpout": "send", "tcpout": "connect"}
    ours = {s: direction[read_link_url(s)[0].split("://")[0]] for s in spellings}
    assert ours == pymavlink


def _images(tmp_path: Path) -> Path:
    import cv2
    import numpy as np

    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "0001.png"), np.zeros((48, 64, 3), np.uint8))
    return folder


@pytest.mark.parametrize(
    ("spelling", "line"),
    [
        ("udp:127.0.0.1:14550",
         "udp:127.0.0.1:14550 read as udpin://127.0.0.1:14550 (MAVProxy's udp: listens)"),
        ("/dev/ttyNOPE7,921600",
         "/dev/ttyNOPE7,921600 read as serial:///dev/ttyNOPE7:921600 (pymavlink's DEVICE,BAUD)"),
    ],
)  # fmt: skip
def test_check_and_preflight_say_the_same_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], spelling: str, line: str
) -> None:
    config = tmp_path / "sard.toml"
    config.write_text(
        f'[camera]\nsource = "{_images(tmp_path)}"\n[telemetry]\nconnect = "{spelling}"\n',
        encoding="utf-8",
    )
    cfg = SardConfig.model_validate(
        {"camera": {"source": str(tmp_path / "frames")}, "telemetry": {"connect": spelling}}
    )
    found = preflight(cfg)
    assert found.ok and f"telemetry.connect: {line}" in found.warnings
    assert main(["check", str(config)]) == 0
    out, err = capsys.readouterr()
    assert out == f"{config}: ok\n"
    assert f"sard: warning: {config}: telemetry.connect: {line}\n" in err
    assert main(["check", "--json", str(config)]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == found.warnings


@pytest.mark.e2e
def test_link_probe_connects_on_a_mavproxy_spelling(capsys: pytest.CaptureFixture[str]) -> None:
    """The fake autopilot sends to 127.0.0.1:P; `--connect udp:127.0.0.1:P` listens there."""
    port = free_udp_port()
    try:
        with FakeAutopilot(f"udpout://127.0.0.1:{port}"):
            code = main(["link", "probe", "--connect", f"udp:127.0.0.1:{port}", "--timeout", "8"])
    finally:
        configure_logging("warning", stream=sys.__stderr__)
    out, err = capsys.readouterr()
    assert code == 0 and "connected=True" in out
    note = f"udp:127.0.0.1:{port} read as udpin://127.0.0.1:{port} (MAVProxy's udp: listens)"
    assert f"sard: warning: --connect {note}\n" in err
