"""A rendered clip on disk: the video, a JSONL sidecar of true poses, and a DJI-style .SRT.

``write_video`` renders frames ``t0, t0 + 1/fps, …`` and writes them with `cv2.VideoWriter`
(MJPG in ``.avi``, mp4v in ``.mp4``) or as numbered JPEGs into a folder (``path`` without a
suffix); the sidecar ``<path>.truth.jsonl`` has one object per frame: ``frame``, ``t`` (scenario
seconds), the `TruePose` fields, and ``persons`` (index, lat/lon, feet pixel, box, in_view).
``write_dji_srt`` writes the same poses as the DJI .SRT that `sard replay` reads (one cue per
frame, the M30/M3E-style gimbal angles ``gb_yaw``/``gb_pitch``/``gb_roll``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from datetime import datetime, timedelta
from pathlib import Path

import cv2

from sitl.scenario import TruePose
from sitl.scene.render import RenderedFrame, SceneRenderer


@dataclass(frozen=True, slots=True)
class Clip:
    """What `write_video` wrote."""

    video: Path
    truth: Path
    poses: list[TruePose]
    fps: float
    size: tuple[int, int]


def _fourcc(path: Path) -> int:
    code = "mp4v" if path.suffix.lower() in (".mp4", ".m4v", ".mov") else "MJPG"
    return int(cv2.VideoWriter.fourcc(*code))


def truth_record(i: int, frame: RenderedFrame) -> dict[str, object]:
    """The sidecar line of one frame."""
    return {
        "frame": i,
        **asdict(frame.pose),
        "persons": [
            {"index": p.index, "pose": p.pose, "lat_deg": p.lat_deg, "lon_deg": p.lon_deg,
             "feet_px": p.feet_px, "box": [float(x) for x in p.box] if p.box else None,
             "in_view": p.in_view}
            for p in frame.persons
        ],
    }  # fmt: skip


def write_video(
    renderer: SceneRenderer,
    path: str | Path,
    t0: float,
    t1: float,
    fps: float | None = None,
    *,
    jpeg_quality: int = 92,
) -> Clip:
    """Render ``[t0, t1)`` at ``fps`` (default: the scene's) into ``path``; see the module doc."""
    out = Path(path)
    rate = fps or renderer.spec.settings.fps
    size = (renderer.camera.width, renderer.camera.height)
    truth = out.with_name(out.name + ".truth.jsonl")
    poses: list[TruePose] = []
    writer = None
    if out.suffix:
        writer = cv2.VideoWriter(str(out), _fourcc(out), rate, size)
        if not writer.isOpened():
            raise OSError(f"{out}: OpenCV cannot write this video container")
    else:
        out.mkdir(parents=True, exist_ok=True)
    try:
        with truth.open("w", encoding="utf-8") as side:
            for i, frame in enumerate(renderer.frames(t0, t1, rate)):
                if writer is not None:
                    writer.write(frame.image)
                else:
                    cv2.imwrite(str(out / f"{i:06d}.jpg"), frame.image,
                                [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])  # fmt: skip
                side.write(json.dumps(truth_record(i, frame)) + "\n")
                poses.append(frame.pose)
    finally:
        if writer is not None:
            writer.release()
    return Clip(out, truth, poses, rate, size)


def _timecode(seconds: float) -> str:
    ms = round(seconds * 1000)
    h, rem = divmod(ms, 3_600_000)
    m, rem = divmod(rem, 60_000)
    s, ms = divmod(rem, 1000)
    return f"{h:02d}:{m:02d}:{s:02d},{ms:03d}"


def write_dji_srt(
    poses: Sequence[TruePose] | Iterable[TruePose],
    path: str | Path,
    fps: float,
    *,
    start: datetime | None = None,
    decimals: int = 7,
    gimbal: bool = True,
    alt_amsl_offset_m: float = 0.0,
    dzoom_ratio: float = 1.0,
) -> Path:
    """Write one DJI .SRT cue per frame; cue k spans ``[k/fps, (k+1)/fps)`` of video time.

    ``dzoom_ratio`` is only written: render the frames with the zoomed field of view."""
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError("fps must be finite and > 0")
    out = Path(path)
    when = start or datetime(2026, 1, 1, 12, 0, 0)
    lines: list[str] = []
    for k, p in enumerate(poses):
        t_a, t_b = k / fps, (k + 1) / fps
        stamp = when + timedelta(seconds=t_a)
        heading = p.yaw_deg if p.yaw_deg <= 180 else p.yaw_deg - 360
        lines += [
            str(k + 1),
            f"{_timecode(t_a)} --> {_timecode(t_b)}",
            f'<font size="28">FrameCnt: {k + 1}, DiffTime: {round(1000 / fps)}ms',
            stamp.strftime("%Y-%m-%d %H:%M:%S.") + f"{stamp.microsecond // 1000:03d}",
            "[iso: 100] [shutter: 1/1000.0] [fnum: 2.8] [ev: 0] [focal_len: 24.00] "
            f"[dzoom_ratio: {dzoom_ratio:.2f}]",
            f"[latitude: {p.lat_deg:.{decimals}f}] [longitude: {p.lon_deg:.{decimals}f}] "
            f"[rel_alt: {p.alt_rel_m:.3f} abs_alt: {p.alt_amsl_m + alt_amsl_offset_m:.3f}]",
        ]
        if gimbal:
            gy = p.gimbal_yaw_deg if p.gimbal_yaw_deg <= 180 else p.gimbal_yaw_deg - 360
            lines.append(
                f"[drone_speedx: {p.vn_m_s:.1f} drone_speedy: {p.ve_m_s:.1f} "
                f"drone_speedz: {p.vd_m_s:.1f}] [drone_yaw: {heading:.1f} drone_pitch: "
                f"{p.pitch_deg:.1f} drone_roll: {p.roll_deg:.1f}] [gb_yaw: {gy:.1f} gb_pitch: "
                f"{p.gimbal_pitch_deg:.1f} gb_roll: {p.gimbal_roll_deg:.1f}] </font>"
            )
        else:
            lines.append(f"[drone_heading: {p.yaw_deg % 360:.2f}] </font>")
        lines.append("")
    out.write_text("\n".join(lines), encoding="utf-8")
    return out
