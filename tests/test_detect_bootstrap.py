"""Bootstrap intervals: the re-scoring agrees with faster-coco-eval, and the intervals behave."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sard.detect.bootstrap import ImageMatches, average_precision, bootstrap, paired
from sard.detect.eval import EvalResult, Sample, evaluate
from sard.detect.matches import load_matches, save_matches
from sard.errors import InputError

W, H = 160, 120
Box = tuple[float, float, float, float]
Found = list[tuple[Box, float]]


@pytest.fixture(scope="module")
def blank(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("bootstrap") / "blank.png"
    cv2.imwrite(str(path), np.zeros((H, W, 3), np.uint8))
    return path


def _xyxy(cx: float, cy: float, w: float, h: float) -> Box:
    return ((cx - w / 2) * W, (cy - h / 2) * H, (cx + w / 2) * W, (cy + h / 2) * H)


normalised_box = st.tuples(
    st.floats(0.15, 0.85), st.floats(0.15, 0.85), st.floats(0.05, 0.3), st.floats(0.05, 0.3)
)
score = st.floats(0.001, 1.0)


@st.composite
def scenes(draw: st.DrawFn) -> list[tuple[list[Box], Found]]:
    """Per image: person boxes, and detections near some of them plus stray ones."""
    out = []
    for _ in range(draw(st.integers(1, 6))):
        truth = draw(st.lists(normalised_box, max_size=4))
        found: Found = []
        for cx, cy, w, h in truth:
            if draw(st.booleans()):
                dx, dy = draw(st.floats(-0.08, 0.08)), draw(st.floats(-0.08, 0.08))
                found.append((_xyxy(cx + dx, cy + dy, w, h), draw(score)))
        found += [(_xyxy(*b), draw(score)) for b in draw(st.lists(normalised_box, max_size=3))]
        out.append((truth, found))
    return out


def _evaluate(blank: Path, scene: list[tuple[list[Box], Found]], conf: float) -> EvalResult:
    samples = [Sample(blank, truth) for truth, _ in scene]
    answers = iter(found for _, found in scene)
    return evaluate(lambda frame: next(answers), samples, conf, progress=False)


def _pooled(matches: tuple[ImageMatches, ...]) -> float:
    scores = np.concatenate([m.scores for m in matches])
    tp = np.concatenate([m.tp[0] for m in matches])
    return average_precision(scores, tp, sum(m.instances for m in matches))


@settings(max_examples=60, deadline=None)
@given(scene=scenes(), conf=st.floats(0.05, 0.9))
def test_rescoring_reproduces_faster_coco_eval(
    blank: Path, scene: list[tuple[list[Box], Found]], conf: float
) -> None:
    """mAP@0.5, mAP@0.5:0.95 and P/R re-computed from the kept matches equal faster-coco-eval's."""
    r = _evaluate(blank, scene, conf)
    assert len(r.matches) == len(scene)
    if r.instances == 0:
        return  # COCO has no AP without persons
    assert _pooled(r.matches) == pytest.approx(r.map50, abs=1e-9)
    whole = bootstrap(r.matches, conf, resamples=1)
    assert whole.map50.value == pytest.approx(r.map50, abs=1e-9)
    assert whole.map50_95.value == pytest.approx(r.map50_95, abs=1e-9)
    assert whole.precision.value == pytest.approx(r.precision)
    assert whole.recall.value == pytest.approx(r.recall)


def _matches(rng: np.random.Generator, images: int, skill: float) -> list[ImageMatches]:
    """Synthetic matches: each person found with probability ``skill``, plus a stray box."""
    out = []
    for _ in range(images):
        n = int(rng.integers(0, 4))
        hits = rng.random(n) < skill
        scores = np.concatenate([rng.uniform(0.4, 1.0, int(hits.sum())), rng.uniform(0, 0.6, 1)])
        tp = np.concatenate([np.ones(int(hits.sum()), bool), [False]])
        out.append(ImageMatches(scores, tp, n))
    return out


def test_interval_brackets_the_value_and_narrows_with_more_images() -> None:
    rng = np.random.default_rng(1)
    small = _matches(rng, 40, 0.7)
    b = bootstrap(small, 0.25, resamples=400, seed=2)
    for iv in (b.map50, b.precision, b.recall):
        assert iv.low <= iv.value <= iv.high
    assert b.map50.high - b.map50.low > 0.02  # 40 images leave real doubt
    big = bootstrap(small * 16, 0.25, resamples=400, seed=2)  # same rates, 16x the images
    assert big.map50.value == pytest.approx(b.map50.value)
    width = (b.map50.high - b.map50.low, big.map50.high - big.map50.low)
    assert width[1] < 0.4 * width[0]  # ~1/sqrt(16) of the width


def test_same_seed_same_interval_other_seed_other_draws() -> None:
    matches = _matches(np.random.default_rng(3), 30, 0.6)
    a = bootstrap(matches, 0.25, resamples=200, seed=7)
    again = bootstrap(matches, 0.25, resamples=200, seed=7)
    assert (a.map50, a.precision, a.recall) == (again.map50, again.precision, again.recall)
    assert a.map50 != bootstrap(matches, 0.25, resamples=200, seed=8).map50
    assert np.isnan(a.map50_95.value)  # only the 0.5 verdicts were given


def test_paired_difference() -> None:
    rng = np.random.default_rng(4)
    truth = [int(rng.integers(1, 4)) for _ in range(60)]

    def model(skill: float, seed: int) -> list[ImageMatches]:
        r = np.random.default_rng(seed)
        out = []
        for n in truth:
            hits = r.random(n) < skill
            scores = np.concatenate([r.uniform(0.5, 1.0, int(hits.sum())), r.uniform(0, 0.7, 2)])
            tp = np.arange(scores.size) < hits.sum()
            out.append(ImageMatches(scores, np.tile(tp, (10, 1)), n))  # same at every IoU
        return out

    strong, weak = model(0.9, 5), model(0.4, 6)
    d = paired(strong, weak, resamples=300)
    assert d.map50.value > 0 and d.map50.low > 0 and d.a_better == 1.0
    strict = (d.map50_95.value, d.map50_95.low, d.map50_95.high)
    assert strict == pytest.approx((d.map50.value, d.map50.low, d.map50.high))  # all IoUs agreed
    same = paired(strong, strong, resamples=50)
    assert (same.map50.value, same.map50.low, same.map50.high, same.a_better) == (0, 0, 0, 0)
    with pytest.raises(ValueError, match="60 and 59 images"):
        paired(strong, weak[1:])


def test_edges() -> None:
    empty = np.zeros(0)
    assert average_precision(empty, empty.astype(bool), 3) == 0.0
    assert np.isnan(average_precision(empty, empty.astype(bool), 0))
    one = ImageMatches(np.array([0.9]), np.array([True]), 1)
    assert average_precision(one.scores, one.tp, 1) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="at least 1"):
        bootstrap([one], 0.25, resamples=0)
    with pytest.raises(ValueError, match="no images"):
        bootstrap([], 0.25)


def test_saved_matches_round_trip_and_shape_checks(tmp_path: Path) -> None:
    ten = np.tile(np.array([True, False]), (10, 1))
    matches = [ImageMatches(np.array([0.9, 0.3]), ten, 1, "a.jpg"),
               ImageMatches(np.zeros(0), np.zeros((10, 0), bool), 2, "b.jpg")]  # fmt: skip
    path = tmp_path / "m.json"
    save_matches(path, {"conf": 0.25, "model": "m.onnx"}, matches)
    record, back = load_matches(path)
    assert record["model"] == "m.onnx" and [m.image for m in back] == ["a.jpg", "b.jpg"]
    assert all(np.array_equal(m.tp, n.tp) and np.array_equal(m.scores, n.scores)
               for m, n in zip(matches, back, strict=True))  # fmt: skip
    doc = json.loads(path.read_text())
    doc["images"][0]["tp"] = [[True]] * 10  # one verdict per row for two scores
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="corrupt matches file"):
        load_matches(path)
