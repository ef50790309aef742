"""`sard dataset slice`: native-resolution training tiles laid out as the detector tiles in
flight, every box kept whole somewhere, cut fragments painted over, splits carried over."""

from __future__ import annotations

import csv
import itertools
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.cli.main import main
from sard.dataset.labels import Box, read_yolo_labels, write_yolo_labels
from sard.dataset.slice import PAD_GREY, cut, slice_dataset, to_pixels
from sard.detect.tiling import square_tiles


@given(
    width=st.integers(64, 4000),
    height=st.integers(64, 3000),
    side=st.integers(32, 1500),
    overlap=st.floats(0.0, 0.5),
)
def test_square_tiles_cover_the_frame_with_the_overlap(
    width: int, height: int, side: int, overlap: float
) -> None:
    tiles = square_tiles(width, height, side, overlap)
    assert min(t[0] for t in tiles) == 0 and min(t[1] for t in tiles) == 0
    assert max(t[2] for t in tiles) == width and max(t[3] for t in tiles) == height
    xs = sorted({t[0] for t in tiles})
    tw = tiles[0][2] - tiles[0][0]
    for a, b in itertools.pairwise(xs):
        assert a + tw - b >= overlap * tw - 1  # neighbours overlap by the share asked for


@given(
    width=st.integers(200, 2000),
    height=st.integers(200, 1500),
    side=st.integers(100, 800),
    box=st.tuples(st.floats(0, 1), st.floats(0, 1), st.floats(0.001, 1), st.floats(0.001, 1)),
)
def test_a_box_smaller_than_the_overlap_is_whole_in_some_tile(
    width: int, height: int, side: int, box: tuple[float, float, float, float]
) -> None:
    overlap = 0.25
    tw, th = min(side, width), min(side, height)
    bw = min(box[2] * width, overlap * tw - 2)
    bh = min(box[3] * height, overlap * th - 2)
    if bw <= 0 or bh <= 0:
        return
    x0 = box[0] * (width - bw)
    y0 = box[1] * (height - bh)
    px = (0, x0, y0, x0 + bw, y0 + bh)
    whole = 0
    for window in square_tiles(width, height, side, overlap):
        kept, masked = cut([px], window, min_visible=0.5)
        assert len(kept) + len(masked) <= 1
        for b in kept:
            assert all(0.0 <= v <= 1.0 + 1e-9 for v in (b.cx, b.cy, b.w, b.h))
            wx = b.w * (window[2] - window[0])
            if abs(wx - bw) < 1e-6 and abs(b.h * (window[3] - window[1]) - bh) < 1e-6:
                whole += 1
    assert whole >= 1


def test_a_cut_box_is_clipped_or_painted_by_its_visible_share() -> None:
    window = (100, 100, 300, 300)
    inside, mostly, barely = (0, 150, 150, 170, 190), (0, 90, 150, 110, 190), (0, 60, 150, 110, 190)
    kept, masked = cut([inside, mostly, barely], window, min_visible=0.5)
    assert len(kept) == 2 and masked == [(0, 50, 10, 90)]
    clipped = kept[1]
    assert clipped.w * 200 == pytest.approx(10.0) and clipped.cx * 200 == pytest.approx(5.0)


def _dataset(root: Path) -> None:
    """Two 1280×720 frames of two sequences, one tiny person each, and a split list."""
    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    (root / "splits").mkdir()
    rows = ["stem,sequence"]
    for i, (stem, seq) in enumerate((("a_1", "seqA"), ("b_1", "seqB"))):
        img = np.full((720, 1280, 3), 40 + 60 * i, np.uint8)
        cv2.rectangle(img, (600, 300), (614, 321), (250, 250, 250), -1)
        cv2.imwrite(str(root / "images" / f"{stem}.jpg"), img)
        write_yolo_labels(
            root / "labels" / f"{stem}.txt", [Box(0, 607 / 1280, 310.5 / 720, 14 / 1280, 21 / 720)]
        )
        rows.append(f"{stem},{seq}")
    (root / "meta.csv").write_text("\n".join(rows) + "\n")
    (root / "splits" / "train.txt").write_text("images/a_1.jpg\n")
    (root / "splits" / "val.txt").write_text("images/b_1.jpg\n")


def test_slice_writes_native_tiles_with_their_labels_and_splits(tmp_path: Path) -> None:
    src, dest = tmp_path / "src", tmp_path / "tiles"
    _dataset(src)
    result = slice_dataset(src, dest, tile=640, overlap=0.2, splits=["train", "val"])
    per_frame = len(square_tiles(1280, 720, 640, 0.2))
    assert result.images == 2 and result.tiles == 2 * per_frame
    assert result.splits == {"train": per_frame, "val": per_frame}
    train = (dest / "splits" / "train.txt").read_text().split()
    assert all(line.startswith("images/a_1__") for line in train)
    boxes = 0
    for line in train:
        tile = cv2.imread(str(dest / line))
        assert tile is not None and tile.shape[:2] == (
            640,
            640,
        )  # native resolution: nothing rescaled
        for b in read_yolo_labels(dest / "labels" / f"{Path(line).stem}.txt"):
            boxes += 1
            assert b.w * 640 == pytest.approx(14, abs=0.01) and b.h * 640 == pytest.approx(
                21, abs=0.01
            )
    assert boxes >= 1
    with (dest / "meta.csv").open() as fh:
        meta = list(csv.DictReader(fh))
    assert {r["sequence"] for r in meta if r["source"] == "b_1"} == {"seqB"}


def test_a_fragment_below_min_visible_is_painted_grey(tmp_path: Path) -> None:
    src, dest = tmp_path / "src", tmp_path / "tiles"
    _dataset(src)
    # the first 609 px tile (x 0..609) holds 9 of the person's 14 px (x 600..614)
    slice_dataset(src, dest, tile=609, overlap=0.0, min_visible=0.9)
    first = dest / "images" / "a_1__x0_y0.jpg"
    assert read_yolo_labels(dest / "labels" / "a_1__x0_y0.txt") == []
    tile = cv2.imread(str(first))
    assert tile is not None
    patch = tile[300:321, 601:608]
    assert np.abs(patch.astype(int) - PAD_GREY).max() <= 6  # JPEG q95 around the grey


def test_cli_slice_and_its_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "src"
    _dataset(src)
    argv = ["dataset", "slice", str(src), "--to", str(tmp_path / "t"), "--split", "val"]
    assert main([*argv, "--full-frame", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["splits"]["val"] == len(square_tiles(1280, 720, 640, 0.2)) + 1
    assert (tmp_path / "t" / "images" / "b_1.jpg").is_symlink()
    assert main([*argv[:-1], "nope"]) == 2
    assert "no such split list" in capsys.readouterr().err
    assert main([*argv, "--tile", "8"]) == 2


def test_to_pixels_round_trips_a_box() -> None:
    cls, *corners = to_pixels(Box(0, 0.5, 0.5, 0.1, 0.2), 1000, 500)
    assert cls == 0 and corners == pytest.approx([450, 200, 550, 300])
