"""How many planted persons YOLOX-nano finds in rendered scenes: altitude × gimbal pitch × pose.

    nice -n 19 .venv/bin/python benchmarks/scene_detectability.py [--model M] [--json OUT]

For each cell a hover at the altitude, heading 0° and 135° (two backgrounds), six persons of
one pose planted where the image points (¼, ½, ¾ of the width) × (0.3, 0.7 of the height)
meet the ground, plus a bag, a rock and a person-shaped shadow. Frames are 1920×1080 with
the default camera (76°×49°). A planted person is found when a detection at conf ≥ 0.25
overlaps its drawn box with IoU ≥ 0.3 (one-to-one, best first); unmatched detections are false
positives. Two detector settings: the default ``[detect]`` (``tiling = auto``) and a fixed
``2x3`` grid (+ the full-frame pass). Matched detections are geolocated with
`FrameProcessor` (box bottom-centre) and their error to the planted point is reported.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sard.config import parse_config
from sard.detect.detector import Detector, Settings
from sard.geo.frames import orientation_from_angles
from sard.logs import configure_logging
from sard.service.pipeline import CameraPose, FrameProcessor
from sard.track import GroundPoint, ground_distance_m, iou
from sitl.scenario import pose_at_time
from sitl.scene import SceneCamera, SceneRenderer, View, camera_axes, scene_from_dict
from sitl.scene.ground import make_ground

ROOT = Path(__file__).resolve().parents[1]

ALTS = (15.0, 20.0, 25.0, 30.0)
PITCHES = (-45.0, -60.0, -90.0)
POSES = ("standing", "sitting", "lying")
HEADINGS = (0.0, 135.0)
SPOTS = [(fx, fy) for fy in (0.3, 0.7) for fx in (0.25, 0.5, 0.75)]


def cell_scene(
    alt: float, pitch: float, pose: str, heading: float, cam: SceneCamera
) -> dict[str, Any]:
    view = View(cam, np.array([0.0, 0.0, -alt]), camera_axes(heading, pitch))
    persons, distractors = [], []
    for k, (fx, fy) in enumerate(SPOTS):
        g = view.ground_point(fx * cam.width, fy * cam.height)
        assert g is not None
        persons.append({"north_m": g[0], "east_m": g[1], "pose": pose,
                        "heading_deg": (heading + 60.0 * k) % 360})  # fmt: skip
    for kind, (fx, fy) in zip(("bag", "rock", "shadow"), ((0.4, 0.5), (0.62, 0.45), (0.1, 0.5)),
                              strict=True):  # fmt: skip
        g = view.ground_point(fx * cam.width, fy * cam.height)
        assert g is not None
        distractors.append({"north_m": g[0], "east_m": g[1], "kind": kind,
                            "size_m": 1.7 if kind == "shadow" else 0.5})  # fmt: skip
    return {
        "name": f"{alt:g}m{pitch:g}{pose}",
        "flight": {"pattern": "hover", "altitude_m": alt, "gimbal_pitch_deg": pitch,
                   "heading_deg": heading, "climb_rate_m_s": 20.0},
        "scene": {"seed": int(heading) + len(pose)},
        "person": persons,
        "distractor": distractors,
    }  # fmt: skip


def match(dets: list[Any], truths: list[Any]) -> tuple[list[tuple[int, int]], int]:
    pairs = sorted(
        ((iou(d.box, t.box), i, j) for i, d in enumerate(dets) for j, t in enumerate(truths)
         if t.box is not None),
        reverse=True,
    )  # fmt: skip
    used_d: set[int] = set()
    used_t: set[int] = set()
    out = []
    for v, i, j in pairs:
        if v < 0.3 or i in used_d or j in used_t:
            continue
        used_d.add(i)
        used_t.add(j)
        out.append((i, j))
    return out, len(dets) - len(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT.parent / "shared/models/yolox_nano_coco_dyn.onnx"))
    ap.add_argument("--json", type=Path, help="write the cells as JSON here")
    ap.add_argument("--quick", action="store_true", help="one heading, the auto setting only")
    args = ap.parse_args()
    configure_logging("warning", stream=sys.stderr)
    cfg = parse_config({"camera": {"width": 1920, "height": 1080}})
    modes = {"auto": Settings.from_config(cfg.detect)}
    if not args.quick:
        modes["2x3"] = Settings.from_config(cfg.detect.model_copy(update={"tiling": "2x3"}))
    det = Detector.load(args.model, threads=cfg.detect.threads)
    cam = SceneCamera(1920, 1080, cfg.camera.hfov_deg, cfg.camera.vfov_deg)
    ground = make_ground(11, 110.0, 0.03, 4096)
    proc = FrameProcessor(cfg)
    cells = []
    t_start = time.perf_counter()
    for alt in ALTS:
        for pitch in PITCHES:
            for pose in POSES:
                cell: dict[str, Any] = {"alt_m": alt, "pitch_deg": pitch, "pose": pose,
                                        "planted": 0}  # fmt: skip
                for mode in modes:
                    cell[mode] = {"found": 0, "fp": 0, "err": []}
                for heading in HEADINGS[:1] if args.quick else HEADINGS:
                    spec = scene_from_dict(cell_scene(alt, pitch, pose, heading, cam))
                    frame = SceneRenderer(spec, ground=ground).render(10.0)
                    truths = [p for p in frame.persons if p.in_view and p.box is not None]
                    cell["planted"] += len(truths)
                    pose_t = pose_at_time(spec.scenario, 10.0)
                    cpose = CameraPose(10.0, pose_t.lat_deg, pose_t.lon_deg, alt,
                                       orientation_from_angles(heading, gimbal_pitch_deg=pitch),
                                       heading)  # fmt: skip
                    for mode, st in modes.items():
                        det.settings = st
                        res = det.detect(frame.image, alt_m=alt, hfov_deg=cam.hfov_deg)
                        pairs, fp = match(res.detections, truths)
                        cell[mode]["found"] += len(pairs)
                        cell[mode]["fp"] += fp
                        if pairs:
                            fixes = proc.geolocate([res.detections[i] for i, _ in pairs], cpose,
                                                   cam.width, cam.height)  # fmt: skip
                            for k, (_, j) in enumerate(pairs):
                                if fixes.ok[k]:
                                    a = GroundPoint(
                                        float(fixes.est_lat[k]),
                                        float(fixes.est_lon[k]),
                                        np.eye(2),
                                        0.0,
                                    )
                                    b = GroundPoint(truths[j].lat_deg, truths[j].lon_deg,
                                                    np.eye(2), 0.0)  # fmt: skip
                                    cell[mode]["err"].append(ground_distance_m(a, b))
                cells.append(cell)
                print(f"{alt:4g} m {pitch:5g}° {pose:8s} planted {cell['planted']:2d} "
                      + "  ".join(f"{m}: {cell[m]['found']:2d} fp {cell[m]['fp']}" for m in modes),
                      file=sys.stderr, flush=True)  # fmt: skip
    elapsed = time.perf_counter() - t_start
    print(f"\n{len(cells)} cells in {elapsed:.0f} s; model {Path(args.model).name}, conf 0.25\n")
    head = "| altitude | gimbal | pose | planted | " + " | ".join(
        f"found ({m}) | FP ({m}) | median fix error ({m}) m" for m in modes) + " |"  # fmt: skip
    print(head)
    print("|" + "---|" * (4 + 3 * len(modes)))
    for c in cells:
        parts = []
        for m in modes:
            err = c[m]["err"]
            med = f"{float(np.median(err)):.2f}" if err else "–"
            parts += [f"{c[m]['found']}/{c['planted']}", str(c[m]["fp"]), med]
        print(f"| {c['alt_m']:g} m | {c['pitch_deg']:g}° | {c['pose']} | {c['planted']} | "
              + " | ".join(parts) + " |")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(cells, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
