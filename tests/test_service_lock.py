"""One daemon per state directory, and no stale lock after a crash."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sard.errors import UsageError
from sard.service.lock import StateLock


def test_second_holder_is_refused_with_the_pid(tmp_path: Path) -> None:
    refused = rf"another sard \(pid {os.getpid()}\) is running"
    with StateLock(tmp_path), pytest.raises(UsageError, match=refused):
        StateLock(tmp_path).acquire()
    with StateLock(tmp_path):  # released: free again
        pass


def test_a_killed_holder_leaves_no_stale_lock(tmp_path: Path) -> None:
    code = (
        "import sys, time; from pathlib import Path; from sard.service.lock import StateLock;"
        f"StateLock(Path({str(tmp_path)!r})).acquire(); print('locked', flush=True); time.sleep(60)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(UsageError):
            StateLock(tmp_path).acquire()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
    with StateLock(tmp_path):
        pass


def test_a_dangling_symlink_state_dir_is_a_one_line_usage_error(tmp_path: Path) -> None:
    """Issue 17 item 13: a `state_dir` that is a dangling symlink was a FileExistsError."""
    link = tmp_path / "state"
    link.symlink_to(tmp_path / "gone")
    with pytest.raises(UsageError, match=r"state directory .*state: a symlink to .*gone, which"):
        StateLock(link).acquire()
