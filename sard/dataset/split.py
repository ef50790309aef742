"""Group-aware train/eval splits with no near-duplicate frames across splits.

Frames of one flight (session) or one video are near-copies of each other; a random frame split
leaks them into eval and inflates every metric. `split` therefore assigns whole *groups* to splits
(``--by session`` / ``video`` / ``regex``), and before that joins any two groups that share a
near-duplicate frame: a 64-bit difference hash (9x8 grey thumbnail) within ``max_hamming`` bits
*and* a 16x16 grey thumbnail within ``max_thumb_diff`` mean absolute difference (0..255). The two
tests together keep flat thermal backgrounds, which alone hash alike, from merging everything.
"""

from __future__ import annotations

import csv
import random
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from sard.dataset.labels import list_images
from sard.errors import InputError, UsageError

SplitBy = Literal["session", "video", "regex"]
SPLIT_BY: tuple[SplitBy, ...] = ("session", "video", "regex")
_TRAILING_FRAME = re.compile(r"^(.*?)[_\-.]?\d+$")


@dataclass(frozen=True, slots=True)
class SplitResult:
    out_dir: Path
    images: dict[str, int]
    groups: dict[str, int]
    merged_groups: int
    near_duplicate_pairs: int

    def as_dict(self) -> dict[str, Any]:
        return {
            "out_dir": str(self.out_dir),
            "images": self.images,
            "groups": self.groups,
            "merged_groups": self.merged_groups,
            "near_duplicate_pairs": self.near_duplicate_pairs,
        }


def parse_ratios(spec: str) -> dict[str, float]:
    """``train=0.8,eval=0.2`` → ``{"train": 0.8, "eval": 0.2}`` (normalised to sum 1)."""
    out: dict[str, float] = {}
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        name, sep, value = item.partition("=")
        try:
            ratio = float(value)
        except ValueError:
            ratio = -1.0
        if not sep or not re.fullmatch(r"[A-Za-z0-9_-]+", name) or not ratio > 0:
            raise UsageError(f"--ratios: expected NAME=FRACTION (> 0), got {item!r}")
        out[name] = ratio
    if len(out) < 2:
        raise UsageError("--ratios: name at least two splits, e.g. train=0.8,eval=0.2")
    total = sum(out.values())
    return {k: v / total for k, v in out.items()}


def group_keys(
    stems: Sequence[str],
    by: SplitBy,
    *,
    meta: Mapping[str, Mapping[str, str]] | None = None,
    pattern: str | None = None,
) -> list[str]:
    """The group of each image stem.

    ``session``: meta.csv column ``session``. ``video``: meta.csv column ``video`` if present, else
    the stem without its trailing frame number (``clip7_000123`` → ``clip7``). ``regex``: the first
    capture group (or the whole match) of ``pattern`` searched in the stem.
    """
    if by == "regex":
        if not pattern:
            raise UsageError("--by regex needs --pattern REGEX")
        try:
            rx = re.compile(pattern)
        except re.error as err:
            raise UsageError(f"--pattern: invalid regex: {err}") from err
        keys = []
        for s in stems:
            m = rx.search(s)
            if m is None:
                raise InputError(f"{s}: --pattern {pattern!r} does not match this image name")
            keys.append(m.group(1) if rx.groups else m.group(0))
        return keys
    column = by
    if meta is not None and stems and all(column in meta.get(s, {}) for s in stems):
        return [meta[s][column] for s in stems]
    if by == "session":
        raise InputError(
            "--by session needs meta.csv with 'stem' and 'session' columns for every image"
        )
    return [(m.group(1) if (m := _TRAILING_FRAME.match(s)) and m.group(1) else s) for s in stems]


def read_meta(path: Path) -> dict[str, dict[str, str]]:
    """meta.csv rows keyed by their ``stem`` column."""
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or "stem" not in reader.fieldnames:
            raise InputError(f"{path}:1: meta.csv needs a 'stem' column")
        return {row["stem"]: row for row in reader}


def thumbnails(paths: Sequence[Path]) -> tuple[npt.NDArray[np.uint64], npt.NDArray[np.uint8]]:
    """Per image: the 64-bit difference hash and a 16x16 grey thumbnail."""
    hashes = np.zeros(len(paths), dtype=np.uint64)
    thumbs = np.zeros((len(paths), 16, 16), dtype=np.uint8)
    weights = (np.uint64(1) << np.arange(64, dtype=np.uint64)).reshape(8, 8)
    for i, p in enumerate(paths):
        img = cv2.imread(str(p), cv2.IMREAD_REDUCED_GRAYSCALE_4)
        if img is None:
            raise InputError(f"{p}: not a readable image")
        small = cv2.resize(img, (9, 8), interpolation=cv2.INTER_AREA).astype(np.int16)
        bits = (small[:, 1:] > small[:, :-1]).astype(np.uint64)
        hashes[i] = np.bitwise_or.reduce((bits * weights).ravel())
        thumbs[i] = cv2.resize(img, (16, 16), interpolation=cv2.INTER_AREA)
    return hashes, thumbs


def near_duplicate_pairs(
    hashes: npt.NDArray[np.uint64],
    thumbs: npt.NDArray[np.uint8],
    *,
    max_hamming: int,
    max_thumb_diff: float,
    chunk: int = 1024,
) -> list[tuple[int, int]]:
    """All pairs ``i < j`` whose hashes and thumbnails are both within the thresholds."""
    pairs: list[tuple[int, int]] = []
    n = len(hashes)
    flat = thumbs.reshape(n, -1).astype(np.int16)
    for start in range(0, n, chunk):
        block = hashes[start : start + chunk]
        dist = np.bitwise_count(block[:, None] ^ hashes[None, :])
        ii, jj = np.nonzero(dist <= max_hamming)
        for i, j in zip((ii + start).tolist(), jj.tolist(), strict=True):
            if i < j and float(np.abs(flat[i] - flat[j]).mean()) <= max_thumb_diff:
                pairs.append((i, j))
    return pairs


def assign(sizes: Mapping[str, int], ratios: Mapping[str, float], seed: int) -> dict[str, str]:
    """Greedy group → split: biggest groups first, each to the split furthest below its target."""
    order = sorted(sizes)
    random.Random(seed).shuffle(order)
    order.sort(key=lambda g: -sizes[g])
    total = sum(sizes.values())
    filled = dict.fromkeys(ratios, 0)
    out: dict[str, str] = {}
    for g in order:
        name = max(ratios, key=lambda s: (ratios[s] * total - filled[s]) / ratios[s])
        out[g] = name
        filled[name] += sizes[g]
    return out


def split(
    folder: Path,
    by: SplitBy,
    *,
    ratios: Mapping[str, float],
    pattern: str | None = None,
    meta_path: Path | None = None,
    out_dir: Path | None = None,
    seed: int = 0,
    max_hamming: int = 4,
    max_thumb_diff: float = 6.0,
) -> SplitResult:
    """Split ``folder/images`` into ``out_dir/<name>.txt`` lists (default ``folder/splits``).

    ``max_hamming`` < 0 switches the near-duplicate check off.
    """
    if by not in SPLIT_BY:
        raise UsageError(f"--by must be one of {', '.join(SPLIT_BY)}, got {by!r}")
    images = list_images(folder / "images")
    if not images:
        raise InputError(f"{folder / 'images'}: no images")
    meta_file = meta_path or folder / "meta.csv"
    meta = read_meta(meta_file) if meta_file.exists() else None
    if meta_path is not None and meta is None:
        raise InputError(f"{meta_path}: no such file")
    keys = group_keys([p.stem for p in images], by, meta=meta, pattern=pattern)

    parent = {k: k for k in keys}

    def find(k: str) -> str:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    pairs: list[tuple[int, int]] = []
    merged = 0
    if max_hamming >= 0:
        hashes, thumbs = thumbnails(images)
        pairs = near_duplicate_pairs(
            hashes, thumbs, max_hamming=max_hamming, max_thumb_diff=max_thumb_diff
        )
        for i, j in pairs:
            a, b = find(keys[i]), find(keys[j])
            if a != b:
                parent[max(a, b)] = min(a, b)
                merged += 1
    roots = [find(k) for k in keys]
    sizes: dict[str, int] = {}
    for r in roots:
        sizes[r] = sizes.get(r, 0) + 1
    where = assign(sizes, ratios, seed)
    out = out_dir or folder / "splits"
    out.mkdir(parents=True, exist_ok=True)
    lists: dict[str, list[str]] = {name: [] for name in ratios}
    groups: dict[str, set[str]] = {name: set() for name in ratios}
    for img, key, root in zip(images, keys, roots, strict=True):
        lists[where[root]].append(f"images/{img.name}")
        groups[where[root]].add(key)
    for name, lines in lists.items():
        (out / f"{name}.txt").write_text("".join(x + "\n" for x in lines), encoding="utf-8")
    split_of = [where[r] for r in roots]
    leaks = sum(1 for i, j in pairs if split_of[i] != split_of[j])
    if leaks:  # unreachable by construction; a guard against a future edit
        raise RuntimeError(f"{leaks} near-duplicate pairs straddle splits")
    return SplitResult(
        out,
        {k: len(v) for k, v in lists.items()},
        {k: len(v) for k, v in groups.items()},
        merged,
        len(pairs),
    )
