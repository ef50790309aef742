"""Tiling: grids cover the frame with the overlap asked, `auto` follows the ground sampling
distance and respects the cap; NMS / greedy merging across tiles."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.detect.detector import Detector, Settings
from sard.detect.heads import Candidates
from sard.detect.postprocess import clip, nmm, nms
from sard.detect.synthetic import constant_head_model, tiny_manifest
from sard.detect.tiling import PERSON_HEIGHT_M, TilePlan, cap_passes, grid_plan, gsd_m_per_px, plan


def _covers(p: TilePlan, width: int, height: int) -> bool:
    if not p.tiles:
        return True
    mask = np.zeros((height, width), bool)
    for x0, y0, x1, y1 in p.tiles:
        assert 0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height
        mask[y0:y1, x0:x1] = True
    return bool(mask.all())


@given(
    width=st.integers(64, 2000), height=st.integers(64, 2000),
    rows=st.integers(1, 5), cols=st.integers(1, 5), overlap=st.floats(0.0, 0.5),
)  # fmt: skip
def test_grid_covers_frame_with_overlap(
    *, width: int, height: int, rows: int, cols: int, overlap: float
) -> None:
    p = plan(f"{rows}x{cols}", width, height, 640, overlap=overlap)
    assert _covers(p, width, height)
    if rows * cols > 1:
        assert len(p.tiles) == rows * cols
        assert p.passes == rows * cols + 1  # the full-frame pass by default
        if cols > 1:
            (a0, _, a1, _), (b0, _, _, _) = p.tiles[0], p.tiles[1]
            assert (a1 - b0) >= math.floor(overlap * (a1 - a0)) - 1


@given(
    width=st.integers(320, 4000), height=st.integers(240, 3000),
    alt=st.floats(1, 400), hfov=st.floats(20, 120), max_tiles=st.integers(1, 40),
    size=st.sampled_from([416, 640, 960]),
)  # fmt: skip
def test_auto_reaches_min_person_px_or_hits_the_cap(
    *, width: int, height: int, alt: float, hfov: float, max_tiles: int, size: int
) -> None:
    p = plan("auto", width, height, size, alt_m=alt, hfov_deg=hfov, max_tiles=max_tiles,
             min_person_px=32)  # fmt: skip
    assert len(p.tiles) <= max_tiles
    assert _covers(p, width, height)
    assert p.person_px is not None
    person_src = PERSON_HEIGHT_M / gsd_m_per_px(alt, hfov, width)
    if p.reason == "auto-one-pass":
        assert person_src * min(size / width, size / height) >= 32
    elif p.reason == "auto-tiled":
        assert p.person_px >= 32 - 1e-6
    else:
        assert p.reason == "auto-capped"


def test_auto_at_low_altitude_runs_one_pass() -> None:
    p = plan("auto", 1920, 1080, 640, alt_m=15, hfov_deg=76)
    assert (p.reason, p.passes) == ("auto-one-pass", 1)
    assert p.person_px is not None and p.person_px > 32


def test_auto_at_high_altitude_tiles_and_capped() -> None:
    # 60 m, 76° FOV over 1920 px: gsd 4.9 cm/px, a person 35 px at source, 11.5 px at 640.
    p = plan("auto", 1920, 1080, 640, alt_m=60, hfov_deg=76, max_tiles=12)
    assert p.reason == "auto-tiled" and p.rows * p.cols == len(p.tiles) > 1
    assert p.person_px is not None and p.person_px >= 32
    capped = plan("auto", 1920, 1080, 640, alt_m=120, hfov_deg=76, max_tiles=4)
    assert capped.reason == "auto-capped" and len(capped.tiles) <= 4


def test_auto_without_altitude_is_one_pass() -> None:
    p = plan("auto", 1920, 1080, 640)
    assert (p.reason, p.passes) == ("auto-no-gsd", 1)


def test_bad_spec_is_refused() -> None:
    with pytest.raises(ValueError, match="RxC"):
        plan("3by3", 100, 100, 640)


def _c(boxes: list[list[float]], scores: list[float], ids: list[int] | None = None) -> Candidates:
    return Candidates(np.asarray(boxes, np.float32), np.asarray(scores, np.float32),
                      np.asarray(ids or [0] * len(scores), np.int64))  # fmt: skip


def test_nms_keeps_best_of_overlaps_and_other_classes() -> None:
    c = _c([[0, 0, 10, 10], [1, 1, 11, 11], [0, 0, 10, 10], [50, 50, 60, 60]],
           [0.9, 0.8, 0.7, 0.6], [0, 0, 1, 0])  # fmt: skip
    kept = nms(c, 0.45, 100)
    assert kept.scores.tolist() == pytest.approx([0.9, 0.7, 0.6])
    assert len(nms(c, 0.45, 2)) == 2


def test_nmm_joins_a_person_cut_by_a_tile_border() -> None:
    # Two halves of one person from neighbouring tiles, plus the full-frame box.
    c = _c([[100, 50, 120, 90], [100, 88, 120, 130], [99, 50, 121, 131], [300, 300, 310, 320]],
           [0.6, 0.5, 0.7, 0.4])  # fmt: skip
    merged = nmm(c, 0.5, 100)
    assert len(merged) == 2
    assert merged.boxes[0].tolist() == [99, 50, 121, 131]
    assert merged.scores[0] == pytest.approx(0.7)


def test_nmm_suppresses_weak_overlaps_instead_of_growing() -> None:
    # A confident person and low-score clutter around it (what conf 0.001 yields): the clutter
    # must not stretch the person's box.
    c = _c([[100, 100, 120, 140], [90, 95, 125, 160], [105, 110, 125, 145]], [0.8, 0.05, 0.02])
    merged = nmm(c, 0.5, 100)
    assert merged.boxes.tolist() == [[100, 100, 120, 140]]


def test_clip_drops_boxes_outside() -> None:
    c = clip(_c([[-5, -5, 10, 10], [200, 200, 220, 220]], [0.9, 0.8]), 100, 100)
    assert c.boxes.tolist() == [[0, 0, 10, 10]]


def test_rect_input_shapes_keep_the_square_scale(tmp_path: Path) -> None:
    """Long side = input size, short side rounded up to the stride; square when fixed."""
    model = constant_head_model(tmp_path / "m.onnx", [[32, 32, 16, 16, 0.9, 0.9, 0.0]],
                                manifest=tiny_manifest())  # fmt: skip
    det = Detector.load(model, threads=1, settings=Settings(tiling="off"))
    det.free_aspect = True  # as a model with symbolic height and width
    det.input_size = 640
    assert det.input_shape(1920, 1080) == (640, 384)
    assert det.input_shape(1080, 1920) == (384, 640)
    assert det.input_shape(640, 512) == (640, 512)
    assert det.input_shape(20, 4000) == (32, 640)  # never below one stride
    assert det.input_shape(777, 777) == (640, 640)
    det.free_aspect = False
    assert det.input_shape(1920, 1080) == (640, 640)


@given(
    rows=st.integers(1, 12), cols=st.integers(1, 12), full=st.booleans(),
    cap=st.integers(1, 200), w=st.integers(64, 4000), h=st.integers(64, 3000),
)  # fmt: skip
def test_a_capped_plan_never_exceeds_its_passes_and_still_covers_the_frame(  # noqa: PLR0917
    rows: int, cols: int, full: bool, cap: int, w: int, h: int
) -> None:
    """Issue 17 item 2: the daemon's time budget caps a tile plan (`cap_passes`)."""
    tp = grid_plan(w, h, rows, cols, overlap=0.2, full_frame=full)
    out = cap_passes(tp, cap, w, h, overlap=0.2)
    if tp.passes <= cap:
        assert out == tp
        return
    assert out.passes <= max(cap, 1) and out.reason == "budget-capped"
    if out.tiles:  # a coarser grid over the whole frame, not a corner of it
        assert min(t[0] for t in out.tiles) == 0 and min(t[1] for t in out.tiles) == 0
        assert max(t[2] for t in out.tiles) == w and max(t[3] for t in out.tiles) == h


def test_no_pass_starts_after_the_budget(tmp_path: Path) -> None:
    """Past ``budget_s`` the frame is cut short: the full-frame pass ran, the rest did not."""
    model = constant_head_model(tmp_path / "m.onnx", [[32, 32, 16, 16, 0.9, 0.9, 0.0]],
                                manifest=tiny_manifest())  # fmt: skip
    det = Detector.load(model, threads=1, settings=Settings(tiling="3x3", rect=False))
    frame = np.zeros((240, 320, 3), np.uint8)
    whole = det.detect(frame)
    cut = det.detect(frame, budget_s=0.0)
    capped = det.detect(frame, max_passes=5)
    assert (whole.tiles, whole.plan.reason) == (10, "grid")
    assert (cut.tiles, cut.plan.reason, cut.plan.tiles) == (1, "budget-cut", ())
    assert capped.tiles <= 5 and capped.plan.reason == "budget-capped"
