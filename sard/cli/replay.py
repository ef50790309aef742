"""`sard replay` — the offline mode: a recorded video and its flight log (DJI .SRT, CSV or JSONL)
through the same detect → geolocate → track core as the daemon, with CSVs and an HTML report."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from tqdm import tqdm

from sard.cli.args import add_config, config_of, finite
from sard.detect.detector import Detector
from sard.errors import EXIT_OK, UsageError
from sard.output import emit_json, emit_line, emit_table, emit_warning
from sard.replay.report import write_report
from sard.replay.run import nearest_error_m, probe_video, replay
from sard.replay.telemetry import read_flight_log
from sard.service.health import SCATTER_HINT
from sard.service.reports import where_fields
from sard.track import HELD_HINT


def _latlon(text: str) -> tuple[float, float]:
    try:
        lat_s, lon_s = text.split(",")
        lat, lon = float(lat_s), float(lon_s)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected LAT,LON, got {text!r}") from err
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"LAT,LON out of range: {text!r}")
    return lat, lon


def _pitch(text: str) -> float:
    value = finite(text)
    if not -90 <= value <= 30:
        raise argparse.ArgumentTypeError("gimbal pitch must be in [-90, 30] degrees")
    return value


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "replay", help="replay a recorded flight (video + DJI .SRT or log)", description=__doc__
    )
    p.add_argument("--video", type=Path, required=True, help="the video file (MP4, MOV, AVI…)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--srt", type=Path, help="DJI .SRT telemetry of the video")
    src.add_argument("--log", type=Path, help="CSV or JSONL telemetry (t, lat, lon, alt_m, …)")
    p.add_argument(
        "--truth",
        type=_latlon,
        action="append",
        default=[],
        metavar="LAT,LON",
        help="a person's true position (repeatable): errors per frame and track",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default: replay-<video name>)"
    )
    add_config(p, "sard TOML config (camera, detect…)")
    p.add_argument("--model", default=None, help="ONNX model (overrides [detect] model)")
    p.add_argument(
        "--gimbal-pitch",
        type=_pitch,
        default=-90.0,
        metavar="DEG",
        help="gimbal pitch when the log has none (default -90 = nadir)",
    )
    p.add_argument(
        "--time-offset",
        type=finite,
        default=0.0,
        metavar="S",
        help="log time = video time + S (default 0: the SRT's own timecodes)",
    )
    p.add_argument(
        "--heading-offset",
        type=finite,
        default=0.0,
        metavar="DEG",
        help="added to the log's heading and gimbal yaw (default 0): to try a correction when "
        "the report says the fixes disagree",
    )
    p.add_argument("--fps", type=finite, default=None, help="override the video's frame rate")
    p.add_argument("--no-annotate", action="store_true", help="do not write annotated frames")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    cfg = config_of(args)
    if args.model:
        cfg = cfg.model_copy(update={"detect": cfg.detect.model_copy(update={"model": args.model})})
    if args.fps is not None and not (math.isfinite(args.fps) and 0 < args.fps <= 1000):
        raise UsageError("--fps must be in (0, 1000]")
    info = probe_video(args.video, args.fps)
    flight = read_flight_log(args.srt or args.log)
    for w in flight.warnings[:20]:
        emit_warning(w)
    if len(flight.warnings) > 20:
        emit_warning(f"… {len(flight.warnings) - 20} more bad telemetry lines")
    detector = Detector.from_config(cfg.detect, frame_size=(info.width, info.height))
    out = args.out or Path(f"replay-{args.video.stem}")
    total = info.frames or None
    tqdm.monitor_interval = 0  # no tqdm monitor thread: the replay owns every thread it starts
    with tqdm(total=total, unit="frame", file=sys.stderr, disable=args.no_progress,
              desc="replay") as bar:  # fmt: skip
        res = replay(
            args.video, flight, out, cfg, detector,
            truth=args.truth, default_gimbal_pitch_deg=args.gimbal_pitch,
            time_offset_s=args.time_offset, heading_offset_deg=args.heading_offset,
            fps=args.fps,
            annotate_frames=not args.no_annotate, progress=bar.update,
        )  # fmt: skip
    report = write_report(res, args.video.name)
    command_s = time.perf_counter() - started  # config to report: the model's load included
    tracks = []
    for t in res.confirmed:
        pos = t.position
        if pos is None:
            continue
        tracks.append({
            "track": t.track_id, "hits": t.hits, "fixes": len(t.fixes),
            "lat": pos.lat_deg, "lon": pos.lon_deg, "sigma_m": pos.sigma_m,
            "error_m": nearest_error_m(pos.lat_deg, pos.lon_deg, args.truth),
            "chi2_per_dof": res.chi2_per_dof(t.track_id),
            "fixes_disagree": res.disagree(t.track_id),
        })  # fmt: skip
    held = [
        {"track": t.track_id, "hits": t.hits, "median_score": t.median_score,
         "confirmed": t.confirmed, **where_fields(t)}
        for t in res.held
    ]  # fmt: skip
    summary = {
        "video": str(args.video), "telemetry": flight.source, "telemetry_kind": flight.kind,
        "frames": res.frames_read, "frames_with_pose": res.frames_posed,
        "frames_without_pose": res.frames_without_pose, "bad_telemetry_lines": len(flight.warnings),
        "detections": res.detections, "fixes": res.fixes, "fps": res.fps,
        "fps_end_to_end": res.frames_read / command_s if command_s > 0 else 0.0,
        "detect_s": res.detect_s, "wall_s": res.wall_s, "command_s": command_s, "tracks": tracks,
        "held": held, "out": str(out), "report": str(report),
        "annotated_frames": [str(p) for p in res.annotated],
        "map_files": [str(p) for p in res.map_files],
        "heading_offset_deg": args.heading_offset, "time_offset_s": args.time_offset,
        "self_calibration": res.self_calibration,
        "operating_point": detector.point.as_dict(),
    }  # fmt: skip
    if args.json:
        emit_json(summary)
        return EXIT_OK
    emit_line(
        f"{res.frames_read} frames ({res.frames_posed} with telemetry), "
        f"{res.detections} detections, {res.fixes} fixes, {res.fps:.2f} frames/s in the loop, "
        f"{summary['fps_end_to_end']:.2f} end to end"
    )
    emit_table(tracks, ["track", "hits", "fixes", "lat", "lon", "sigma_m", "error_m"])
    for row in tracks:
        if row["fixes_disagree"]:
            emit_line(f"track {row['track']}: {SCATTER_HINT} (χ²/dof {row['chi2_per_dof']:.1f})")
    if held:
        ids = ", ".join(str(h["track"]) for h in held)
        emit_line(f"held (the hits to confirm, median score below track.min_median_score "
                  f"{cfg.track.min_median_score:g}): track {ids}; {HELD_HINT}")  # fmt: skip
    emit_line(f"operating point: {detector.point.describe()}")
    emit_line(f"report: {report}")
    emit_line(f"map files: {', '.join(str(p) for p in res.map_files)}")
    return EXIT_OK
