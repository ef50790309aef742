"""Crash loop: kill -9 the live daemon at random points, N times; then compare alert ids.

    nice -n 10 .venv/bin/python benchmarks/crashloop.py [--kills 100] [--seed 1]

The fake autopilot keeps flying the demo scenario and the webhook receiver keeps listening in
this process; the daemon (`python -m sitl.live`: exactly `build_service` under
`run_until_signalled`, on the scene camera) is started, SIGKILLed after a random delay
(uniform in [0, ``--max-delay``] s: during start-up, model load, before the person is confirmed,
while an alert is being committed or delivered, or after), and started again, ``--kills`` times.
A random third of the runs meet a receiver that holds the request open (kill mid-delivery) or
answers 503. ``alerts.session_resume_s = 0``: every run is a new session, so every run that
gets far enough raises a new alert. A final run is left to drain the outbox and stopped with
SIGTERM. Then the receiver's set of delivered alert ids must equal the outbox's committed set:
0 lost, none unknown; deliveries of the same id twice (killed after the 2xx, before it was
marked) are counted, as the receiver would dedupe them by webhook-id.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import random
import signal
import sqlite3
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from sitl.live import Peers, child_argv, live_peers

EVENTS = ("service_started", "service_ready", "person_confirmed", "alert_raised", "alert_delivered")


def outbox(state: Path) -> dict[str, str]:
    db = state / "outbox.sqlite3"
    if not db.exists():
        return {}
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
    try:
        return dict(con.execute("SELECT id, state FROM alerts").fetchall())
    finally:
        con.close()


def integrity(state: Path) -> str:
    con = sqlite3.connect(f"file:{state / 'outbox.sqlite3'}?mode=ro", uri=True, timeout=5)
    try:
        return str(con.execute("PRAGMA integrity_check").fetchone()[0])
    finally:
        con.close()


def _size(path: Path) -> int:
    return path.stat().st_size if path.exists() else 0


def phase(log: Path, offset: int) -> str:
    """The last milestone the run logged before it was killed."""
    last = "starting"
    with log.open("rb") as f:
        f.seek(offset)
        for raw in f:
            try:
                event = json.loads(raw).get("event", "")
            except ValueError:
                continue
            if event in EVENTS:
                last = event
    return last


async def crashloop(kills: int, seed: int, max_delay: float, model: str | None) -> dict[str, Any]:
    rng = random.Random(seed)
    phases: Counter[str] = Counter()
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="sard-crash-") as tmp:
        work = Path(tmp)
        overrides = {"alerts": {"session_resume_s": 0.0, "retry_initial_s": 0.2,
                                "retry_max_s": 2.0}}  # fmt: skip
        async with live_peers(work, model=model, overrides=overrides) as peers:
            argv, env = child_argv(peers)
            log = work / "children.log"
            for i in range(kills):
                fault = rng.choice(("none", "none", "hang", "503"))
                peers.rx.clear_faults()
                if fault == "hang":
                    peers.rx.release()
                    peers.rx.hang_next()
                elif fault == "503":
                    peers.rx.fail_for(503, rng.uniform(1.0, 10.0))
                delay = rng.uniform(0.0, max_delay)
                offset = log.stat().st_size if log.exists() else 0
                with log.open("ab") as out:
                    child = await asyncio.create_subprocess_exec(
                        *argv, env=env, stdout=out, stderr=out
                    )
                    await asyncio.sleep(delay)
                    with contextlib.suppress(ProcessLookupError):
                        child.send_signal(signal.SIGKILL)
                    rc = await child.wait()
                where = phase(log, offset) if rc == -signal.SIGKILL else f"exited {rc}"
                phases[where] += 1
                print(json.dumps({"kill": i + 1, "after_s": round(delay, 2), "fault": fault,
                                  "phase": where, "delivered": len(peers.rx.deliveries)}),
                      flush=True)  # fmt: skip
            peers.rx.clear_faults()
            peers.rx.release()
            drained = await _drain(peers, argv, env, log)
            committed = outbox(peers.state_dir)
            check = integrity(peers.state_dir)
            delivered = peers.rx.delivered_ids()
    got = set(delivered)
    ids = set(committed)
    return {
        "kills": kills,
        "seed": seed,
        "max_delay_s": max_delay,
        "phases_at_kill": dict(phases),
        "committed": len(ids),
        "outbox_states": dict(Counter(committed.values())),
        "delivered_unique": len(got),
        "lost": sorted(ids - got),
        "unknown": sorted(got - ids),
        "duplicate_deliveries": len(delivered) - len(got),
        "drain_s": drained,
        "outbox_integrity": check,
        "elapsed_s": round(time.monotonic() - t_start, 1),
        "passed": ids == got and check == "ok" and drained is not None,
    }


async def _drain(peers: Peers, argv: list[str], env: dict[str, str], log: Path) -> float | None:
    """Run once more until it is ready and nothing is queued (90 s at most), then SIGTERM
    (before `service_started` the signal handlers are not installed yet); seconds taken."""
    t0 = time.monotonic()
    offset = _size(log)
    with log.open("ab") as out:
        child = await asyncio.create_subprocess_exec(*argv, env=env, stdout=out, stderr=out)
        took: float | None = None
        try:
            while time.monotonic() - t0 < 90:
                await asyncio.sleep(1.0)
                states = outbox(peers.state_dir).values()
                started = phase(log, offset) != "starting"
                if started and "queued" not in states:
                    took = round(time.monotonic() - t0, 1)
                    break
        finally:
            child.send_signal(signal.SIGTERM)
            rc = await asyncio.wait_for(child.wait(), 30)
    return took if rc == 0 else None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kills", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--max-delay", type=float, default=20.0, help="seconds")
    parser.add_argument("--model", default=None)
    args = parser.parse_args()
    summary = asyncio.run(crashloop(args.kills, args.seed, args.max_delay, args.model))
    print(json.dumps({"crashloop": summary}), flush=True)
    return 0 if summary["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
