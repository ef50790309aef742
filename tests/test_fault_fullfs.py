"""The outbox on a real full filesystem: a 2 MiB tmpfs filled to ENOSPC under the state dir.

Needs permission to mount (root with CAP_SYS_ADMIN, as on the development machine); elsewhere
it skips and says why. The size-capped SQLite test in test_alerts_delivery.py covers the same
path without privileges.
"""

from __future__ import annotations

import errno
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_alerts_delivery import config, raise_one, sending, service, session_id

from sard.alerts.state import alerts_dir
from sitl.autopilot import wait_for
from sitl.receiver import Receiver

pytestmark = pytest.mark.fault


@pytest.fixture
def small_fs(tmp_path: Path) -> Iterator[Path]:
    root = tmp_path / "fs"
    root.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(root)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip() or done.returncode}")
    try:
        yield root
    finally:
        subprocess.run(["umount", "-l", str(root)], check=False)


def _fill(root: Path) -> Path:
    """Write a filler file until the filesystem says ENOSPC."""
    filler = root / "filler"
    chunk = b"\0" * 4096
    with filler.open("wb", buffering=0) as fh, pytest.raises(OSError, match="No space") as full:  # noqa: PT012
        while True:
            fh.write(chunk)
    assert full.value.errno == errno.ENOSPC, full.value
    return filler


async def test_full_filesystem_degrades_keeps_sending_and_recovers(small_fs: Path) -> None:
    secret = "whsec_" + "A" * 32
    async with Receiver(secret) as rx:
        svc = service(config(rx.url), small_fs / "state", secret, store_retry_s=0.05)
        async with svc, sending(svc):
            first = await raise_one(svc, session_id())  # room: committed and written
            await rx.wait_for(1)
            filler = _fill(small_fs)
            flight = session_id()
            alert_id = await raise_one(svc, flight)  # no exception escapes the full disk
            assert alert_id is not None
            degraded = svc.state().degraded or ""
            assert "db: disk full" in degraded and "files: disk full" in degraded, degraded
            await rx.wait_for(2)  # delivered from memory all the same
            assert await raise_one(svc, flight, 2) is None  # still once per session
            filler.unlink()  # space returns
            await wait_for(
                lambda: svc.state().degraded is None and svc.state().volatile == 0, 10, "recovered"
            )
            stored = await svc._outbox.db(lambda s: s.get_alert(alert_id), write=False)
    assert stored is not None and stored.state == "delivered", stored
    assert rx.delivered_ids() == [first, alert_id]
    folder = alerts_dir(small_fs / "state")
    # nothing lost: the files the full disk refused were written once space returned
    for aid in (first, alert_id):
        assert (folder / f"{aid}.json").is_file() and (folder / f"{aid}.jpg").is_file()
    assert not list(folder.glob(".*.tmp"))
