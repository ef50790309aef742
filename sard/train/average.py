"""Uniform weight average of checkpoints of one training run (a "model soup").

Wortsman et al., "Model soups" (ICML 2022): checkpoints late in one run lie in one basin, and
their mean is often at least as good as any of them. For sard this is how the committed thermal
model was made (docs/models.md, `soup9`: the ends of the last three epochs of a 1280 stage).
Every float tensor is averaged; integer ones (BatchNorm's step counter) are the last input's,
whose checkpoint dict is kept for the rest. ``python -m sard.train.average OUT A.pt B.pt …`` runs
with the training extra's Python; `average_state` is the arithmetic on any array type.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

from sard.errors import InputError, UsageError
from sard.train.checkpoint import is_float, load_net, run_tool, save_net

A = TypeVar("A")


def average_state(
    states: Sequence[Mapping[str, A]], *, is_float: Callable[[A], bool]
) -> dict[str, A]:
    """The tensor-by-tensor mean of ``states`` (summed in order, then divided, as a soup is
    usually made); every state must have the same keys and shapes."""
    if len(states) < 2:
        raise UsageError(f"an average needs at least two checkpoints, got {len(states)}")
    first = states[0]
    for i, state in enumerate(states[1:], start=2):
        if set(state) != set(first):
            odd = sorted(set(state) ^ set(first))[0]
            raise InputError(f"checkpoint {i} is not the same architecture: {odd} differs")
        for key, t in state.items():
            if tuple(getattr(t, "shape", ())) != tuple(getattr(first[key], "shape", ())):
                raise InputError(f"checkpoint {i} is not the same architecture: {key} differs")
    out: dict[str, A] = {}
    for key, t in states[-1].items():
        if is_float(t):
            total: Any = states[0][key]
            for state in states[1:]:
                total = total + state[key]
            out[key] = total / len(states)
        else:
            out[key] = t
    return out


def average_checkpoints(paths: Sequence[str], out_path: str) -> str:
    """Write the average of ``paths`` as an Ultralytics checkpoint (needs torch)."""
    if len(paths) < 2:
        raise UsageError(f"an average needs at least two checkpoints, got {len(paths)}")
    nets = [load_net(p) for p in paths]
    ckpt, last = nets[-1]
    last.load_state_dict(average_state([n.state_dict() for _, n in nets], is_float=is_float))
    save_net(ckpt, last, out_path, {"weight_average": list(paths)})
    return f"{out_path}: the mean of {len(paths)} checkpoints ({', '.join(paths)})"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sard.train.average", description=__doc__)
    parser.add_argument("out", help="averaged checkpoint to write")
    parser.add_argument("inputs", nargs="+", help="checkpoints of one run (two or more)")
    args = parser.parse_args(argv)
    return run_tool(lambda: average_checkpoints(args.inputs, args.out))


if __name__ == "__main__":
    sys.exit(main())
