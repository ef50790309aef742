"""Replay throughput: `sard replay`'s loop versus the detector alone and a plain sequential loop.

    nice -n 19 .venv/bin/python benchmarks/replay_bench.py [--frames 40] [--size 1920x1080]

One rendered clip (an orbit at 15 m around three standing persons, MJPG AVI + DJI SRT). Three
ways over the same frames, interleaved for ``--rounds`` rounds (best round of each reported):

* ``detector alone``: the frames already decoded in memory, ``Detector.detect`` per frame;
* ``read + detect``: the detector alone *on the clip*: ``VideoCapture.read`` → ``detect``, one
  thread (the least any tool must do to look at every frame of the video);
* ``replay``: `sard.replay.run.replay` (decode thread, detect, `FrameProcessor` geolocate +
  track, detections.csv, annotated frames) — the report's figures are not included;
* ``sequential``: one thread: ``VideoCapture.read`` → ``detect`` → ``FrameProcessor.geolocate``;
* ``sard replay, exec→exit``: the command itself in a child process (``python -m sard replay
  --no-annotate``), frames ÷ the seconds from exec to exit — interpreter start-up, imports,
  model load and warm-up, the report's figures: the end-to-end figure a user sees;
* ``decode alone`` and ``core alone`` (``FrameProcessor.process``: geolocate + track + fuse, on
  the detections found beforehand): what the replay adds to the detector.

The overhead of the replay over the detector alone is ``1 − fps_replay / fps_detector``, printed
against both detector rows.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2

from sard.config import parse_config
from sard.detect.detector import Detector
from sard.logs import configure_logging
from sard.replay.run import camera_pose, replay
from sard.replay.telemetry import read_flight_log
from sard.service.pipeline import FrameProcessor
from sitl.scene import SceneRenderer, scene_from_dict, write_dji_srt, write_video

ROOT = Path(__file__).resolve().parents[1]


def _read(video: Path) -> Iterator[Any]:
    """Every frame of ``video`` with a plain ``VideoCapture`` loop on the calling thread."""
    cap = cv2.VideoCapture(str(video))
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield frame
    finally:
        cap.release()


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the end-to-end command's)."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT.parent / "shared/models/yolox_nano_coco_dyn.onnx"))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="1920x1080")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="onnxruntime threads ([detect])")
    ap.add_argument("--imgsz", type=int, default=None, help="model input size ([detect])")
    ap.add_argument(
        "--reference",
        metavar="PYTHON",
        default=None,
        help="also time the paper's loop (ultralytics_reference.py) with this Python",
    )
    args = ap.parse_args()
    configure_logging("warning", stream=sys.stderr)
    w, h = (int(x) for x in args.size.split("x"))
    fps = 10.0
    raw = {
        "name": "bench",
        "flight": {"pattern": "orbit", "altitude_m": 15.0, "radius_m": 15.0, "speed_m_s": 3.0,
                   "climb_rate_m_s": 20.0},
        "scene": {"seed": 4, "width": w, "height": h},
        "person": [{"north_m": 0.0, "east_m": 0.0}, {"north_m": 2.5, "east_m": -1.5},
                   {"north_m": -2.0, "east_m": 2.0, "pose": "sitting"}],
    }  # fmt: skip
    tmp = Path(tempfile.mkdtemp(prefix="sard-replay-bench-"))
    r = SceneRenderer(scene_from_dict(raw))
    clip = write_video(r, tmp / "clip.avi", 5.0, 5.0 + args.frames / fps, fps=fps)
    srt = write_dji_srt(clip.poses, tmp / "clip.SRT", fps)
    flight = read_flight_log(srt)
    detect: dict[str, Any] = {"threads": args.threads, "input_size": args.imgsz}
    if args.reference:  # the reference runs one full-frame pass at a fixed threshold
        detect |= {"tiling": "off", "conf": 0.25}
    detect = {k: v for k, v in detect.items() if v is not None}
    cfg = parse_config({"detect": detect})
    det = Detector.from_config(cfg.detect.model_copy(update={"model": args.model}))
    frames = list(_read(clip.video))
    n = len(frames)
    hfov = cfg.camera.hfov_deg

    def detector_alone() -> int:
        for f in frames:
            det.detect(f, alt_m=15.0, hfov_deg=hfov)
        return n

    def read_detect() -> int:
        i = 0
        for f in _read(clip.video):
            det.detect(f, alt_m=15.0, hfov_deg=hfov)
            i += 1
        return i

    def full_replay() -> int:
        return replay(clip.video, flight, tmp / "out", cfg, det).frames_read

    def sequential() -> int:
        proc = FrameProcessor(cfg)
        i = 0
        for f in _read(clip.video):
            s = flight.at(i / fps)
            assert s is not None
            pose = camera_pose(s, proc.geolocator, -90.0)
            assert not isinstance(pose, str)
            found = det.detect(f, alt_m=pose.alt_m, hfov_deg=hfov)
            if found.detections:
                proc.geolocate(found.detections, pose, f.shape[1], f.shape[0])
            i += 1
        return i

    poses = []
    geolocator = FrameProcessor(cfg).geolocator
    for i in range(n):
        s = flight.at(i / fps)
        assert s is not None
        p = camera_pose(s, geolocator, -90.0)
        assert not isinstance(p, str)
        poses.append(p)
    dets = [det.detect(f, alt_m=15.0, hfov_deg=hfov).detections for f in frames]

    def core_alone() -> int:
        proc = FrameProcessor(cfg)
        for i, (p, d) in enumerate(zip(poses, dets, strict=True)):
            proc.process(i / fps, width=w, height=h, detections=d, pose=p)
        return n

    def decode_alone() -> int:
        return sum(1 for _ in _read(clip.video))

    command = [sys.executable, "-m", "sard", "replay", "--video", str(clip.video), "--srt",
               str(srt), "--model", args.model, "--out", str(tmp / "cli"), "--no-progress",
               "--no-annotate", "--json"]  # fmt: skip
    if detect:  # JSON numbers and plain strings are TOML values too
        toml = "".join(f"{k} = {json.dumps(v)}\n" for k, v in detect.items())
        (tmp / "bench.toml").write_text("[detect]\n" + toml, "utf-8")
        command += ["--config", str(tmp / "bench.toml")]
    reference = [args.reference or "", str(ROOT / "benchmarks/ultralytics_reference.py"),
                 "--model", str(Path(args.model).resolve()), "--video", str(clip.video),
                 "--srt", str(srt),
                 "--out", str(tmp / "reference.csv"), "--conf", str(cfg.detect.conf),
                 "--imgsz", str(cfg.detect.input_size or det.input_size),
                 "--hfov", str(hfov)]  # fmt: skip

    def paper_loop() -> int:
        env = os.environ | {"YOLO_OFFLINE": "1", "YOLO_CONFIG_DIR": str(tmp / "yolo")}
        subprocess.run(reference, check=True, capture_output=True, cwd=tmp, env=env, timeout=900)
        return n

    def end_to_end() -> int:
        subprocess.run(command, check=True, capture_output=True, cwd=ROOT, timeout=600)
        return n

    modes = {"detector alone": detector_alone, "read + detect": read_detect,
             "replay": full_replay, "sard replay, exec→exit": end_to_end,
             "sequential": sequential,
             "decode alone": decode_alone, "core alone": core_alone}  # fmt: skip
    if args.reference:
        modes["paper loop, exec→exit"] = paper_loop
    wall: dict[str, list[float]] = {k: [] for k in modes}
    cpu: dict[str, list[float]] = {k: [] for k in modes}
    for _ in range(args.rounds):
        for name, fn in modes.items():
            w0, c0 = time.perf_counter(), _cpu_s()
            count = fn()
            wall[name].append(count / (time.perf_counter() - w0))
            cpu[name].append(1e3 * (_cpu_s() - c0) / count)
    print(f"clip: {n} frames {w}x{h}, model {Path(args.model).name}, {os.cpu_count()} CPUs, "
          f"{cfg.detect.threads} onnxruntime threads, "
          f"median of {args.rounds} interleaved rounds")  # fmt: skip
    med = {k: statistics.median(v) for k, v in wall.items()}
    mcpu = {k: statistics.median(v) for k, v in cpu.items()}
    for k in modes:
        print(f"  {k:24s} {med[k]:6.2f} frames/s wall   {mcpu[k]:7.1f} CPU-ms/frame")
    d, rp, sq = med["detector alone"], med["replay"], med["sequential"]
    print(f"  wall: replay / detector alone = {rp / d:.3f} (overhead {100 * (1 - rp / d):+.1f} %)")
    rd = med["read + detect"]
    print(
        f"  wall: replay / read + detect  = {rp / rd:.3f} (overhead {100 * (1 - rp / rd):+.1f} %)"
    )
    print(f"  wall: replay / sequential     = {rp / sq:.3f}")
    e2e = med["sard replay, exec→exit"]
    print(f"  wall: end to end / replay loop = {e2e / rp:.3f} ({n} frames: the fixed start-up "
          "cost spread over the clip)")  # fmt: skip
    if args.reference:
        ref = med["paper loop, exec→exit"]
        print(f"  wall: sard replay / paper loop, both exec→exit = {e2e / ref:.3f}; "
              f"replay loop / paper loop = {rp / ref:.3f}")  # fmt: skip
    dc, rc = mcpu["detector alone"], mcpu["replay"]
    print(f"  CPU:  replay / detector alone = {rc / dc:.3f} (decode + geolocate + track + CSV)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
