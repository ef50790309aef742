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


needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed"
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
