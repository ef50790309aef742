"""`sard model train` — fine-tune a detector with the Ultralytics CLI (optional ``sard[train]``).

Registered by ``sard/cli/model.py`` through `register_train`. ``--dry-run`` prints the plan (the
exact command lines and environment) without needing Ultralytics installed.
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

from sard.errors import EXIT_OK, RuntimeFailure
from sard.output import emit_json, emit_line
from sard.train.artefacts import finish
from sard.train.recipe import (
    PROFILES,
    build_plan,
    commands,
    parse_overrides,
    prepare_dataset,
)


def register_train(model_sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``train`` to the ``sard model`` subcommands."""
    p = model_sub.add_parser(
        "train", help="fine-tune a detector (needs sard[train])", description=__doc__
    )
    p.add_argument(
        "--data",
        type=Path,
        required=True,
        help="Ultralytics data yaml, or a sard dataset folder with splits/train.txt "
        "and splits/val.txt (or eval.txt); a folder gets a scratch copy of symlinks",
    )
    p.add_argument(
        "--from",
        dest="weights",
        type=Path,
        required=True,
        help="starting Ultralytics checkpoint (.pt, by file path)",
    )
    p.add_argument(
        "--stage2",
        type=Path,
        default=None,
        help="second-stage data (yaml or folder), trained from stage 1's last.pt",
    )
    p.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default="paper",
        help="hyper-parameter profile (paper = Table V)",
    )
    p.add_argument("--project", type=Path, default=Path("runs/train"), help="run folder")
    p.add_argument("--name", default="sard", help="run and model name")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for the ONNX, manifest and model card (default PROJECT/NAME/export)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra or overriding Ultralytics train argument (repeatable)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (runs the yolo CLI through a launcher that sets them)",
    )
    p.add_argument(
        "--wise",
        type=float,
        default=None,
        metavar="ALPHA",
        help="WiSE-FT: export (1 - ALPHA) x the --from weights + ALPHA x the fine-tune, which "
        "keeps what the base knew (docs/models.md: 0.3 for the RGB model)",
    )
    p.add_argument("--yolo", default=None, help="path of the yolo executable")
    p.add_argument(
        "--resume",
        action="store_true",
        help="skip stages that finished; continue an interrupted one from its last.pt",
    )
    p.add_argument("--dry-run", action="store_true", help="print the plan, run nothing")
    p.add_argument("--json", action="store_true", help="print the plan/result as JSON")
    p.set_defaults(handler=run_train)


def _data(path: Path, project: Path, tag: str, dry_run: bool) -> Path:
    if path.is_dir():
        scratch = project.resolve() / f"data-{tag}"
        return scratch / "data.yaml" if dry_run else prepare_dataset(path, scratch)
    return path


def run_train(args: argparse.Namespace) -> int:
    overrides = parse_overrides(args.overrides)
    data = _data(args.data, args.project, "stage1", args.dry_run)
    stage2 = _data(args.stage2, args.project, "stage2", args.dry_run) if args.stage2 else None
    plan = build_plan(
        data,
        args.weights,
        profile=args.profile,
        stage2=stage2,
        project=args.project,
        name=args.name,
        out_dir=args.out,
        overrides=overrides,
        yolo=args.yolo,
        threads=args.threads,
        wise=args.wise,
        check_inputs=not args.dry_run or not args.data.is_dir(),
    )
    if args.dry_run:
        if args.json:
            emit_json({"dry_run": True, "resume": args.resume, **plan.as_dict()})
        else:
            chosen = dict((s.name, a) for s, a in commands(plan, args.resume))
            for step in plan.steps:
                argv = chosen.get(step.name, ())
                if argv is None:
                    emit_line(f"# {step.name}: finished earlier, skipped")
                else:
                    emit_line(" ".join(argv) if argv else f"# {step.action}")
        return EXIT_OK
    for step, argv in commands(plan, args.resume):
        if argv is None:
            emit_line(f"{step.name}: finished earlier, skipped (--resume)")
            continue
        if step.done:  # a stage run again is unfinished until it exits 0 (a stale marker lies)
            Path(step.done).unlink(missing_ok=True)
        try:
            proc = subprocess.run(argv, env=dict(plan.env), check=False)
        except FileNotFoundError as err:
            raise RuntimeFailure(
                f"{argv[0]}: not found; install the training extra: pip install 'sard[train]'"
            ) from err
        if proc.returncode != 0:
            raise RuntimeFailure(f"{step.name} failed with exit code {proc.returncode}")
        if step.done:
            Path(step.done).parent.mkdir(parents=True, exist_ok=True)
            Path(step.done).touch()
    result = finish(plan)
    if args.json:
        emit_json(result)
    else:
        emit_line(f"{result['onnx']}: manifest {result['manifest']}, card {result['card']}")
    return EXIT_OK
