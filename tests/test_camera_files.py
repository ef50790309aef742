"""Video files and image folders as cameras: decode, pacing, looping, skipping, errors."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from camera_support import FakeClock, level_of, write_folder, write_video
from structlog.testing import capture_logs

from sard.camera import (
    CameraUnavailable,
    Frame,
    FrameReader,
    ImageFolderSource,
    VideoFileSource,
    make_source,
    open_source,
)
from sard.config.camera import CameraConfig
from sard.errors import InputError

LEVELS = [20, 60, 100, 140, 180, 220]


def assert_content(frames: list[Frame], levels: list[int], abs_err: float) -> None:
    """Each frame shows the image its sequence number says (seq 1 = the first image)."""
    assert frames, "no frame at all"
    assert [f.seq for f in frames] == sorted({f.seq for f in frames})
    for frame in frames:
        assert level_of(frame.image) == pytest.approx(levels[frame.seq - 1], abs=abs_err)


def drain(reader: FrameReader) -> list[Frame]:
    """Every frame a fast consumer gets until the source ends (None: ended)."""
    got: list[Frame] = []
    seq = 0
    while (frame := reader.wait_frame(seq)) is not None:
        got.append(frame)
        seq = frame.seq
    return got


@pytest.mark.parametrize(("suffix", "fourcc"), [(".avi", "MJPG"), (".mp4", "mp4v")])
def test_video_file_frames_in_order(tmp_path: Path, suffix: str, fourcc: str) -> None:
    video = write_video(tmp_path / f"clip{suffix}", LEVELS, fps=25, fourcc=fourcc)
    clock = FakeClock()  # pacing waits advance fake time: the test does not sleep
    with open_source(CameraConfig(source=str(video), fps=25), clock=clock) as reader:
        frames = drain(reader)
        state = reader.state()
    assert_content(frames, LEVELS, abs_err=6)
    assert frames[-1].seq == len(LEVELS)  # the last frame is never dropped
    assert frames[0].image.shape == (48, 64, 3)
    assert (frames[0].width, frames[0].height) == (64, 48)
    assert not frames[0].image.flags.writeable
    assert state.ended and not state.online and state.reason == "end of stream"
    assert state.frames_in == len(LEVELS) and state.kind == "file"


def test_video_realtime_pacing_uses_the_files_frame_rate(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", LEVELS, fps=20)
    clock = FakeClock()
    with open_source(CameraConfig(source=str(video), fps=5), clock=clock) as reader:
        frames = drain(reader)
    assert clock.waits == pytest.approx([1 / 20] * len(LEVELS))
    for a, b in itertools.pairwise(frames):
        assert b.t_capture - a.t_capture == pytest.approx((b.seq - a.seq) / 20)


def test_video_max_speed_never_waits(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", LEVELS, fps=20)
    clock = FakeClock()
    cfg = CameraConfig(source=str(video), fps=20, realtime=False)
    with open_source(cfg, clock=clock) as reader:
        assert reader.wait_frame(0, 10) is not None
        assert reader.source.pace_hz is None
        drain(reader)
        assert reader.state().frames_in == len(LEVELS)
    assert clock.waits == []


def test_video_realtime_takes_at_least_the_clip_duration(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", LEVELS, fps=25)
    t0 = time.monotonic()
    with open_source(CameraConfig(source=str(video), fps=25)) as reader:
        frames = drain(reader)
    assert time.monotonic() - t0 >= (len(LEVELS) - 1) / 25
    assert frames[-1].t_capture - frames[0].t_capture >= (len(LEVELS) - 1) / 25 * 0.99


def test_video_loop_starts_over(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", LEVELS[:3], fps=25)
    clock = FakeClock()
    cfg = CameraConfig(source=str(video), fps=25, loop=True)
    with open_source(cfg, clock=clock) as reader:
        frames = []
        seq = 0
        while seq < 10:
            frame = reader.wait_frame(seq, 10)
            assert frame is not None
            frames.append(frame)
            seq = frame.seq
        assert not reader.state().ended
    for frame in frames:  # content follows the sequence number round and round
        assert level_of(frame.image) == pytest.approx(LEVELS[(frame.seq - 1) % 3], abs=6)


def test_video_that_vanishes_while_looping_goes_offline_and_comes_back(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", LEVELS[:2], fps=25)
    clock = FakeClock()
    source = VideoFileSource(video, fallback_fps=25, loop=True, realtime=False, clock=clock)
    source.open()
    assert source.read() is not None
    assert source.read() is not None
    video.rename(tmp_path / "gone.avi")
    with pytest.raises(CameraUnavailable, match="no such file"):
        source.read()  # end of the pass: starting over finds no file
    (tmp_path / "gone.avi").rename(video)
    source.open()
    assert source.read() is not None
    source.close()


def test_undecodable_file_is_unavailable(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all" * 100)
    source = VideoFileSource(bad, fallback_fps=25)
    with pytest.raises(CameraUnavailable, match="cannot decode"):
        source.open()


def test_image_folder_in_name_order_skipping_unreadable(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "imgs", LEVELS[:3], suffix=".png")
    write_folder(tmp_path / "imgs2", [LEVELS[3]], suffix=".jpg")
    (tmp_path / "imgs2" / "0000.jpg").rename(folder / "0001b.jpg")
    (folder / "0002a.jpg").write_bytes(b"broken jpeg")
    (folder / "notes.txt").write_text("not an image")
    clock = FakeClock()
    with open_source(CameraConfig(source=str(folder), fps=10), clock=clock) as reader:
        frames = drain(reader)
        state = reader.state()
    # 0000.png, 0001.png, 0001b.jpg, (0002a.jpg unreadable), 0002.png
    assert_content(frames, [LEVELS[0], LEVELS[1], LEVELS[3], LEVELS[2]], abs_err=3)
    assert state.frames_in == 4
    assert clock.waits == pytest.approx([0.1] * 4)  # a folder is paced at the config's fps
    assert state.kind == "folder" and state.ended
    assert isinstance(reader.source, ImageFolderSource) and reader.source.skipped == 1


def test_image_folder_loop(tmp_path: Path) -> None:
    folder = write_folder(tmp_path / "imgs", LEVELS[:2])
    cfg = CameraConfig(source=str(folder), fps=50, loop=True, realtime=False)
    with open_source(cfg) as reader:
        frame = reader.wait_frame(4, 10)
        assert frame is not None and frame.seq > 4
        assert level_of(frame.image) == pytest.approx(LEVELS[(frame.seq - 1) % 2], abs=3)


def test_empty_folder_is_offline_with_the_reason(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    clock = FakeClock(block_after=1)
    with open_source(CameraConfig(source=str(tmp_path / "empty")), clock=clock) as reader:
        assert clock.blocked.wait(10)
        state = reader.state()
    assert not state.online and state.reason.endswith("no images")
    assert state.restarts == 2  # the first retry waited; the second is parked by the clock


def test_missing_path_and_unknown_scheme_are_input_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file or folder"):
        make_source(CameraConfig(source=str(tmp_path / "nope.mp4")))
    with pytest.raises(InputError, match=r"unsupported scheme") as err:
        make_source(CameraConfig(source="http://user:secret@127.0.0.1/cam"))
    assert "secret" not in str(err.value)


def test_factory_picks_the_source_kind(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", LEVELS[:1])
    folder = write_folder(tmp_path / "imgs", LEVELS[:1])
    kinds = {
        src: make_source(CameraConfig(source=src)).kind
        for src in (str(video), str(folder), "/dev/video7", "rtsp://127.0.0.1:8554/cam")
    }
    assert list(kinds.values()) == ["file", "folder", "v4l2", "rtsp"]


@pytest.mark.fault
def test_frames_far_larger_than_configured_are_refused_and_said(tmp_path: Path) -> None:
    """Issue 17 item 14: 16384² frames into a 1920×1080 config: 2.8 GB RSS, health ok. Frames
    more than twice the configured size on a side are refused, counted, and the camera is
    offline with the reason; frames of about the configured size pass."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    assert cv2.imwrite(str(folder / "0000.png"), np.full((240, 320, 3), 60, np.uint8))
    assert cv2.imwrite(str(folder / "0001.png"), np.full((1000, 1400, 3), 90, np.uint8))
    cfg = CameraConfig(source=str(folder), fps=20, width=320, height=240, loop=True)
    with capture_logs() as logs, open_source(cfg) as reader:
        first = reader.wait_frame(0, 10)
        deadline = time.monotonic() + 10
        while reader.state().frames_refused < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        state = reader.state()
        frame = reader.wait_frame(first.seq if first else 0, 10)
    assert first is not None and first.width == 320
    assert frame is not None and frame.width == 320  # only the small image ever came out
    assert state.frames_refused >= 3
    refused = [e for e in logs if e["event"] == "camera_frame_refused"]
    assert (
        len(refused) == 1
        and refused[0]["reason"] == "refusing 1400x1000 frames (configured 320x240)"
    )


@pytest.mark.fault
def test_an_oversized_only_camera_is_offline_naming_the_size(tmp_path: Path) -> None:
    folder = tmp_path / "big"
    folder.mkdir()
    assert cv2.imwrite(str(folder / "0000.png"), np.full((1000, 1400, 3), 90, np.uint8))
    cfg = CameraConfig(source=str(folder), fps=20, width=320, height=240, loop=True)
    with open_source(cfg) as reader:
        deadline = time.monotonic() + 10
        while reader.state().frames_refused < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        state = reader.state()
    assert not state.online and state.frames_in == 0
    assert state.reason == "refusing 1400x1000 frames (configured 320x240)"
