"""Reading and writing Ultralytics checkpoints for the weight-space tools (needs torch).

Shared by `sard.train.wise` and `sard.train.average`, which the training extra's Python runs as
``python -m …``; torch is imported here on first use, never by sard's runtime.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

from sard.errors import EXIT_OK, EXIT_RUNTIME, InputError, SardError
from sard.output import emit_error, emit_line


def torch_module() -> Any:
    return importlib.import_module("torch")


def load_net(path: str) -> tuple[dict[str, Any], Any]:
    """The checkpoint dict and its network in float (the EMA weights where there are some)."""
    torch = torch_module()
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError as err:
        raise InputError(f"{path}: no such checkpoint") from err
    except Exception as err:  # pickle, zip and torch errors alike: not a checkpoint
        reason = str(err).strip().splitlines()[0][:200] if str(err).strip() else type(err)
        raise InputError(f"{path}: not a readable checkpoint: {reason}") from err
    model = None
    if isinstance(ckpt, dict):  # an empty Sequential is falsy: test for None, not truth
        model = ckpt.get("ema") if ckpt.get("ema") is not None else ckpt.get("model")
    if model is None:
        raise InputError(f"{path}: not an Ultralytics checkpoint (no model or ema)")
    return ckpt, model.float()


def save_net(ckpt: dict[str, Any], net: Any, out: str, provenance: Mapping[str, Any]) -> None:
    """``ckpt`` with ``net`` as its (half-precision) weights, no optimizer state, and a record
    of how the weights were made under ``provenance``'s keys."""
    ckpt.update(ema=net.half(), model=None, optimizer=None, updates=None, **provenance)
    torch_module().save(ckpt, out)


def is_float(t: Any) -> bool:
    return bool(t.dtype.is_floating_point)


def run_tool(work: Callable[[], str]) -> int:
    """Run a tool's work; its summary on stdout, a `SardError` or OSError as one line."""
    try:
        summary = work()
    except SardError as err:
        emit_error(str(err))
        return err.exit_code
    except OSError as err:  # an unwritable output
        emit_error(f"{err.filename or 'checkpoint'}: {err.strerror or err}")
        return EXIT_RUNTIME
    emit_line(summary)
    return EXIT_OK
