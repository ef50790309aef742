"""The systemd unit: notify type, state dir, credentials, hardening; verified by systemd-analyze."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "systemd" / "sard.service"


def directives() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in UNIT.read_text(encoding="utf-8").splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def test_unit_has_the_required_directives() -> None:
    d = directives()
    expected = {
        "Type": "notify",
        "Restart": "on-failure",
        "StateDirectory": "sard",
        "NoNewPrivileges": "yes",
        "ProtectSystem": "strict",
        "ProtectHome": "yes",
        "PrivateTmp": "yes",
        "DevicePolicy": "closed",
        "RestrictAddressFamilies": "AF_UNIX AF_INET AF_INET6",
        "SupplementaryGroups": "video dialout",
    }
    for key, value in expected.items():
        assert d.get(key) == [value], key
    assert "webhook_secret:/etc/sard/webhook_secret" in d["LoadCredential"]
    assert "char-video4linux rw" in d["DeviceAllow"]
    assert any(v.startswith("char-tty") for v in d["DeviceAllow"])
    assert "PrivateDevices" not in d
    assert {"ProtectKernelTunables", "ProtectKernelModules", "ProtectKernelLogs"} <= d.keys()


SERIAL_GROUPS = {
    "char-ttyS": "8250 UARTs, the Raspberry Pi mini-UART (/dev/ttyS0, /dev/serial0 on a Pi 4)",
    "char-ttyAMA": "PL011 UARTs: every Raspberry Pi, the Pi 5's header UART /dev/ttyAMA0",
    "char-ttyACM": "USB CDC: a Pixhawk's own USB port",
    "char-ttyUSB": "USB serial adapters (FTDI, CP210x)",
    "char-ttyTHS": "Jetson's high-speed UARTs (/dev/ttyTHS0, /dev/ttyTHS1)",
}


def test_the_serial_devices_autopilots_are_wired_to_are_allowed() -> None:
    """Issue 16 §5: no ``ttyS*`` (the Pi's mini-UART) was allowed. Each group is the driver
    name the kernel lists in /proc/devices (systemd matches ``char-NAME`` against it)."""
    allowed = dict(v.split() for v in directives()["DeviceAllow"])
    assert SERIAL_GROUPS.keys() <= allowed.keys()
    assert set(allowed.values()) == {"rw"}
    assert allowed.keys() - SERIAL_GROUPS.keys() == {"char-video4linux"}


needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="systemd-analyze is not installed (apt-get install systemd; .ci/run installs it)",
)


def local_copy(tmp_path: Path) -> Path:
    """The unit with its ExecStart pointing at this venv's sard, so `verify` can resolve it."""
    sard = Path(sys.executable).parent / "sard"
    text = UNIT.read_text(encoding="utf-8").replace("/usr/local/bin/sard", str(sard))
    copy = tmp_path / "sard.service"
    copy.write_text(text, encoding="utf-8")
    return copy


@needs_systemd
def test_systemd_analyze_verify_is_clean(tmp_path: Path) -> None:
    proc = subprocess.run(
        ["systemd-analyze", "verify", str(local_copy(tmp_path))],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    problems = [line for line in proc.stderr.splitlines() if "sard.service" in line]
    assert problems == [], proc.stderr


@needs_systemd
def test_exposure_is_at_most_3(tmp_path: Path) -> None:
    proc = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(local_copy(tmp_path))],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    match = re.search(r"Overall exposure level for sard.service: ([0-9.]+)", proc.stdout)
    if match is None:
        pytest.skip(f"this systemd-analyze cannot score offline: {proc.stderr.strip()[:200]}")
    assert float(match.group(1)) <= 3.0


DOCS = UNIT.parents[1] / "docs" / "deploy.md"


@needs_systemd
def test_verify_passes_on_the_unit_as_the_docs_install_it(tmp_path: Path) -> None:
    """The docs copy the unit unchanged to /etc/systemd/system/ and link /usr/local/bin/sard:
    `verify` on that very file has nothing to say but, on a machine without that link (this
    one, a CI runner), that the command is not there yet."""
    docs = DOCS.read_text(encoding="utf-8")
    assert "install -m 0644 systemd/sard.service /etc/systemd/system/" in docs
    assert "ln -s /opt/sard/bin/sard /usr/local/bin/sard" in docs
    installed = tmp_path / "etc" / "systemd" / "system" / "sard.service"
    installed.parent.mkdir(parents=True)
    installed.write_bytes(UNIT.read_bytes())
    proc = subprocess.run(
        ["systemd-analyze", "verify", str(installed)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    absent = (
        "sard.service: Command /usr/local/bin/sard is not executable: No such file or directory"
    )
    problems = [line for line in proc.stderr.splitlines() if "sard.service" in line]
    if not Path("/usr/local/bin/sard").exists():
        problems = [line for line in problems if line != absent]
    assert problems == [], proc.stderr
