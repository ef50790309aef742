"""WiSE-FT: mix a fine-tune's weights with those it started from, to keep what the base knew.

Wortsman et al., "Robust fine-tuning of zero-shot models" (CVPR 2022): fine-tuning on one
domain forgets the others, while the straight line between the two weight vectors,
``(1 - alpha) * base + alpha * tuned``, keeps most of the new domain's gain and most of the
base's robustness. For sard this is the RGB case of docs/models.md: a COCO detector fine-tuned
on sea swimmers loses people on land; the mix keeps both (no land training data exists here).

A person fine-tune has fewer classes than its COCO base, so the score convolutions differ in
their first dimension. The base's rows for the tuned classes (matched by name) are taken: an
Ultralytics head scores each class with its own sigmoid, so those rows alone are exactly the
base model's scores for those classes.

`mix_state` is the arithmetic on any array type (tested with numpy). ``python -m
sard.train.wise`` is the step `sard model train --wise` runs with the training extra's Python;
torch is imported only there, never by the runtime.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

from sard.errors import InputError, UsageError
from sard.train.checkpoint import is_float, load_net, run_tool, save_net

A = TypeVar("A")


def check_alpha(alpha: float) -> float:
    """``alpha`` if it is a weight of the tuned model in (0, 1]; else a one-line `UsageError`."""
    if not math.isfinite(alpha) or not 0.0 < alpha <= 1.0:
        raise UsageError(
            f"WiSE-FT alpha (--wise) must be in (0, 1], the tuned model's share; got {alpha}"
        )
    return alpha


def class_rows(base_names: Sequence[str], tuned_names: Sequence[str]) -> list[int]:
    """For each tuned class, the index of the base class of the same name (case-insensitive)."""
    index = {n.lower(): i for i, n in reversed(list(enumerate(base_names)))}
    missing = [n for n in tuned_names if n.lower() not in index]
    if missing:
        raise InputError(
            f"the base model has no class {', '.join(map(repr, missing))} "
            f"(its classes: {', '.join(base_names[:10])}{', …' if len(base_names) > 10 else ''})"
        )
    return [index[n.lower()] for n in tuned_names]


def mix_state(
    base: Mapping[str, A],
    tuned: Mapping[str, A],
    alpha: float,
    *,
    rows: Sequence[int],
    n_base_classes: int,
    is_float: Callable[[A], bool],
    take_rows: Callable[[A, Sequence[int]], A],
) -> dict[str, A]:
    """``(1 - alpha) * base + alpha * tuned`` per tensor, with the tuned model's keys.

    A tensor whose first dimension is the base's class count where the tuned one has
    ``len(rows)`` is cut to ``rows`` first; other shape differences mean the two are not the
    same architecture (an `InputError`). Non-float tensors (BatchNorm's step counter) are the
    tuned model's.
    """
    check_alpha(alpha)
    missing = sorted(set(tuned) - set(base))
    if missing:
        raise InputError(f"not the same architecture: the base lacks {missing[0]}")
    out: dict[str, A] = {}
    for key, t in tuned.items():
        b = base[key]
        tshape, bshape = tuple(getattr(t, "shape", ())), tuple(getattr(b, "shape", ()))
        if tshape != bshape:
            if (
                bshape[:1] == (n_base_classes,)
                and tshape[:1] == (len(rows),)
                and bshape[1:] == tshape[1:]
            ):
                b = take_rows(b, rows)
            else:
                raise InputError(f"not the same architecture: {key} is {bshape} vs {tshape}")
        mixed: Any = b * (1.0 - alpha) + t * alpha if is_float(t) else t  # type: ignore[operator]
        out[key] = mixed
    return out


def _names(net: Any) -> list[str]:
    names = net.names
    return [names[i] for i in sorted(names)] if isinstance(names, dict) else list(names)


def merge_checkpoints(base_path: str, tuned_path: str, alpha: float, out_path: str) -> str:
    """Write an Ultralytics checkpoint with the mixed weights (needs torch); returns a summary."""
    _, base = load_net(base_path)
    ckpt, tuned = load_net(tuned_path)
    base_names, tuned_names = _names(base), _names(tuned)
    rows = class_rows(base_names, tuned_names)
    mixed = mix_state(
        base.state_dict(),
        tuned.state_dict(),
        alpha,
        rows=rows,
        n_base_classes=len(base_names),
        is_float=is_float,
        take_rows=lambda t, r: t[list(r)],
    )
    tuned.load_state_dict(mixed)
    save_net(ckpt, tuned, out_path, {"wise_ft": {"base": base_path, "tuned": tuned_path,
                                                 "alpha": alpha}})  # fmt: skip
    return f"{out_path}: {1 - alpha:g} × {base_path} + {alpha:g} × {tuned_path} (rows {rows})"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sard.train.wise", description=__doc__)
    parser.add_argument("--base", required=True, help="checkpoint the fine-tune started from")
    parser.add_argument("--tuned", required=True, help="the fine-tuned checkpoint")
    parser.add_argument("--alpha", type=float, required=True, help="the tuned model's share")
    parser.add_argument("--out", required=True, help="mixed checkpoint to write")
    args = parser.parse_args(argv)
    return run_tool(
        lambda: merge_checkpoints(args.base, args.tuned, check_alpha(args.alpha), args.out)
    )


if __name__ == "__main__":
    sys.exit(main())
