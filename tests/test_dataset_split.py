"""`sard dataset split`: whole groups per split, and no near-duplicate frames across splits."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.cli.main import main
from sard.dataset import parse_ratios, split
from sard.dataset.split import assign, group_keys, near_duplicate_pairs, thumbnails
from sard.errors import InputError, UsageError


def _scene(seed: int, size: tuple[int, int] = (96, 64)) -> np.ndarray:
    """A smooth random scene (blurred noise), distinct per seed."""
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 255, (size[1] // 8, size[0] // 8, 3), dtype=np.uint8)
    return cv2.resize(img, size, interpolation=cv2.INTER_CUBIC)


def _frames(folder: Path, sessions: dict[str, int], *, seed0: int = 0) -> list[str]:
    """Write 3 near-identical frames per scene, one scene per session image count; return stems."""
    (folder / "images").mkdir(parents=True, exist_ok=True)
    rows = ["stem,session"]
    stems = []
    rng = np.random.default_rng(99)
    for k, (session, n) in enumerate(sessions.items()):
        base = _scene(seed0 + k)
        for i in range(n):
            noisy = np.clip(base.astype(np.int16) + rng.integers(-3, 4, base.shape), 0, 255)
            stem = f"{session}_{i:05d}"
            cv2.imwrite(str(folder / "images" / f"{stem}.png"), noisy.astype(np.uint8))
            rows.append(f"{stem},{session}")
            stems.append(stem)
    (folder / "meta.csv").write_text("\n".join(rows) + "\n")
    return stems


def _lists(out: Path) -> dict[str, list[str]]:
    return {p.stem: p.read_text().split() for p in sorted(out.glob("*.txt"))}


def test_split_by_session_keeps_sessions_whole(tmp_path: Path) -> None:
    _frames(tmp_path, {f"s{i:02d}": 3 + i for i in range(8)})
    result = split(tmp_path, "session", ratios=parse_ratios("train=0.75,eval=0.25"))
    lists = _lists(tmp_path / "splits")
    assert set(lists) == {"train", "eval"}
    sessions = {name: {Path(p).stem.split("_")[0] for p in ps} for name, ps in lists.items()}
    assert not sessions["train"] & sessions["eval"]
    assert sum(result.images.values()) == sum(3 + i for i in range(8))
    assert 0.15 < result.images["eval"] / sum(result.images.values()) < 0.35
    assert result.merged_groups == 0
    assert result.near_duplicate_pairs > 0  # frames within a session are near-duplicates


def test_near_duplicate_across_sessions_joins_them(tmp_path: Path) -> None:
    _frames(tmp_path, {f"s{i:02d}": 4 for i in range(6)})
    # the same place flown again in a "new" session: a near-copy of s00's scene
    again = np.clip(_scene(0).astype(np.int16) + 2, 0, 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "images" / "s99_00000.png"), again)
    with (tmp_path / "meta.csv").open("a") as f:
        f.write("s99_00000,s99\n")
    for seed in range(5):
        result = split(tmp_path, "session", ratios={"train": 0.5, "eval": 0.5}, seed=seed)
        assert result.merged_groups == 1
        lists = _lists(tmp_path / "splits")
        home = [n for n, ps in lists.items() if "images/s00_00000.png" in ps]
        assert "images/s99_00000.png" in lists[home[0]]
    unchecked = split(tmp_path, "session", ratios={"train": 0.5, "eval": 0.5}, max_hamming=-1)
    assert unchecked.merged_groups == 0


def test_flat_frames_hash_alike_but_do_not_merge(tmp_path: Path) -> None:
    """Flat frames of different brightness hash alike; the thumbnail test tells them apart."""
    a = np.full((64, 96, 3), 40, np.uint8)
    b = np.full((64, 96, 3), 200, np.uint8)
    for name, img in (("a.png", a), ("b.png", b)):
        cv2.imwrite(str(tmp_path / name), img)
    hashes, thumbs = thumbnails([tmp_path / "a.png", tmp_path / "b.png"])
    assert hashes[0] == hashes[1]
    assert near_duplicate_pairs(hashes, thumbs, max_hamming=4, max_thumb_diff=6.0) == []


def test_group_keys_video_and_regex() -> None:
    stems = ["uav0000013_00000_v_0000001", "uav0000013_00000_v_0000002", "clipB-17", "x"]
    assert group_keys(stems, "video") == ["uav0000013_00000_v"] * 2 + ["clipB", "x"]
    assert group_keys(["DJI_0001_a", "DJI_0002_b"], "regex", pattern=r"DJI_(\d+)") == [
        "0001",
        "0002",
    ]
    with pytest.raises(InputError, match="does not match"):
        group_keys(["zzz"], "regex", pattern=r"DJI_(\d+)")
    with pytest.raises(UsageError, match="invalid regex"):
        group_keys(["a"], "regex", pattern="(")
    with pytest.raises(InputError, match=r"meta\.csv"):
        group_keys(["a"], "session")


def test_cli_split_json_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _frames(tmp_path / "d", {"a": 2, "b": 2, "c": 2})
    code = main(
        [
            "dataset",
            "split",
            str(tmp_path / "d"),
            "--by",
            "session",
            "--ratios",
            "train=2,eval=1",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert sum(out["images"].values()) == 6
    assert sum(out["groups"].values()) == 3
    assert main(["dataset", "split", str(tmp_path / "nope"), "--by", "video"]) == 2
    assert "nope/images: no such directory" in capsys.readouterr().err
    assert (
        main(["dataset", "split", str(tmp_path / "d"), "--by", "video", "--ratios", "train"]) == 2
    )
    assert "--ratios" in capsys.readouterr().err


@given(st.lists(st.integers(1, 50), min_size=1, max_size=40), st.integers(0, 3))
def test_assign_puts_each_group_in_one_split_near_target(sizes: list[int], seed: int) -> None:
    groups = {f"g{i}": n for i, n in enumerate(sizes)}
    ratios = {"train": 0.7, "val": 0.1, "eval": 0.2}
    where = assign(groups, ratios, seed)
    assert set(where) == set(groups)
    assert set(where.values()) <= set(ratios)
    assert where == assign(groups, ratios, seed)
    total = sum(sizes)
    for name, r in ratios.items():
        got = sum(n for g, n in groups.items() if where[g] == name)
        assert got <= r * total + max(
            sizes
        )  # greedy never overshoots a target by more than a group
