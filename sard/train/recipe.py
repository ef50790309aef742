"""The fine-tuning recipe: profiles, offline settings and the ``yolo`` command lines it runs.

A *plan* is the list of steps `sard model train` runs (or prints with ``--dry-run``): stage 1
training, optional stage 2 from stage 1's ``last.pt``, an optional WiSE-FT mix, ONNX export, the
sard manifest and the model card. With ``--resume`` a stage that finished is skipped and one that
was interrupted continues from its ``last.pt``. ``last.pt`` is used, not ``best.pt``, because
the val split may be an eval split (``best.pt`` would be picked on it).

Ultralytics pitfalls the recipe handles (measured on the 2-core development machine, see
``../shared/models/MODELS.md``): it downloads fonts and weights unless ``YOLO_OFFLINE=1`` and
``YOLO_CONFIG_DIR`` are set; glibc's allocator churn doubles CPU step time unless the
``MALLOC_*`` variables below are set; it writes ``labels.cache`` beside ``labels/`` (so
`prepare_dataset` builds a scratch folder of symlinks); its split-list lines resolve against the
current directory unless prefixed ``./``; and it gives torch ``cpu_count - 1`` threads, which the
CLI cannot change (``threads`` runs the CLI through a two-line launcher that can).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from sard.errors import InputError, UsageError
from sard.train.wise import check_alpha


@dataclass(frozen=True, slots=True)
class Profile:
    """Hyper-parameters of one training stage, as Ultralytics ``key=value`` arguments."""

    name: str
    description: str
    args: Mapping[str, str | int | float | bool]
    threads: int | None = None
    """torch threads via the launcher (None: Ultralytics' default, cpu_count - 1)."""


PAPER = Profile(
    "paper",
    "Table V of the paper: 50 epochs, 960 px, batch 16, AdamW lr 0.001, patience 20, "
    "mosaic 1.0, mixup 0.1, fixed seed",
    {
        "epochs": 50,
        "imgsz": 960,
        "batch": 16,
        "optimizer": "AdamW",
        "lr0": 0.001,
        "patience": 20,
        "mosaic": 1.0,
        "mixup": 0.1,
        "seed": 0,
        "deterministic": True,
    },
)
CPU_QUICK = Profile(
    "cpu-quick",
    "what fits a shared 2-core CPU in about an hour (the HIT-UAV thermal run of docs/models.md): "
    "640 px, batch 8 without gradient accumulation (138 optimizer steps per 1,100 images instead "
    "of ~17), AdamW lr 5e-4 cosine, no warm-up, last epoch without mosaic, 2 epochs",
    {
        "epochs": 2,
        "imgsz": 640,
        "batch": 8,
        "nbs": 8,
        "optimizer": "AdamW",
        "lr0": 0.0005,
        "lrf": 0.2,
        "cos_lr": True,
        "warmup_epochs": 0,
        "close_mosaic": 1,
        "mosaic": 1.0,
        "mixup": 0.0,
        "scale": 0.5,
        "hsv_h": 0.0,
        "hsv_s": 0.0,
        "hsv_v": 0.3,
        "seed": 0,
        "workers": 0,
        "device": "cpu",
        "amp": False,
        "save_period": 1,
    },
)
PROFILES: dict[str, Profile] = {p.name: p for p in (PAPER, CPU_QUICK)}

DONE_MARKER = ".sard-stage-done"
"""Written into a stage's run folder when its training command exits 0 (``--resume`` skips it)."""

COMMON_ARGS: Mapping[str, str | int | float | bool] = {"exist_ok": True, "plots": False}
"""Always set: re-runs reuse the run folder; plots need a font download."""

MALLOC_ENV: Mapping[str, str] = {
    "MALLOC_MMAP_MAX_": "0",
    "MALLOC_TRIM_THRESHOLD_": "68719476736",
    "MALLOC_TOP_PAD_": "1073741824",
}

LAUNCHER = (
    "import sys, ultralytics.utils.torch_utils as t; t.NUM_THREADS = int(sys.argv.pop(1)); "
    "from ultralytics.cfg import entrypoint; entrypoint()"
)
"""Runs the ``yolo`` CLI with a chosen torch thread count (``python -c LAUNCHER N detect ...``)."""


@dataclass(frozen=True, slots=True)
class Step:
    """One step of a plan: a subprocess (``argv``) or an in-process action (``action``)."""

    name: str
    argv: tuple[str, ...] = ()
    action: str = ""
    outputs: tuple[str, ...] = ()
    resume_argv: tuple[str, ...] = ()
    """A training stage: the command that continues it from its ``last.pt`` (``--resume``)."""
    done: str = ""
    """A training stage: the marker sard writes when the stage has finished."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "argv": list(self.argv),
            "action": self.action,
            "outputs": list(self.outputs),
            "resume_argv": list(self.resume_argv),
            "done": self.done,
        }


def commands(plan: Plan, resume: bool) -> list[tuple[Step, tuple[str, ...] | None]]:
    """Each subprocess step with what to run now (None: skipped). With ``resume`` a finished
    stage is skipped and a started one continues from its ``last.pt`` (Ultralytics resumes at
    the epoch after the checkpoint's); once a training stage runs, every later stage runs from
    the beginning: its input is new, its old state is stale."""
    out: list[tuple[Step, tuple[str, ...] | None]] = []
    fresh = False
    for step in plan.steps:
        if not step.argv:
            continue
        argv: tuple[str, ...] | None = step.argv
        if resume and step.done and not fresh:
            if Path(step.done).exists():
                argv = None
            elif Path(step.outputs[0]).is_file():
                argv = step.resume_argv
        fresh = fresh or (bool(step.done) and argv is not None)
        out.append((step, argv))
    return out


@dataclass(frozen=True, slots=True)
class Plan:
    steps: tuple[Step, ...]
    env: Mapping[str, str]
    weights: Path
    onnx: Path
    manifest: Path
    card: Path
    profile: Profile
    data: tuple[Path, ...]
    base: Path
    imgsz: int
    extra: Mapping[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "profile": self.profile.name,
            "env": dict(self.env),
            "steps": [s.as_dict() for s in self.steps],
            "weights": str(self.weights),
            "onnx": str(self.onnx),
            "manifest": str(self.manifest),
            "card": str(self.card),
        }


def offline_env(config_dir: Path, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) plus the offline and allocator settings."""
    env = dict(os.environ if base is None else base)
    env.update({"YOLO_OFFLINE": "1", "YOLO_CONFIG_DIR": str(config_dir), **MALLOC_ENV})
    return env


def parse_overrides(items: Sequence[str]) -> dict[str, str]:
    """``KEY=VALUE`` strings (``--set``) → dict; keys must be Ultralytics-style identifiers."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier() or not value:
            raise UsageError(f"--set: expected KEY=VALUE, got {item!r}")
        out[key] = value
    return out


def _yolo_exe(yolo: str | None) -> str:
    return yolo or shutil.which("yolo") or str(Path(sys.executable).with_name("yolo"))


def train_python(yolo: str | None) -> str:
    """The Python beside the ``yolo`` executable: the one that has Ultralytics and torch."""
    python = Path(_yolo_exe(yolo)).with_name("python")
    return str(python) if python.exists() else sys.executable


def yolo_prefix(yolo: str | None, threads: int | None) -> list[str]:
    """The argv prefix running the Ultralytics CLI (``yolo`` or the thread-setting launcher)."""
    if threads is not None:
        return [train_python(yolo), "-c", LAUNCHER, str(threads)]
    return [_yolo_exe(yolo)]


def _kv(args: Mapping[str, Any]) -> list[str]:
    return [f"{k}={v}" for k, v in args.items()]


def build_plan(
    data: Path,
    weights: Path,
    *,
    profile: str = "paper",
    stage2: Path | None = None,
    project: Path = Path("runs/train"),
    name: str = "sard",
    out_dir: Path | None = None,
    overrides: Mapping[str, str] | None = None,
    yolo: str | None = None,
    threads: int | None = None,
    wise: float | None = None,
    check_inputs: bool = True,
) -> Plan:
    """The steps of a stage-1 (and optional stage-2) fine-tune, an optional WiSE-FT mix with
    the starting weights (`sard.train.wise`), export, manifest and card."""
    if wise is not None:
        check_alpha(wise)
    if profile not in PROFILES:
        raise UsageError(f"--profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    prof = PROFILES[profile]
    if threads is not None:
        prof = replace(prof, threads=threads)
    if check_inputs:
        for p in (data, weights, *((stage2,) if stage2 else ())):
            if not p.exists():
                raise InputError(f"{p}: no such file")
        if weights.suffix != ".pt":
            raise InputError(f"{weights}: --from takes an Ultralytics .pt checkpoint")
    project = project.resolve()
    args: dict[str, Any] = {**prof.args, **COMMON_ARGS, **(overrides or {})}
    prefix = yolo_prefix(yolo, prof.threads)
    steps: list[Step] = []
    stages = [(data, f"{name}-stage1" if stage2 else name)]
    if stage2:
        stages.append((stage2, f"{name}-stage2"))
    start = weights
    for i, (yaml, run) in enumerate(stages, start=1):
        argv = [
            *prefix,
            "detect",
            "train",
            f"data={yaml}",
            f"model={start}",
            *_kv(args),
            f"project={project}",
            f"name={run}",
        ]
        last = project / run / "weights" / "last.pt"
        resume = (*prefix, "detect", "train", "resume", f"model={last}")
        done = project / run / DONE_MARKER
        steps.append(Step(f"train-stage{i}", tuple(argv), outputs=(str(last),),
                          resume_argv=resume, done=str(done)))  # fmt: skip
        start = last
    if wise is not None:
        mixed = start.with_name(f"wise-{wise:g}.pt")
        argv = [train_python(yolo), "-m", "sard.train.wise", "--base", str(weights),
                "--tuned", str(start), "--alpha", f"{wise:g}", "--out", str(mixed)]  # fmt: skip
        steps.append(Step("wise-ft", tuple(argv), outputs=(str(mixed),)))
        start = mixed
    imgsz = int(args.get("imgsz", 640))
    onnx = start.with_suffix(".onnx")
    steps.append(
        Step(
            "export-onnx",
            (
                *prefix,
                "export",
                f"model={start}",
                "format=onnx",
                f"imgsz={imgsz}",
                "dynamic=True",
                "simplify=False",
                "opset=17",
            ),
            outputs=(str(onnx),),
        )
    )
    dest = (out_dir or project / name / "export").resolve()
    final = dest / f"{name}.onnx"
    manifest = final.with_suffix(".json")
    card = dest / f"{name}.md"
    steps.append(
        Step(
            "manifest",
            action=f"copy {onnx} to {final}; write {manifest}",
            outputs=(str(final), str(manifest)),
        )
    )
    steps.append(Step("model-card", action=f"write {card}", outputs=(str(card),)))
    env = offline_env(project / "ultralytics-config")
    return Plan(
        tuple(steps),
        env,
        start,
        final,
        manifest,
        card,
        prof,
        tuple(y for y, _ in stages),
        weights,
        imgsz,
        {"wise_alpha": wise} if wise is not None else {},
    )


def prepare_dataset(
    folder: Path,
    scratch: Path,
    *,
    train: str = "train",
    val: str | None = None,
    names: Sequence[str] = ("person",),
) -> Path:
    """A scratch Ultralytics dataset for a sard folder; returns its ``data.yaml``.

    ``scratch/images`` and ``scratch/labels`` are symlinks into ``folder`` (Ultralytics' label
    cache lands in ``scratch``, never in a read-only or shared folder); the split lists
    ``folder/splits/<train|val>.txt`` are rewritten with ``./`` so they resolve against the yaml.
    ``val`` defaults to ``val`` if that split exists, else ``eval``.
    """
    splits = folder / "splits"
    if not (folder / "images").is_dir() or not (folder / "labels").is_dir():
        raise InputError(f"{folder}: needs images/ and labels/")
    if val is None:
        val = "val" if (splits / "val.txt").is_file() else "eval"
    scratch.mkdir(parents=True, exist_ok=True)
    for sub in ("images", "labels"):
        link = scratch / sub
        if link.is_symlink():
            link.unlink()
        elif link.exists():
            raise UsageError(f"{link}: exists and is not a symlink; use an empty scratch folder")
        link.symlink_to((folder / sub).resolve(), target_is_directory=True)
    for split in (train, val):
        src = splits / f"{split}.txt"
        if not src.is_file():
            raise InputError(f"{src}: no such split list")
        lines = [ln.strip() for ln in src.read_text(encoding="utf-8").splitlines() if ln.strip()]
        fixed = [ln if ln.startswith("./") else f"./{ln}" for ln in lines]
        (scratch / f"{split}.txt").write_text("".join(f + "\n" for f in fixed), encoding="utf-8")
    names_yaml = "".join(f"  {i}: {json.dumps(n)}\n" for i, n in enumerate(names))
    yaml = scratch / "data.yaml"
    yaml.write_text(
        f"path: {json.dumps(str(scratch.resolve()))}\ntrain: {train}.txt\nval: {val}.txt\n"
        f"names:\n{names_yaml}",
        encoding="utf-8",
    )
    return yaml
