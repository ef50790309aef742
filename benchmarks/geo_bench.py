"""Fixes per second of `sard.geo.ground_fix`, vectorised, `paper` and `camera` side by side.

    .venv/bin/python benchmarks/geo_bench.py [--n 100000] [--repeat 5]

Each timing covers the whole fix: validation, ray cast (or the paper's formula), the 2×2
covariance and sigma, and the conversion to WGS84 latitude/longitude. The orientation
(angles → matrices, or quaternions → matrices) is timed separately. Best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from sard.geo import (
    Intrinsics,
    ground_fix,
    matrix_quaternion,
    orientation_from_angles,
    orientation_from_quaternions,
)


def _best(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100_000, help="fixes per call")
    parser.add_argument("--repeat", type=int, default=5, help="timings per case (best is kept)")
    args = parser.parse_args()
    n = args.n
    rng = np.random.default_rng(0)
    lat = 50.29 + rng.normal(0, 1e-3, n)
    lon = 18.67 + rng.normal(0, 1e-3, n)
    alt = rng.uniform(10, 120, n)
    yaw = rng.uniform(0, 360, n)
    gp = rng.uniform(-90, -30, n)
    u = rng.uniform(0, 1920, n)
    v = rng.uniform(0, 1080, n)
    ins = Intrinsics.from_fov(1920, 1080, 76.0, 49.0)
    orient = orientation_from_angles(yaw, gimbal_pitch_deg=gp)
    quats = matrix_quaternion(orient.matrix)

    cases: dict[str, Callable[[], object]] = {
        "paper  ground_fix": lambda: ground_fix(
            lat, lon, alt, u, v, orientation=orient, intrinsics=ins, method="paper"
        ),
        "camera ground_fix": lambda: ground_fix(
            lat, lon, alt, u, v, orientation=orient, intrinsics=ins, method="camera"
        ),
        "orientation_from_angles": lambda: orientation_from_angles(yaw, gimbal_pitch_deg=gp),
        "orientation_from_quaternions": lambda: orientation_from_quaternions(quats),
    }
    print(f"sard.geo benchmark: N = {n:,} fixes per call, best of {args.repeat}")
    rates = {}
    for name, fn in cases.items():
        fn()  # warm-up
        t = _best(fn, args.repeat)
        rates[name] = n / t
        print(
            f"  {name:<30} {t * 1e3:8.1f} ms   {n / t:>12,.0f} per s   {t / n * 1e6:6.2f} µs each"
        )
    ratio = rates["paper  ground_fix"] / rates["camera ground_fix"]
    print(f"  paper / camera speed ratio: {ratio:.2f}")
    goal = 100_000
    for name in ("paper  ground_fix", "camera ground_fix"):
        verdict = "meets" if rates[name] >= goal else "MISSES"
        print(f"  {name.strip()}: {verdict} the {goal:,} fixes/s goal")


if __name__ == "__main__":
    main()
