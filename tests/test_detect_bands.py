"""The float letterbox converted in row bands side by side (`sard.detect.preprocess`): however
the rows are split and wherever the pixels are read from, the blob is the plain one."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sard.detect import preprocess
from sard.detect.manifest import Manifest
from sard.detect.preprocess import Letterboxer, fit, subsampled


def _plain(frame: np.ndarray, man: Manifest, in_w: int, in_h: int) -> np.ndarray:
    """The letterbox written the obvious way: bilinear resize, reorder, scale, pad."""
    src_h, src_w = frame.shape[:2]
    _, w, h, pad_x, pad_y = fit(src_w, src_h, in_w, in_h, man.letterbox == "center")
    mult = np.float32(1 / 255 if man.scale == "div255" else 1)
    blob = np.full((1, 3, in_h, in_w), np.float32(man.pad_value) * mult, np.float32)
    resized = cv2.resize(np.ascontiguousarray(frame), (w, h), interpolation=cv2.INTER_LINEAR)
    if man.channel_order == "rgb":
        resized = resized[..., ::-1]
    planes = resized.transpose(2, 0, 1).astype(np.float32)
    if mult != 1:
        planes *= mult
    blob[0, :, pad_y : pad_y + h, pad_x : pad_x + w] = planes
    return blob


@settings(max_examples=100, deadline=None)
@given(
    w=st.integers(4, 120), h=st.integers(4, 90), k=st.sampled_from([1, 2, 3, 5]),
    exact=st.booleans(), extra=st.integers(0, 20), in_w=st.sampled_from([32, 48, 64]),
    bands=st.integers(1, 6), tile=st.booleans(), rgb=st.booleans(), div255=st.booleans(),
    centred=st.booleans(), seed=st.integers(0, 99),
)  # fmt: skip
def test_banded_letterbox_is_the_plain_one(  # noqa: PLR0917
    w: int, h: int, k: int, exact: bool, extra: int, in_w: int, bands: int, tile: bool,
    rgb: bool, div255: bool, centred: bool, seed: int,
) -> None:  # fmt: skip
    """A frame k times the input's width (``exact``: the image fills it, so an odd k reads
    the subsampled view) or any input size; tile views of a bigger frame (strided rows); any
    band count: equal to the plain letterbox, value for value, also on the reused blob."""
    man = Manifest(head="yolox", channel_order="rgb" if rgb else "bgr",
                   scale="div255" if div255 else "raw",
                   letterbox="center" if centred else "top-left", pad_value=seed)  # fmt: skip
    in_w, in_h = (w, h + extra) if exact else (in_w, 32 + extra)
    rng = np.random.default_rng(seed)
    frame = rng.integers(0, 256, (h * k + 7, w * k + 5, 3), dtype=np.uint8)
    view = frame[3 : 3 + h * k, 2 : 2 + w * k] if tile else frame[: h * k, : w * k].copy()
    if exact and k % 2:
        assert subsampled(view, w, h) is not None
    lb = Letterboxer(man, in_w, in_h, bands=bands)
    got, _ = lb(view)
    np.testing.assert_array_equal(got, _plain(view, man, in_w, in_h))
    flipped = np.ascontiguousarray(view[::-1])
    again, _ = lb(flipped)  # the reused blob, other content
    np.testing.assert_array_equal(again, _plain(flipped, man, in_w, in_h))


def test_the_subsampled_view_is_what_the_exact_resize_keeps() -> None:
    frame = np.random.default_rng(3).integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    view = subsampled(frame, 640, 360)
    assert view is not None and view.shape == (360, 640, 3)
    assert np.shares_memory(view, frame)  # no copy
    np.testing.assert_array_equal(
        view, cv2.resize(frame, (640, 360), interpolation=cv2.INTER_LINEAR)
    )
    assert subsampled(frame, 960, 540) is None  # factor 2: bilinear averages, no view


def test_a_1080p_frame_is_split_into_bands_and_the_helpers_leave_when_idle(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(preprocess, "MAX_BANDS", 2)
    monkeypatch.setattr(preprocess, "HELPER_IDLE_S", 0.2)
    man = Manifest(head="yolox", channel_order="bgr", scale="raw")
    frame = np.random.default_rng(4).integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    seen: list[str] = []
    real = Letterboxer._convert_rows

    def spy(self: Letterboxer, *args: object) -> None:
        seen.append(threading.current_thread().name)
        real(self, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(Letterboxer, "_convert_rows", spy)
    blob, _ = Letterboxer(man, 640, 384)(frame)
    np.testing.assert_array_equal(blob, _plain(frame, man, 640, 384))
    assert sorted(seen) == sorted([threading.current_thread().name, "sard-letterbox"])
    deadline = time.monotonic() + 5
    while any(t.name == "sard-letterbox" for t in threading.enumerate()):
        assert time.monotonic() < deadline, "the band helper did not leave when idle"
        time.sleep(0.05)


def test_a_failing_band_raises_in_the_caller() -> None:
    helpers = preprocess._BandHelpers(1)

    def boom() -> None:
        raise ValueError("band failed")

    with pytest.raises(ValueError, match="band failed"):
        helpers.submit(boom).result(timeout=5)
    assert helpers.submit(lambda: None).result(timeout=5) is None  # and the helper goes on
