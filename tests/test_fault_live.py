"""Live sessions of the whole daemon under faults: GPS loss, SIGTERM mid-delivery, secrets.

Each test runs the demo scenario (`sitl.live`: fake autopilot + scene camera + receiver + the
real service, half resolution) on 127.0.0.1. Figures go into `record_property` and the
assertion messages. Every session ends with the SITL invariant (`sitl.invariants`).
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import re
import shutil
import signal
import sqlite3
import time
from collections.abc import Callable
from errno import ENOTEMPTY
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from sard.errors import UsageError
from sard.logs import configure_logging
from sard.service.lock import StateLock
from sard.service.pipeline import FrameOutcome
from sitl.autopilot import wait_for
from sitl.invariants import assert_outgoing_ok
from sitl.live import child_argv, live_peers, scene_service

pytestmark = [pytest.mark.fault, pytest.mark.e2e]

Record = Callable[[str, object], None]


async def test_gps_loss_withholds_fixes_then_recovers(
    model: str, tmp_path: Path, record_property: Record
) -> None:
    async with live_peers(tmp_path, model=model) as peers:
        service = scene_service(peers)
        service.outcomes = outcomes = asyncio.Queue[FrameOutcome](256)
        task = asyncio.create_task(service.run(), name="service under test")
        seen: list[tuple[float, bool, bool]] = []  # (t_capture, has pose, has a fix)

        async def watch(until: Callable[[], bool], within_s: float) -> float:
            t0 = time.monotonic()
            while time.monotonic() - t0 < within_s:
                with contextlib.suppress(TimeoutError):
                    o = await asyncio.wait_for(outcomes.get(), 0.5)
                    fixed = o.fixes is not None and bool(o.fixes.ok.any())
                    seen.append((o.t, o.pose is not None, fixed))
                if until():
                    return time.monotonic() - t0
            raise TimeoutError(f"not within {within_s} s: {seen[-5:]}")

        try:
            await watch(lambda: bool(seen) and seen[-1][2], 60.0)  # a fix from a good pose
            t_loss = time.monotonic()
            peers.fake.gps_loss(6.0)
            await watch(lambda: any(t >= t_loss and not pose for t, pose, _ in seen), 5.0)
            withheld_s = next(t for t, pose, _ in seen if t >= t_loss and not pose) - t_loss
            await watch(lambda: time.monotonic() >= t_loss + 6.0, 10.0)
            lost = (t_loss + withheld_s, t_loss + 6.0)
            fixes_during = [t for t, _, fix in seen if lost[0] <= t < lost[1] and fix]
            t_back = time.monotonic()
            await watch(lambda: any(t >= t_back and fix for t, _, fix in seen), 10.0)
            recovered_s = next(t for t, _, fix in seen if t >= t_back and fix) - t_back
        finally:
            service.stop()
            await asyncio.wait_for(task, timeout=15)
        assert_outgoing_ok(peers.fake)
    await asyncio.get_running_loop().shutdown_default_executor()
    record_property("gps_loss_withheld_after_s", withheld_s)
    record_property("gps_back_fix_after_s", recovered_s)
    figures = f"withheld {withheld_s:.2f} s after the loss, a fix {recovered_s:.2f} s after"
    assert withheld_s <= 2.0, figures
    assert fixes_during == [], figures  # no fix from a pose without GPS
    assert recovered_s <= 5.0, figures


def _integrity(db: Path) -> tuple[str, dict[str, int]]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        ok = con.execute("PRAGMA integrity_check").fetchone()[0]
        counts = dict(con.execute("SELECT state, COUNT(*) FROM alerts GROUP BY state").fetchall())
    finally:
        con.close()
    return ok, counts


@pytest.mark.parametrize("stop", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
async def test_sigterm_mid_delivery_exits_0_and_keeps_the_outbox(
    stop: signal.Signals, model: str, tmp_path: Path, record_property: Record
) -> None:
    """SIGHUP too (issue 17 item 6): it was exit 129 with no graceful stop, the alert still
    queued, and systemd counts 129 from SIGHUP as clean: `Restart=on-failure` did not restart."""
    async with live_peers(tmp_path, model=model) as peers:
        argv, env = child_argv(peers)
        peers.rx.hang_next()  # the first delivery hangs: SIGTERM arrives mid-request
        logs = tmp_path / "child.log"
        with logs.open("wb") as out:
            child = await asyncio.create_subprocess_exec(*argv, env=env, stdout=out, stderr=out)
            try:
                await peers.rx.wait_for(0, attempts=1, within_s=90)
                t_term = time.monotonic()
                child.send_signal(stop)
                rc = await asyncio.wait_for(child.wait(), 30)
                stop_s = time.monotonic() - t_term
            finally:
                if child.returncode is None:
                    child.kill()
                    await child.wait()
        peers.rx.release()
        ok, counts = await asyncio.to_thread(_integrity, peers.state_dir / "outbox.sqlite3")
        queued_id = peers.rx.attempts[0].id
        # the outbox is intact: a restart delivers the queued alert, under the same id
        with logs.open("ab") as out:
            child = await asyncio.create_subprocess_exec(*argv, env=env, stdout=out, stderr=out)
            try:
                await peers.rx.wait_for(1, within_s=90)
            finally:
                child.send_signal(signal.SIGTERM)
                rc2 = await asyncio.wait_for(child.wait(), 30)
        assert_outgoing_ok(peers.fake)
    text = logs.read_text("utf-8", "replace")
    record_property("sigterm_exit_s", stop_s)
    figures = f"exit {rc} after {stop_s:.2f} s; outbox {ok} {counts}"
    assert rc == 0 and stop_s <= 10.0, figures
    assert ok == "ok" and counts.get("queued") == 1, figures
    assert peers.rx.delivered_ids() == [queued_id] and rc2 == 0, figures
    for bad in ("Traceback", "Task was destroyed", "never retrieved", "did not stop"):
        assert bad not in text, bad


async def test_secret_never_leaks_and_health_binds_loopback(
    model: str, tmp_path: Path, record_property: Record
) -> None:
    log = io.StringIO()
    configure_logging("debug", json=True, stream=log)
    async with live_peers(tmp_path, model=model) as peers:
        service = scene_service(peers)
        task = asyncio.create_task(service.run(), name="service under test")
        try:
            await peers.rx.wait_for(1, within_s=60)
            copies = peers.state_dir / "alerts"
            await wait_for(lambda: len(list(copies.glob("*.json"))) == 1, 10.0, "operator copy")
            port = service.health_port
            async with aiohttp.ClientSession() as http:
                # the alert may come before ten messages are counted
                for _ in range(50):
                    async with http.get(f"http://127.0.0.1:{port}/metrics") as r:
                        metrics = await r.text()
                    counted = re.search(r"^sard_link_packets_received_total (\S+)$", metrics, re.M)
                    if counted is not None and float(counted.group(1)) > 10:
                        break
                    await asyncio.sleep(0.1)
                async with http.get(f"http://127.0.0.1:{port}/healthz") as r:
                    health = await r.text()
            tcp = await asyncio.to_thread(Path("/proc/net/tcp").read_text, "ascii")
        finally:
            service.stop()
            await asyncio.wait_for(task, timeout=15)
        assert_outgoing_ok(peers.fake)
        secret = peers.secret
    await asyncio.get_running_loop().shutdown_default_executor()
    key = secret.removeprefix("whsec_")
    files = [p for p in peers.state_dir.rglob("*") if p.is_file()]
    needles = [secret.encode(), key.encode(), json.dumps(key).encode()]
    leaks = [str(p) for p in files for n in needles if n in p.read_bytes()]
    for name, text in (("logs", log.getvalue()), ("healthz", health), ("metrics", metrics)):
        if key in text:
            leaks.append(name)
    listening = [
        line.split()[1]
        for line in tcp.splitlines()[1:]
        if line.split()[3] == "0A" and int(line.split()[1].split(":")[1], 16) == port
    ]
    record_property("files_scanned", len(files))
    assert len(log.getvalue()) > 1000 and len(files) >= 4, (len(log.getvalue()), files)
    assert leaks == [], leaks
    assert listening == [f"0100007F:{port:04X}"], listening  # 127.0.0.1 only
    # the link's packet loss and stream ages are exported, read from the hub at the scrape
    assert counted is not None and float(counted.group(1)) > 10, metrics  # the last scrape's
    assert re.search(r"^sard_link_packets_lost_total 0\.0$", metrics, re.M), metrics  # no loss
    assert re.search(r'^sard_link_stream_age_seconds\{stream="attitude"\} ', metrics, re.M)
    assert re.search(r"^sard_link_up 1\.0$", metrics, re.M), metrics  # read at the scrape
    assert "packet loss 0.0 % over the last 60 s" in health, health


async def test_a_closed_log_pipe_never_stops_the_service(model: str, tmp_path: Path) -> None:
    """Issue 17 item 6: with the journal's end of stdout gone, a BrokenPipeError inside a log
    call ended the service (exit 1). Now the lines are dropped and the alert still goes out."""
    async with live_peers(tmp_path, model=model) as peers:
        argv, env = child_argv(peers)
        child = await asyncio.create_subprocess_exec(
            *argv, env=env, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL
        )
        try:
            assert child.stdout is not None
            await asyncio.wait_for(child.stdout.readline(), 60)  # it has started logging
            transport = child._transport  # type: ignore[attr-defined]
            transport.get_pipe_transport(1).close()  # the reader goes away
            await peers.rx.wait_for(1, within_s=90)
            assert child.returncode is None  # still running, logging into the void
            child.send_signal(signal.SIGTERM)
            rc = await asyncio.wait_for(child.wait(), 30)
        finally:
            if child.returncode is None:
                child.kill()
                await child.wait()
    assert rc == 0 and len(peers.rx.delivered_ids()) == 1


def _rm_rf(path: Path) -> None:
    """``rm -rf`` on a directory a live daemon writes into: a file renamed away mid-walk
    (the outbox's atomic ``.tmp``) or created after it is not an error, as it is not for rm."""

    def gone_or_busy(_fn: object, _path: str, exc: tuple[Any, BaseException, Any]) -> None:
        err = exc[1]
        if not (isinstance(err, FileNotFoundError) or getattr(err, "errno", None) == ENOTEMPTY):
            raise err

    for _ in range(20):
        if not path.exists():
            return
        shutil.rmtree(path, onerror=gone_or_busy)  # Python 3.11: onerror (onexc is 3.12)
    raise AssertionError(f"{path} keeps coming back")


async def test_a_state_directory_deleted_under_the_daemon_is_noticed_and_rebuilt(
    model: str, tmp_path: Path
) -> None:
    """Issue 17 item 11: with the state directory deleted while running, the daemon wrote into
    the unlinked outbox, `/healthz` said `outbox ok`, and with the lock gone a second daemon
    started on the same directory. Now the lock is re-taken (a second daemon is refused), the
    queued alert is re-saved in a new outbox and delivered, and health says what happened."""
    async with live_peers(tmp_path, model=model) as peers:
        # the alert is still queued when the directory goes: its first attempts are refused
        # (by count, not for a time: the alert comes once the vehicle has flown out)
        peers.rx.fail_next(503, times=4)
        service = scene_service(peers)
        task = asyncio.create_task(service.run(), name="service under test")
        try:
            await peers.rx.wait_for(0, attempts=1, within_s=60)
            # the operator's files are written after the commit: deleting the directory while
            # they are renamed into place fails the rmtree, not the daemon
            kept = peers.state_dir / "alerts" / f"{peers.rx.attempts[0].id}.json"
            await wait_for(kept.is_file, 10.0, "the alert's files written")
            await asyncio.to_thread(_rm_rf, peers.state_dir)  # while it writes
            lock = peers.state_dir / "sard.lock"
            mine = f"{os.getpid()}\n"  # written once the daemon holds the new lock

            def retaken() -> bool:
                return lock.is_file() and lock.read_text() == mine

            await wait_for(retaken, 5.0, "the lock taken again")
            with pytest.raises(UsageError, match="another sard"):
                await asyncio.to_thread(StateLock(peers.state_dir).acquire)
            outbox = peers.state_dir / "outbox.sqlite3"
            await wait_for(outbox.is_file, 5.0, "a new outbox")
            report = service.health()
            await peers.rx.wait_for(1, within_s=30)
            for _ in range(50):  # the sender commits "delivered" just after the receiver's 2xx
                _, counts = await asyncio.to_thread(_integrity, outbox)
                if counts.get("delivered"):
                    break
                await asyncio.sleep(0.1)
        finally:
            service.stop()
            await asyncio.wait_for(task, timeout=15)
    checks = {c.name: c for c in report.checks}
    assert checks["outbox"].level == "degraded", checks
    assert "deleted or replaced while running" in (checks["outbox"].reason or "")
    assert len(peers.rx.delivered_ids()) == 1
    assert counts.get("delivered") == 1, counts
