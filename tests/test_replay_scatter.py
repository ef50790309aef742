"""The scatter alarm in `sard replay`: a planted 15° heading offset (`--heading-offset`) on a
rendered orbit around a standing person is flagged in the summary, tracks.csv and the report;
the clean replay is not."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest

from sard.cli.main import main
from sard.detect.store import BUNDLED_MODELS
from sard.replay.selfcal import heading_span_deg
from sard.service.health import SCATTER_HINT
from sitl.scene import SceneRenderer, scene_from_dict, write_dji_srt, write_video

SCENE = {
    "name": "scatter-test",
    "flight": {"pattern": "orbit", "altitude_m": 15.0, "radius_m": 15.0, "speed_m_s": 3.0,
               "climb_rate_m_s": 20.0},
    "scene": {"seed": 2, "width": 640, "height": 360, "ground_res_m": 0.08, "extent_m": 35.0},
    "person": [{"north_m": 0.0, "east_m": 0.0, "pose": "standing", "shirt": "#d02020"}],
}  # fmt: skip


@pytest.fixture(scope="module")
def orbit(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Twelve frames at 0.5 fps: 24 s of a 15 m orbit, about 275° of heading change."""
    root = tmp_path_factory.mktemp("orbit")
    r = SceneRenderer(scene_from_dict(SCENE))
    c = write_video(r, root / "orbit.avi", 2.0, 26.0, fps=0.5)
    srt = write_dji_srt(c.poses, root / "orbit.SRT", c.fps)
    person = r.spec.persons[0]
    return {"video": str(c.video), "srt": str(srt),
            "truth": f"{person.lat_deg:.9f},{person.lon_deg:.9f}"}  # fmt: skip


def _replay(
    orbit: dict[str, Any], out: Path, offset: str, capsys: pytest.CaptureFixture[str]
) -> dict[str, Any]:
    code = main(["replay", "--model", str(BUNDLED_MODELS["rgb"]), "--no-progress", "--json",
                 "--no-annotate", "--video", orbit["video"], "--srt", orbit["srt"],
                 "--truth", orbit["truth"], "--out", str(out),
                 "--heading-offset", offset])  # fmt: skip
    assert code == 0
    summary: dict[str, Any] = json.loads(capsys.readouterr().out)
    return summary


def test_a_planted_heading_offset_sets_off_the_scatter_alarm_and_the_clean_one_does_not(
    orbit: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    clean = _replay(orbit, tmp_path / "clean", "0", capsys)
    off = _replay(orbit, tmp_path / "off", "15", capsys)
    assert off["heading_offset_deg"] == 15.0
    (c,), (o,) = clean["tracks"], off["tracks"]
    assert c["fixes"] >= 8 and o["fixes"] >= 8
    assert not c["fixes_disagree"] and c["chi2_per_dof"] < 1.0
    assert o["fixes_disagree"] and o["chi2_per_dof"] > 8.0
    for name, flag in (("clean", "0"), ("off", "1")):
        with (tmp_path / name / "tracks.csv").open() as fh:
            (row,) = [r for r in csv.DictReader(fh) if r["confirmed"] == "1"]
        assert row["fixes_disagree"] == flag
        html = (tmp_path / name / "report.html").read_text()
        assert (f"<b>{SCATTER_HINT}</b>" in html) == (flag == "1")
        assert "Self-calibration (reported, not applied)" in html
    # The stationary person also feeds the self-calibration: the planted offset comes back
    # (the heading bias that corrects it), the clean flight's biases are nil; neither applied.
    for summary, heading in ((clean, 0.0), (off, -15.0)):
        sc = summary["self_calibration"]
        assert sc["tracks"] == [o["track"]] and sc["applied"] is False
        se = sc["stderr"]
        assert 0 < se["heading_bias_deg"] < 1 and 0 < se["gimbal_pitch_bias_deg"] < 1
        assert abs(sc["fitted"]["heading_bias_deg"] - heading) <= 3 * se["heading_bias_deg"] + 0.1
        assert abs(sc["fitted"]["gimbal_pitch_bias_deg"]) <= 3 * se["gimbal_pitch_bias_deg"] + 0.1


def test_heading_span_is_the_smallest_arc_holding_every_heading() -> None:
    assert heading_span_deg([350.0, 10.0, 5.0]) == pytest.approx(20.0)
    assert heading_span_deg([0.0, 90.0, 180.0, 270.0]) == pytest.approx(270.0)
    assert heading_span_deg([42.0]) == 0.0
