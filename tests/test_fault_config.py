"""Bad config: `sard run --config bad.toml` refuses to start (exit 2) and lists every error.

Runs the real CLI entry point in a child process (as systemd would start it), so a daemon that
started anyway — opened a socket, took the state lock, waited for a link — would time out here
instead of exiting 2 at once.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from sard.cli.main import main

pytestmark = pytest.mark.fault

MISTAKES = """\
[camera]
fps = nan
frobnicate = 1
[detect]
conf = -0.5
[alerts]
retry_initial_s = -5
retry_max_s = inf
[health]
port = -1
"""
EXPECTED = [
    "camera.fps: must be a finite number",
    "camera.frobnicate: unknown key",
    "detect.conf: ",
    "alerts.retry_initial_s: must be > 0 (got -5)",
    "alerts.retry_max_s: must be a finite number",
    "health.port: ",
]


def sard_run(config: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sard", "run", "--config", str(config)],
        check=False, capture_output=True, text=True, timeout=60, cwd=tmp_path,
        env={"PATH": "/usr/bin:/bin", "STATE_DIRECTORY": str(tmp_path / "state")},
    )  # fmt: skip


def test_every_mistake_is_listed_and_nothing_starts(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(MISTAKES, encoding="utf-8")
    done = sard_run(bad, tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    for expected in EXPECTED:
        assert any(expected in line for line in lines), (expected, lines)
    assert len(lines) == len(EXPECTED), lines  # one line per mistake, no traceback
    assert all(line.startswith(f"sard: error: {bad}: ") for line in lines), lines
    assert done.stdout == ""
    assert not (tmp_path / "state").exists()  # refused before touching the state directory


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"[camera]\nfps = 10\n" + b"# padding\n" * 1_000_000, "file too large (10.0 MB"),
        (b'[camera]\nsource = "\xff\xfe/dev/video0"\n', "not UTF-8 text (invalid byte at offset"),
        (b"[camera\nfps = 10\n", "invalid TOML"),
    ],
)
def test_unreadable_files_are_refused_in_one_line(
    tmp_path: Path, content: bytes, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_bytes(content)
    rc = main(["run", "--config", str(bad)])  # in process: the same entry point, faster
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and expected in err, err
    assert "Traceback" not in err
