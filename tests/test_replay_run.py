"""`sard replay` on a short rendered clip with an SRT written from the scene's true poses."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import pytest

from sard.cli.main import main
from sard.detect.store import BUNDLED_MODELS
from sitl.scene import SceneRenderer, scene_from_dict, write_dji_srt, write_video

MODEL = BUNDLED_MODELS["rgb"]
"""The project's own RGB model: what the replay of a rendered clip is about is sard, not a model."""

SCENE = {
    "name": "replay-test",
    "flight": {"pattern": "orbit", "altitude_m": 15.0, "radius_m": 15.0, "speed_m_s": 3.0,
               "climb_rate_m_s": 20.0},
    "scene": {"seed": 2, "width": 640, "height": 360, "ground_res_m": 0.08, "extent_m": 35.0},
    "person": [{"north_m": 0.0, "east_m": 0.0, "pose": "standing", "shirt": "#d02020"}],
    "distractor": [{"north_m": 3.0, "east_m": 2.0, "kind": "bag"}],
}  # fmt: skip


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Eight frames at 5 fps of an orbit around one standing person; its SRT and CSV log."""
    root = tmp_path_factory.mktemp("clip")
    r = SceneRenderer(scene_from_dict(SCENE))
    c = write_video(r, root / "clip.avi", 2.0, 3.6, fps=5.0)
    srt = write_dji_srt(c.poses, root / "clip.SRT", c.fps)
    log = root / "clip.csv"
    with log.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "lat", "lon", "alt_m", "yaw_deg", "gimbal_pitch_deg", "gimbal_yaw_deg"])
        for k, p in enumerate(c.poses):
            w.writerow([k / c.fps, p.lat_deg, p.lon_deg, p.alt_rel_m, p.yaw_deg,
                        p.gimbal_pitch_deg, p.gimbal_yaw_deg])  # fmt: skip
    person = r.spec.persons[0]
    return {"video": c.video, "srt": srt, "log": log, "root": root,
            "truth": f"{person.lat_deg:.9f},{person.lon_deg:.9f}"}  # fmt: skip


def run_replay(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, Any, str]:
    code = main(["replay", "--model", str(MODEL), "--no-progress", "--json", *args])
    out, err = capsys.readouterr()
    return code, json.loads(out) if code == 0 else None, err


def test_replay_finds_the_person_within_a_metre(
    clip: dict[str, Any], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    video, srt = str(clip["video"]), str(clip["srt"])
    code, summary, _ = run_replay(
        capsys, "--video", video, "--srt", srt, "--truth", clip["truth"], "--out", str(out)
    )
    assert code == 0
    assert summary["frames"] == summary["frames_with_pose"] == 8
    assert summary["bad_telemetry_lines"] == 0
    # both throughputs, named: the loop's, and the command's (model load and report included)
    assert summary["command_s"] > summary["wall_s"] > 0
    assert summary["fps_end_to_end"] == pytest.approx(8 / summary["command_s"])
    assert 0 < summary["fps_end_to_end"] < summary["fps"]
    (track,) = summary["tracks"]
    assert track["error_m"] < 1.0  # box bottom vs feet: decimetres, not metres
    assert track["sigma_m"] > 0
    with (out / "detections.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) >= 5
    assert all(r["status"] == "ok" and float(r["error_m"]) < 1.5 for r in rows)
    assert {r["track"] for r in rows} == {str(track["track"])}
    with (out / "tracks.csv").open() as fh:
        (fused,) = [r for r in csv.DictReader(fh) if r["confirmed"] == "1"]
    assert float(fused["error_m"]) == pytest.approx(track["error_m"], abs=1e-3)
    html = (out / "report.html").read_text()
    for png in ("map.png", "error_per_frame.png", "error_per_track.png"):
        assert f'src="{png}"' in html and (out / png).stat().st_size > 5000
    (shot,) = summary["annotated_frames"]
    assert Path(shot).is_file()


def test_replay_from_a_csv_log_agrees(
    clip: dict[str, Any], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    video, log = str(clip["video"]), str(clip["log"])
    code, summary, _ = run_replay(
        capsys, "--video", video, "--log", log, "--truth", clip["truth"], "--out", str(tmp_path),
        "--no-annotate",
    )  # fmt: skip
    assert code == 0
    assert summary["telemetry_kind"] == "csv"
    (track,) = summary["tracks"]
    assert track["error_m"] < 1.0


def test_the_console_table_gives_positions_to_the_centimetre(
    clip: dict[str, Any], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """Issue 16: the table rounded lat/lon to 3 decimals (~100 m): a search team walks there."""
    video, srt = str(clip["video"]), str(clip["srt"])
    code = main(["replay", "--model", str(MODEL), "--no-progress", "--video", video, "--srt", srt,
                 "--truth", clip["truth"], "--out", str(tmp_path), "--no-annotate"])  # fmt: skip
    out = capsys.readouterr().out.splitlines()
    assert code == 0
    header = out[1].split()
    (row,) = [line.split() for line in out[3:] if line and line.split()[0].isdigit()]
    lat, lon = row[header.index("lat")], row[header.index("lon")]
    assert len(lat.split(".")[1]) == 7 and len(lon.split(".")[1]) == 7, (lat, lon)
    true_lat, true_lon = (float(v) for v in clip["truth"].split(","))
    assert abs(float(lat) - true_lat) < 2e-5 and abs(float(lon) - true_lon) < 2e-5


def test_bad_inputs_exit_2_with_one_line(
    clip: dict[str, Any], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    video, srt = str(clip["video"]), str(clip["srt"])
    empty = tmp_path / "empty.SRT"
    empty.write_text("1\n00:00:00,000 --> 00:00:00,033\n[iso: 100]\n")
    cases = [
        (["--video", str(tmp_path / "absent.mp4"), "--srt", srt], "no such video file"),
        (["--video", video, "--srt", str(empty)], "no usable telemetry cue"),
        (["--video", video, "--srt", srt, "--time-offset", "100"], "no overlap"),
        (["--video", video, "--srt", str(tmp_path / "absent.SRT")], "no such telemetry file"),
    ]
    for args, why in cases:
        code, _, err = run_replay(capsys, *args, "--out", str(tmp_path / "o"))
        assert code == 2, args
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("sard: error: ") and why in lines[0]
    # issue 17 item 13: `--time-offset nan` was accepted; argparse refuses it now (exit 2)
    for option, value in (("--time-offset", "nan"), ("--fps", "inf")):
        with pytest.raises(SystemExit) as stop:
            main(["replay", "--video", video, "--srt", srt, option, value])
        said = capsys.readouterr().err.strip().splitlines()
        assert stop.value.code == 2 and len(said) == 1 and "must be a finite number" in said[0]


ZOOMED = {
    "name": "replay-zoom",
    "flight": {"pattern": "hover", "altitude_m": 15.0, "gimbal_pitch_deg": -50.0,
               "climb_rate_m_s": 20.0},
    "scene": {"seed": 3, "width": 640, "height": 360, "ground_res_m": 0.05, "extent_m": 40.0},
    "person": [{"north_m": 12.6, "east_m": 2.5, "pose": "standing", "shirt": "#d02020"}],
}  # fmt: skip


@pytest.fixture(scope="module")
def zoomed_clip(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A hover whose camera zooms 2× digitally (half the tangent of each half-FOV), with one
    SRT that says so and one that claims no zoom."""
    root = tmp_path_factory.mktemp("zoom")
    half = [math.degrees(2 * math.atan(math.tan(math.radians(f) / 2) / 2)) for f in (76.0, 49.0)]
    r = SceneRenderer(scene_from_dict(ZOOMED), hfov_deg=half[0], vfov_deg=half[1])
    c = write_video(r, root / "zoom.avi", 2.0, 3.6, fps=5.0)
    person = r.spec.persons[0]
    return {
        "video": c.video,
        "zoom2": write_dji_srt(c.poses, root / "zoom2.SRT", c.fps, dzoom_ratio=2.0),
        "zoom1": write_dji_srt(c.poses, root / "zoom1.SRT", c.fps, dzoom_ratio=1.0),
        "truth": f"{person.lat_deg:.9f},{person.lon_deg:.9f}",
    }


def test_replay_applies_the_srt_digital_zoom(
    zoomed_clip: dict[str, Any], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    errors = {}
    for name in ("zoom2", "zoom1"):
        code, summary, err = run_replay(
            capsys, "--video", str(zoomed_clip["video"]), "--srt", str(zoomed_clip[name]),
            "--truth", zoomed_clip["truth"], "--out", str(tmp_path / name), "--no-annotate",
        )  # fmt: skip
        assert code == 0, err
        (track,) = summary["tracks"]
        errors[name] = track["error_m"]
    # with the zoom the fix lands on the person; read as unzoomed, the off-axis person is
    # placed at twice the angle from the optical axis: metres away
    assert errors["zoom2"] < 1.0 and errors["zoom1"] > 2.0, errors


def test_bad_telemetry_lines_are_warnings_and_the_replay_goes_on(
    clip: dict[str, Any], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """A bad line of the flight log is one ``sard: warning:`` line (output.py's format; it was
    ``sard: error: warning:``), and the replay still runs on the good lines."""
    log = tmp_path / "bad.csv"
    log.write_text(clip["log"].read_text() + "99,50.29,18.67,1e308,0,-90,0\n")
    code, summary, err = run_replay(
        capsys, "--video", str(clip["video"]), "--log", str(log), "--out", str(tmp_path / "o"),
        "--no-annotate",
    )  # fmt: skip
    assert code == 0, err
    assert summary["bad_telemetry_lines"] == 1
    (line,) = [x for x in err.splitlines() if "outside" in x]
    assert line.startswith("sard: warning: ") and "alt_m 1e+308 outside" in line, line


def test_a_person_below_the_score_floor_is_listed_as_held_not_lost(
    clip: dict[str, Any], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The same clip with the floor above anything the model scores: no confirmed person, and
    before this the replay said nothing of the one it saw in every frame."""
    config = tmp_path / "high-floor.toml"
    config.write_text("[track]\nmin_median_score = 0.99\n")
    video, srt, out = str(clip["video"]), str(clip["srt"]), tmp_path / "out"
    common = ["--video", video, "--srt", srt, "--out", str(out), "--no-annotate",
              "--config", str(config)]  # fmt: skip
    code, summary, _ = run_replay(capsys, *common)
    assert code == 0 and summary["tracks"] == []
    (held,) = summary["held"]
    assert held["hits"] >= 3 and held["median_score"] < 0.99 and not held["confirmed"]
    assert {"lat", "lon", "sigma_m"} <= set(held)
    with (out / "tracks.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["held"] == "1"]
    assert [(int(r["track"]), r["confirmed"]) for r in rows] == [(held["track"], "0")]
    assert main(["replay", "--model", str(MODEL), "--no-progress", *common]) == 0
    text = capsys.readouterr().out
    assert f"below track.min_median_score 0.99): track {held['track']};" in text
