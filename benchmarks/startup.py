"""Start-up: `sard run` from exec to READY=1, and `sard replay` of a 5-frame clip, two checkouts.

    nice -n 5 .venv/bin/python benchmarks/startup.py --before REV [--rounds 7]

What a restart on the drone costs before the first frame is looked at (issue 22 §2). ``REV``'s
tree is exported to a temporary folder and run with this venv (``PYTHONPATH`` first), so both
sides share every installed package and differ only in sard's code. Each round runs every case
of both sides back to back, the order alternating between rounds; the table gives the median of
each side and the median of the per-round ratios (before / after: > 1 is faster now).

* ``run → READY``: ``python -m sard run`` against the fake autopilot (``lab`` profile, streaming
  from the start) with a video-file camera, timed from the exec to systemd's ``READY=1`` on a
  ``$NOTIFY_SOCKET`` of this script's own; the daemon is then stopped with SIGTERM.
* ``replay 5 frames``: ``python -m sard replay`` of a rendered 5-frame clip and its DJI .SRT,
  exec to exit (the report included).
* ``import daemon``: ``python -c "import sard.service.daemon"``, exec to exit.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from sard.logs import configure_logging
from sitl.autopilot import FakeAutopilot, free_udp_port
from sitl.scenario import Flight, Scenario
from sitl.scene import SceneRenderer, scene_from_dict, write_dji_srt, write_video

ROOT = Path(__file__).resolve().parents[1]
READY_TIMEOUT_S = 120.0


def _export(rev: str, dest: Path) -> Path:
    """``rev``'s tree (models and all) under ``dest``, as `git archive` writes it."""
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True,
                             check=True).stdout  # fmt: skip
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def _clip(tmp: Path) -> tuple[Path, Path]:
    raw = {
        "name": "startup",
        "flight": {"pattern": "orbit", "altitude_m": 15.0, "radius_m": 15.0, "speed_m_s": 3.0,
                   "climb_rate_m_s": 20.0},
        "scene": {"seed": 4, "width": 1920, "height": 1080},
        "person": [{"north_m": 0.0, "east_m": 0.0}],
    }  # fmt: skip
    clip = write_video(SceneRenderer(scene_from_dict(raw)), tmp / "clip.avi", 5.0, 5.5, fps=10.0)
    return clip.video, write_dji_srt(clip.poses, tmp / "clip.SRT", 10.0)


def _config(tmp: Path, video: Path, link_port: int) -> Path:
    path = tmp / "sard.toml"
    path.write_text(
        f"""[service]
state_dir = "{tmp / "state"}"
log_level = "warning"
[camera]
source = "{video}"
loop = true
[telemetry]
connect = "udpin://127.0.0.1:{link_port}"
require_gimbal = false
[alerts]
geocode = false
[health]
port = 0
""",
        "utf-8",
    )
    return path


def _env(tree: Path, notify: str | None = None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "SARD_MODEL")}
    env["PYTHONPATH"] = str(tree)
    if notify:
        env["NOTIFY_SOCKET"] = notify
    return env


def run_to_ready(tree: Path, config: Path, sock: socket.socket, address: str) -> float:
    """Seconds from the exec of ``sard run`` to its READY=1 (then SIGTERM and wait)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sard", "run", "--config", str(config)],
        cwd=tree, env=_env(tree, address), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        sock.settimeout(READY_TIMEOUT_S)
        while True:
            data = sock.recv(4096)
            if b"READY=1" in data.split(b"\n"):
                return time.perf_counter() - t0
    except TimeoutError:
        proc.kill()
        _, err = proc.communicate()
        reason = err.decode()[-500:]
        raise SystemExit(f"{tree}: no READY=1 in {READY_TIMEOUT_S:g} s: {reason}") from None
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=60)


def timed(tree: Path, argv: list[str]) -> float:
    """Seconds from exec to a successful exit of ``python argv`` in ``tree``."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, *argv], cwd=tree, env=_env(tree),
                          capture_output=True, timeout=600, check=False)  # fmt: skip
    if done.returncode:
        raise SystemExit(f"{tree}: {' '.join(argv)} exited {done.returncode}: "
                         f"{done.stderr.decode()[-500:]}")  # fmt: skip
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", required=True, help="the git revision to compare against")
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    configure_logging("warning", stream=sys.stderr)
    tmp = Path(tempfile.mkdtemp(prefix="sard-startup-"))
    trees = {"before": _export(args.before, tmp / "before"), "after": ROOT}
    video, srt = _clip(tmp)
    port = free_udp_port()
    config = _config(tmp, video, port)
    address = str(tmp / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    replay = ["-m", "sard", "replay", "--video", str(video), "--srt", str(srt),
              "--out", str(tmp / "out"), "--no-progress", "--no-annotate"]  # fmt: skip
    cases: dict[str, Callable[[Path], float]] = {
        "run → READY": lambda tree: run_to_ready(tree, config, sock, address),
        "replay 5 frames": lambda tree: timed(tree, replay),
        "import daemon": lambda tree: timed(tree, ["-c", "import sard.service.daemon"]),
    }
    wall: dict[tuple[str, str], list[float]] = {}
    scenario = Scenario(flight=Flight(altitude_m=20.0))
    with FakeAutopilot(f"udpout://127.0.0.1:{port}", scenario=scenario, gimbal=False):
        for r in range(args.rounds):
            sides = ["before", "after"] if r % 2 == 0 else ["after", "before"]
            for case, fn in cases.items():
                for side in sides:
                    wall.setdefault((case, side), []).append(fn(trees[side]))
    sock.close()
    print(f"{'case':<18} {'before s':>9} {'after s':>9} {'ratio':>7}   ({args.rounds} rounds, "
          f"before = {args.before})")  # fmt: skip
    for case in cases:
        b, a = wall[(case, "before")], wall[(case, "after")]
        ratio = statistics.median(x / y for x, y in zip(b, a, strict=True))
        print(f"{case:<18} {statistics.median(b):9.2f} {statistics.median(a):9.2f} {ratio:6.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
