"""The paper's offline loop, as its README describes it, for `replay_bench.py --reference`.

    TRAIN_PYTHON benchmarks/ultralytics_reference.py --model M.onnx --video V --srt S --out F.csv

Issue 22 §3 measures `sard replay` against the paper's `src/main_offline.py`: one thread reads
every frame with OpenCV, Ultralytics predicts on it (``YOLO(model)(frame, conf=…)``, its own
letterbox, ONNX Runtime and NMS), each box's centre is geolocated from the drone's position,
altitude and heading (ground sampling distance × pixel offset, flat ground, nadir), and the rows
are written as CSV at the end. This file is an independent re-implementation of that loop (the
paper's code is not vendored): the same library calls, in the same order, on the same model, so
the difference to `sard replay` is the pipeline and not the network. Run it with a Python that
has Ultralytics and onnxruntime (the training extra's); sard itself is never imported here.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
import time
from pathlib import Path

import cv2

_FIELD = re.compile(r"\[(\w+)\s*:\s*(-?[\d.]+)")
_EARTH_M = 6_378_137.0


def _srt(path: Path) -> list[dict[str, float]]:
    """One dict of the bracketed numeric fields per cue, in cue order."""
    cues = []
    for block in path.read_text("utf-8", errors="replace").split("\n\n"):
        fields = {k: float(v) for k, v in _FIELD.findall(block)}
        if "latitude" in fields:
            fields.setdefault("longitude", fields.get("longtitude", 0.0))
            cues.append(fields)
    return cues


def _locate(
    centre: tuple[float, float], size: tuple[int, int], cue: dict[str, float], hfov_deg: float
) -> tuple[float, float]:
    """Flat-ground nadir fix of pixel ``centre``: GSD × offset, turned by the heading."""
    (cx, cy), (w, h) = centre, size
    alt = cue.get("rel_alt", 15.0)
    gsd = 2.0 * alt * math.tan(math.radians(hfov_deg) / 2.0) / w
    right, up = (cx - w / 2.0) * gsd, (h / 2.0 - cy) * gsd
    yaw = math.radians(cue.get("drone_heading", 0.0))
    north = up * math.cos(yaw) - right * math.sin(yaw)
    east = up * math.sin(yaw) + right * math.cos(yaw)
    lat = cue["latitude"] + math.degrees(north / _EARTH_M)
    lon_m = _EARTH_M * math.cos(math.radians(cue["latitude"]))
    lon = cue["longitude"] + math.degrees(east / lon_m)
    return lat, lon


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--video", required=True, type=Path)
    ap.add_argument("--srt", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--imgsz", type=int, default=960)
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--hfov", type=float, default=76.0)
    args = ap.parse_args()
    from ultralytics import YOLO  # type: ignore[import-not-found,unused-ignore]  # timed, as in the paper

    t0 = time.perf_counter()
    cues = _srt(args.srt)
    model = YOLO(args.model, task="detect")
    cap = cv2.VideoCapture(str(args.video))
    rows: list[list[float]] = []
    frames = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        cue = cues[min(len(cues) - 1, frames)]  # one cue per frame (DJI's newer models)
        result = model(frame, conf=args.conf, imgsz=args.imgsz, verbose=False)[0]
        h, w = frame.shape[:2]
        for (x1, y1, x2, y2), score, cls in zip(
            result.boxes.xyxy.tolist(),
            result.boxes.conf.tolist(),
            result.boxes.cls.tolist(),
            strict=True,
        ):
            if int(cls) != 0:
                continue
            lat, lon = _locate(((x1 + x2) / 2.0, (y1 + y2) / 2.0), (w, h), cue, args.hfov)
            rows.append([frames, x1, y1, x2, y2, score, lat, lon])
        frames += 1
    cap.release()
    with args.out.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    print(json.dumps({"frames": frames, "persons": len(rows), "wall_s": time.perf_counter() - t0}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
