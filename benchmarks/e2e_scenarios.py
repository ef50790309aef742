"""End-to-end figures per scenario: detections, fix errors and frame → STATUSTEXT latency.

Runs `sard demo` (fake autopilot + scene camera + the real service + webhook receiver, on
loopback) on variants of `sitl/scenarios/demo.toml` — altitude × gimbal pitch × pose — and
prints one row each: whether the person was confirmed and alerted, the single-frame and fused
fix errors (m), and the latency from a frame's capture to its STATUSTEXT's first chunk at the
autopilot (median, p95) next to the mean inference time of the same run.

    nice -n 10 .venv/bin/python benchmarks/e2e_scenarios.py [--linger 20] [--scale 0.5]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import tomlkit

from sard.config import parse_config
from sard.logs import configure_logging
from sitl.demo import SCENARIOS, run_demo

VARIANTS = [
    (15.0, -45.0, "standing"),
    (25.0, -45.0, "standing"),
    (15.0, -60.0, "standing"),
    (15.0, -45.0, "sitting"),
    (15.0, -45.0, "lying"),
    (20.0, -90.0, "standing"),
]


def variant(base: dict[str, Any], alt: float, pitch: float, pose: str, out: Path) -> Path:
    """A copy of the demo scenario at this altitude, gimbal pitch and pose."""
    doc = tomllib.loads(tomlkit.dumps(base))
    doc["name"] = f"demo-{alt:.0f}m-{-pitch:.0f}deg-{pose}"
    doc["flight"]["altitude_m"] = alt
    doc["flight"]["gimbal_pitch_deg"] = pitch
    # keep the person where the boresight meets the ground (under the drone at nadir); the
    # drone hovers `center_north_m` out from home (clear of the launch gate)
    ahead = 0.0 if pitch <= -89 else alt / abs(math.tan(math.radians(pitch)))
    north = float(doc["flight"].get("center_north_m", 0.0)) + ahead
    for person in doc["person"]:
        person["pose"] = pose
        person["north_m"] = north
    path = out / f"{doc['name']}.toml"
    path.write_text(tomlkit.dumps(doc), encoding="utf-8")
    return path


def pct(values: list[float], q: float) -> float:
    """The q-quantile (nearest rank); NaN for no values."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


async def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--linger", type=float, default=20.0, help="seconds to keep running after the alert"
    )
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--deadline", type=float, default=60.0)
    args = ap.parse_args()
    configure_logging("warning", stream=sys.stderr)
    base = tomllib.loads((SCENARIOS / "demo.toml").read_text(encoding="utf-8"))
    cfg = parse_config({"alerts": {"geocode": False}, "mavlink": {"statustext_interval_s": 1.0}})
    print(
        "| altitude | pitch | pose | confirmed | alerted | per-frame error median / p95 (m) "
        "| fused error (m) | STATUSTEXT latency median / p95 (ms) | mean inference (ms) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for alt, pitch, pose in VARIANTS:
            path = variant(base, alt, pitch, pose, Path(tmp))
            s = await run_demo(
                str(path),
                workdir=Path(tmp) / path.stem,
                deadline_s=args.deadline,
                scale=args.scale,
                base=cfg,
                linger_s=args.linger,
            )
            fused = min((t.error_m for t in s.tracks), default=float("nan"))
            lat = [1000 * x for x in s.statustext_latency_s]
            inf = 1000 * s.inference_mean_s if s.inference_mean_s else float("nan")
            err, lat_ms = s.per_frame_error_m, lat
            print(
                f"| {alt:.0f} m | {pitch:.0f}° | {pose} | {len(s.tracks)} | {s.alerts_delivered} "
                f"| {pct(err, 0.5):.2f} / {pct(err, 0.95):.2f} | {fused:.2f} "
                f"| {pct(lat_ms, 0.5):.0f} / {pct(lat_ms, 0.95):.0f} | {inf:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    asyncio.run(main())
