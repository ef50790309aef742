"""Helpers shared by the training-recipe tests (`sard model train` without Ultralytics)."""

from __future__ import annotations

from pathlib import Path

from sard.cli.main import _Parser
from sard.train.cli import register_train


def run_train_cli(argv: list[str]) -> int:
    """``sard model …`` through the real parser and handler (a SardError propagates)."""
    parser = _Parser(prog="sard")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    model = sub.add_parser("model")
    register_train(model.add_subparsers(dest="model_command", parser_class=_Parser))
    args = parser.parse_args(argv)
    code: int = args.handler(args)
    return code


def train_inputs(tmp_path: Path) -> tuple[Path, Path]:
    """A one-class (person) data yaml and a starting checkpoint file (its bytes are not read)."""
    data = tmp_path / "d.yaml"
    data.write_text("path: /x\ntrain: train.txt\nval: eval.txt\nnames:\n  0: person\n")
    weights = tmp_path / "w.pt"
    weights.write_bytes(b"not really a checkpoint")
    return data, weights
