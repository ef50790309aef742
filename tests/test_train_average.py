"""Uniform checkpoint averages (`sard.train.average`): the arithmetic on numpy, bad input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sard.errors import InputError, UsageError
from sard.train.average import average_state, main


def _float(a: np.ndarray) -> bool:
    return bool(np.issubdtype(a.dtype, np.floating))


def _states(n: int, seed: int) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [
        {"conv.w": rng.normal(size=(4, 3, 3, 3)), "bn.b": rng.normal(size=(4,)),
         "bn.num_batches_tracked": np.array(100 * (i + 1), np.int64)}
        for i in range(n)
    ]  # fmt: skip


@given(n=st.integers(2, 5), seed=st.integers(0, 999))
def test_each_float_tensor_is_the_mean_and_counters_are_the_last(n: int, seed: int) -> None:
    states = _states(n, seed)
    out = average_state(states, is_float=_float)
    for key in ("conv.w", "bn.b"):
        np.testing.assert_allclose(out[key], np.mean([s[key] for s in states], axis=0))
    assert out["bn.num_batches_tracked"] == 100 * n


def test_identical_checkpoints_average_to_themselves() -> None:
    state = _states(1, 3)[0]
    out = average_state([state, state, state], is_float=_float)
    np.testing.assert_allclose(out["conv.w"], state["conv.w"])


def test_one_checkpoint_is_not_an_average() -> None:
    with pytest.raises(UsageError, match="at least two"):
        average_state(_states(1, 0), is_float=_float)


def test_different_architectures_are_refused() -> None:
    a, b = _states(2, 1)
    b["conv.w"] = np.zeros((8, 3, 3, 3))
    with pytest.raises(InputError, match=r"checkpoint 2 is not the same architecture: conv\.w"):
        average_state([a, b], is_float=_float)
    a, b = _states(2, 1)
    b["extra"] = np.zeros(1)
    with pytest.raises(InputError, match="extra differs"):
        average_state([a, b], is_float=_float)


def test_the_tool_refuses_a_single_input_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["out.pt", "only.pt"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "sard: error: an average needs at least two checkpoints, got 1"


@pytest.mark.torch
def test_average_checkpoints_writes_the_mean(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from sard.train.average import average_checkpoints

    def save(seed: int) -> tuple[str, Any]:
        torch.manual_seed(seed)
        net = torch.nn.Sequential(torch.nn.Conv2d(3, 2, 1), torch.nn.BatchNorm2d(2))
        path = tmp_path / f"e{seed}.pt"
        torch.save({"ema": net, "model": None, "epoch": seed}, path)
        return str(path), net

    (p1, n1), (p2, n2) = save(1), save(2)
    average_checkpoints([p1, p2], str(tmp_path / "avg.pt"))
    out = torch.load(tmp_path / "avg.pt", weights_only=False)
    assert out["epoch"] == 2 and out["weight_average"] == [p1, p2]
    want = ((n1.state_dict()["0.weight"] + n2.state_dict()["0.weight"]) / 2).half().float()
    torch.testing.assert_close(out["ema"].float().state_dict()["0.weight"], want)
    with pytest.raises(InputError, match="no such checkpoint"):
        average_checkpoints([p1, str(tmp_path / "gone.pt")], str(tmp_path / "x.pt"))
