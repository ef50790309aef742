"""The offline replay: a video and its flight log through the daemon's per-frame core.

Three stages overlap: frames are decoded on a reader thread (bounded queue), detected on a
detector thread one frame ahead, and tracked on the calling thread in order, so decoding and
the per-frame core hide behind inference when a core is free. Each frame's video time
``t = index / fps`` picks the interpolated telemetry sample, which becomes a `CameraPose`
through the daemon's own `Geolocator` (datum and terrain, calibration biases; the log's gimbal
earth-framed); `FrameProcessor` does the rest: the same fixes, tracks and confirmations as
`sard run`. Frames outside the log's span are counted, not processed.
"""

from __future__ import annotations

import csv
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import structlog

from sard.alerts.annotate import Box, annotate
from sard.config import SardConfig
from sard.detect.detector import Detector, DetectResult
from sard.errors import InputError, RuntimeFailure
from sard.geo.engine import Geolocator
from sard.geo.fusion import Scatter
from sard.replay.exports import replay_export, write_map_files
from sard.replay.selfcal import SelfCalRows, fit_stationary
from sard.replay.telemetry import FlightLog, Sample
from sard.service.health import SCATTER_HINT
from sard.service.pipeline import CameraPose, FrameOutcome, FrameProcessor, track_scatter
from sard.track import GroundPoint, Track, ground_distance_m

log = structlog.get_logger("sard.replay")

Image = npt.NDArray[np.uint8]
QUEUE_FRAMES = 4
LOOKAHEAD = 1
"""Frames detected ahead of the one being tracked."""


@dataclass(frozen=True, slots=True)
class _Job:
    index: int
    t: float
    image: Image
    pose: CameraPose | None
    refusal: str | None
    future: Future[tuple[DetectResult, float]]
    zoom: float = 1.0
    sample: Sample | None = None


@dataclass(frozen=True, slots=True)
class VideoInfo:
    path: Path
    fps: float
    frames: int
    """From the container; 0 when it does not say."""
    width: int
    height: int

    @property
    def duration_s(self) -> float:
        return self.frames / self.fps if self.frames else math.inf


def probe_video(path: Path, fps: float | None = None) -> VideoInfo:
    """Open ``path`` once for its frame rate, frame count and size (`InputError` if unreadable)."""
    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: OpenCV cannot open this video")
        rate = fps or float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"{path}: the video does not say its frame rate; pass --fps")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        ok, frame = cap.read()
        if not ok or frame is None:
            raise InputError(f"{path}: no frame could be decoded")
        h, w = frame.shape[:2]
    finally:
        cap.release()
    return VideoInfo(path, rate, max(0, count), int(w), int(h))


@contextmanager
def decoded_frames(path: Path, depth: int = QUEUE_FRAMES) -> Iterator[Iterator[tuple[int, Image]]]:
    """Frames of ``path`` decoded on a reader thread; the thread is joined on exit."""
    q: queue.Queue[tuple[int, Image] | BaseException | None] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: tuple[int, Image] | BaseException | None) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def reader() -> None:
        cap = cv2.VideoCapture(str(path))
        try:
            i = 0
            while not stop.is_set():
                ok, frame = cap.read()
                if not ok or frame is None:
                    break
                if not put((i, np.asarray(frame, dtype=np.uint8))):
                    return
                i += 1
        except BaseException as err:  # handed to the consumer, which re-raises it
            put(err)
            return
        finally:
            cap.release()
        put(None)

    thread = threading.Thread(target=reader, name="replay-decode", daemon=True)
    thread.start()

    def items() -> Iterator[tuple[int, Image]]:
        while True:
            item = q.get()
            if item is None:
                return
            if isinstance(item, BaseException):
                raise RuntimeFailure(f"{path}: decoding failed: {item}") from item
            yield item

    try:
        yield items()
    finally:
        stop.set()
        thread.join(timeout=10)


def camera_pose(
    s: Sample,
    geolocator: Geolocator,
    default_gimbal_pitch_deg: float,
    heading_offset_deg: float = 0.0,
) -> CameraPose | str:
    """The camera pose of a telemetry sample, or why there is none.

    Through the daemon's own `Geolocator` (`sard.service.poses.camera_pose`): the height above
    ground from the sample's altitudes per ``[geo] datum`` and the geolocator's terrain provider,
    the calibration biases. The log's gimbal is earth-framed (DJI's gimbal angles are), its yaw
    from north, defaulting to the vehicle heading; a log without gimbal pitch uses
    ``default_gimbal_pitch_deg``. ``heading_offset_deg`` is added to the log's heading and gimbal
    yaw (a compass that reads off by a constant: to try a correction, or to plant an error).
    """
    amsl = geolocator.geo.datum == "amsl"
    if math.isnan(s.alt_amsl_m if amsl else s.alt_m):
        if amsl:
            return "no AMSL altitude in the log (datum = amsl)"
        return "no height above take-off in the log (rel_alt); try [geo] datum = amsl"
    alt = float(geolocator.height_above_ground(
        s.lat_deg, s.lon_deg, relative_alt_m=s.alt_m, amsl_alt_m=s.alt_amsl_m
    )[0])  # fmt: skip
    if math.isnan(alt):
        return f"no terrain elevation at {s.lat_deg:.6f}, {s.lon_deg:.6f} (datum = amsl)"
    heading = s.yaw_deg if not math.isnan(s.yaw_deg) else s.gimbal_yaw_deg
    if math.isnan(heading):
        return "no heading in the log"
    heading += heading_offset_deg
    cam_yaw = heading if math.isnan(s.gimbal_yaw_deg) else s.gimbal_yaw_deg + heading_offset_deg
    pitch = default_gimbal_pitch_deg if math.isnan(s.gimbal_pitch_deg) else s.gimbal_pitch_deg
    roll = 0.0 if math.isnan(s.gimbal_roll_deg) else s.gimbal_roll_deg
    orientation = geolocator.orientation_from_angles(
        heading,
        0.0 if math.isnan(s.pitch_deg) else s.pitch_deg,
        0.0 if math.isnan(s.roll_deg) else s.roll_deg,
        gimbal_pitch_deg=pitch,
        gimbal_yaw_deg=cam_yaw - heading,
        gimbal_roll_deg=roll,
        gimbal_frame="earth",
    )
    return CameraPose(s.t, s.lat_deg, s.lon_deg, alt, orientation, heading % 360, s.alt_amsl_m)


@dataclass(slots=True)
class ReplayResult:
    """What a replay produced (the files are in ``out_dir``)."""

    out_dir: Path
    video: VideoInfo
    frames_read: int = 0
    frames_posed: int = 0
    frames_without_pose: int = 0
    detections: int = 0
    fixes: int = 0
    wall_s: float = 0.0
    detect_s: float = 0.0
    confirmed: list[Track] = field(default_factory=list)
    held: list[Track] = field(default_factory=list)
    """Every track that had the hits but not the median score (`Tracker`), dropped ones too."""
    annotated: list[Path] = field(default_factory=list)
    path: list[tuple[float, float, float]] = field(default_factory=list)
    """(t, lat, lon) of the vehicle per processed frame."""
    fix_rows: list[dict[str, Any]] = field(default_factory=list)
    truth: list[tuple[float, float]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    scatter: dict[int, Scatter] = field(default_factory=dict)
    """The scatter test of each confirmed track's fixes about its fused fix, at the end."""
    map_files: list[Path] = field(default_factory=list)
    """persons.gpx, .kml and .geojson (`sard.replay.exports`)."""
    self_calibration: dict[str, Any] | None = None
    """`fit_stationary` on the stationary confirmed tracks (reported, never applied)."""

    def disagree(self, track_id: int) -> bool:
        """Whether the track's fixes scatter far beyond their 1-σ (`scatter_test`)."""
        s = self.scatter.get(track_id)
        return s is not None and s.disagree

    def chi2_per_dof(self, track_id: int) -> float:
        s = self.scatter.get(track_id)
        return s.ratio if s is not None else math.nan

    @property
    def fps(self) -> float:
        return self.frames_read / self.wall_s if self.wall_s > 0 else 0.0


def nearest_error_m(lat: float, lon: float, truth: Sequence[tuple[float, float]]) -> float:
    if not truth or not (math.isfinite(lat) and math.isfinite(lon)):
        return math.nan
    p = GroundPoint(lat, lon, np.eye(2), 0.0)
    return min(ground_distance_m(p, GroundPoint(a, b, np.eye(2), 0.0)) for a, b in truth)


DET_COLUMNS = ("frame", "t", "x1", "y1", "x2", "y2", "score", "track", "lat", "lon", "sigma_m",
               "status", "error_m")  # fmt: skip
TRACK_COLUMNS = ("track", "confirmed", "held", "hits", "first_seen", "last_seen",
                 "median_score", "n_fixes", "lat", "lon", "sigma_m", "error_m", "chi2_per_dof",
                 "fixes_disagree")  # fmt: skip


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.8g}"
    return v


def replay(
    video: Path,
    flight: FlightLog,
    out_dir: Path,
    cfg: SardConfig,
    detector: Detector,
    *,
    truth: Sequence[tuple[float, float]] = (),
    default_gimbal_pitch_deg: float = -90.0,
    time_offset_s: float = 0.0,
    heading_offset_deg: float = 0.0,
    fps: float | None = None,
    annotate_frames: bool = True,
    progress: Callable[[int], None] | None = None,
) -> ReplayResult:
    """Replay ``video`` against ``flight`` (log time = video time + ``time_offset_s``; heading
    = the log's + ``heading_offset_deg``)."""
    info = probe_video(video, fps)
    lo, hi = flight.t_first - time_offset_s, flight.t_end - time_offset_s
    if hi < 0 or lo > info.duration_s:
        raise InputError(
            f"no overlap between the video ({video.name}: 0–{info.duration_s:.2f} s) and the "
            f"telemetry ({Path(flight.source).name}: {flight.t_first:.2f}–{flight.t_end:.2f} s"
            f"{f', offset {time_offset_s:g} s' if time_offset_s else ''})"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    frames_dir = out_dir / "frames"
    proc = FrameProcessor(cfg)
    rows = SelfCalRows(cfg.geo.anchor, cfg.geo.center_height_m)
    res = ReplayResult(out_dir, info, truth=list(truth), warnings=list(flight.warnings))
    t_wall = time.perf_counter()

    def timed_detect(image: Image, alt_m: float | None, hfov: float) -> tuple[DetectResult, float]:
        d0 = time.perf_counter()
        found = detector.detect(image, alt_m=alt_m, hfov_deg=hfov)
        return found, time.perf_counter() - d0

    def finish(job: _Job) -> None:
        found, spent = job.future.result()
        res.detect_s += spent
        h, w = job.image.shape[:2]
        out = proc.process(job.t, width=w, height=h, detections=found.detections,
                           pose=job.pose, refusal=job.refusal, zoom=job.zoom)  # fmt: skip
        _write_detections(writer, res, job.index, out)
        res.held += out.update.newly_held
        rows.add_frame(job.sample, out, default_gimbal_pitch_deg=default_gimbal_pitch_deg,
                       heading_offset_deg=heading_offset_deg,
                       intrinsics=proc.intrinsics(w, h, job.zoom))  # fmt: skip
        if annotate_frames:
            for track in out.update.newly_confirmed:
                fx = float(proc.intrinsics(w, h, job.zoom).fx[0])
                res.annotated.append(
                    _annotate(frames_dir, job.index, job.image, out, track, pose=job.pose, fx=fx)
                )
        if progress:
            progress(1)

    with (
        (out_dir / "detections.csv").open("w", newline="", encoding="utf-8") as det_fh,
        decoded_frames(video) as frames,
        ThreadPoolExecutor(1, thread_name_prefix="replay-detect") as pool,
    ):
        writer = csv.writer(det_fh)
        writer.writerow(DET_COLUMNS)
        pending: deque[_Job] = deque()
        for index, image in frames:
            res.frames_read += 1
            t = index / info.fps
            sample = flight.at(t + time_offset_s)
            if sample is None:
                res.frames_without_pose += 1
                if progress:
                    progress(1)
                continue
            pose = camera_pose(
                sample, proc.geolocator, default_gimbal_pitch_deg, heading_offset_deg
            )
            cam = None if isinstance(pose, str) else pose
            zoom = flight.zoom(sample)
            hfov = float(proc.intrinsics(info.width, info.height, zoom).hfov_deg[0])
            future = pool.submit(timed_detect, image, cam.alt_m if cam else None, hfov)
            pending.append(_Job(index, t, image, cam, pose if isinstance(pose, str) else None,
                                future, zoom, sample))  # fmt: skip
            res.frames_posed += 1
            res.path.append((t, sample.lat_deg, sample.lon_deg))
            # Frame k is tracked while frame k+1 is being detected: the per-frame core and
            # the CSV rows hide behind inference, and tracking still sees frames in order.
            while len(pending) > LOOKAHEAD:
                finish(pending.popleft())
        while pending:
            finish(pending.popleft())
    res.wall_s = time.perf_counter() - t_wall
    if res.frames_posed == 0:
        raise InputError(
            f"no overlap between the video frames ({res.frames_read} read) and the telemetry "
            f"({flight.t_first:.2f}–{flight.t_end:.2f} s)"
        )
    res.confirmed = [t for t in proc.tracker.tracks if t.confirmed]
    for track in res.confirmed:
        scatter = track_scatter(track, cfg.geo.sigma_gps_m)
        if scatter is not None:
            res.scatter[track.track_id] = scatter
    alive = {t.track_id for t in proc.tracker.tracks}
    gone = [t for t in res.held if t.track_id not in alive]  # held, then dropped: kept here
    _write_tracks(out_dir / "tracks.csv", sorted([*proc.tracker.tracks, *gone],
                                                 key=lambda t: t.track_id), res)  # fmt: skip
    res.map_files = write_map_files(out_dir, replay_export(video.name, res.confirmed, res.path))
    height = cfg.geo.center_height_m if cfg.geo.anchor == "center" else 0.0
    res.self_calibration = fit_stationary(
        rows, [k.track_id for k in res.confirmed], proc.geolocator.calibration, height
    )
    disagreeing = [k.track_id for k in res.confirmed if res.disagree(k.track_id)]
    if disagreeing:
        log.warning("replay_fixes_disagree", tracks=disagreeing, hint=SCATTER_HINT)
    log.info("replay_done", frames=res.frames_read, posed=res.frames_posed,
             confirmed=len(res.confirmed), held=len(res.held), fps=round(res.fps, 2))  # fmt: skip
    return res


def _write_detections(writer: Any, res: ReplayResult, index: int, out: FrameOutcome) -> None:
    fixes = out.fixes
    status = fixes.status_text() if fixes is not None else None
    for i, d in enumerate(out.detections):
        res.detections += 1
        lat = lon = sigma = math.nan
        st = out.refusal or "no pose"
        if fixes is not None and status is not None:
            st = status[i]
            if fixes.ok[i]:
                lat, lon = float(fixes.est_lat[i]), float(fixes.est_lon[i])
                sigma = float(fixes.sigma_m[i])
                res.fixes += 1
                res.fix_rows.append({"t": out.t, "lat": lat, "lon": lon, "sigma_m": sigma,
                                     "track": out.update.track_ids[i]})  # fmt: skip
        err = nearest_error_m(lat, lon, res.truth)
        writer.writerow([_fmt(v) for v in (
            index, out.t, *(float(x) for x in d.box), float(d.score), out.update.track_ids[i],
            lat, lon, sigma, st, err,
        )])  # fmt: skip


def _write_tracks(path: Path, tracks: Sequence[Track], res: ReplayResult) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(TRACK_COLUMNS)
        for t in tracks:
            p = t.position
            lat, lon = (p.lat_deg, p.lon_deg) if p else (math.nan, math.nan)
            sigma = p.sigma_m if p else math.nan
            w.writerow([_fmt(v) for v in (
                t.track_id, int(t.confirmed), int(t.held), t.hits, t.first_seen, t.last_seen,
                t.median_score,
                len(t.fixes), lat, lon, sigma, nearest_error_m(lat, lon, res.truth),
                res.chi2_per_dof(t.track_id), int(res.disagree(t.track_id)),
            )])  # fmt: skip


def _annotate(folder: Path, index: int, image: Image, out: FrameOutcome, track: Track, *,
              pose: CameraPose | None, fx: float) -> Path:  # fmt: skip
    """Write the frame that confirmed ``track``, its box in red, with its fix and 1-σ circle."""
    folder.mkdir(parents=True, exist_ok=True)
    boxes = [Box(*d.box, score=d.score, track_id=out.update.track_ids[i])
             for i, d in enumerate(out.detections)]  # fmt: skip
    p = track.position
    text = f"track {track.track_id}: no fix"
    if p is not None:
        text = f"track {track.track_id}: {p.lat_deg:.6f}, {p.lon_deg:.6f} ±{p.sigma_m:.1f} m"
    gsd = None
    fixes = out.fixes
    if fixes is not None and pose is not None:
        idx = [i for i, tid in enumerate(out.update.track_ids) if tid == track.track_id]
        if idx and fixes.ok[idx[0]]:
            k = idx[0]
            slant = math.sqrt(fixes.north_m[k] ** 2 + fixes.east_m[k] ** 2 + pose.alt_m**2)
            gsd = float(slant / fx)  # metres per pixel at the target
    up = None if pose is None else float(pose.orientation.heading_deg[0])
    img = annotate(image, boxes, target_track_id=track.track_id, fix_text=text,
                   sigma_m=p.sigma_m if p else 0.0, gsd_m=gsd, image_up_deg=up)  # fmt: skip
    path = folder / f"track{track.track_id:03d}_frame{index:06d}.jpg"
    if not cv2.imwrite(str(path), img):
        raise RuntimeFailure(f"{path}: cannot write the annotated frame")
    return path
