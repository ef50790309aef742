"""What a finished training leaves behind: the ONNX copy, its sard manifest and model card.

Split from `sard.train.recipe` (which plans and runs the steps) because this part reads the
results, not the plan's command lines; `finish` is the step after the last subprocess.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sard.detect.manifest import parse_manifest, sha256_file
from sard.errors import InputError
from sard.train.recipe import Plan


def read_names(data_yaml: Path) -> list[str]:
    """Class names of an Ultralytics data yaml (the ``names:`` block, mapping or list form).

    A small reader for the two layouts Ultralytics writes, so that sard needs no YAML library.
    """
    names: dict[int, str] = {}
    in_names = False
    for raw in data_yaml.read_text(encoding="utf-8").splitlines():
        line = raw.split("#", 1)[0].rstrip()
        if not line:
            continue
        if line.startswith("names:"):
            rest = line[len("names:") :].strip()
            if rest.startswith("["):
                return [n.strip().strip("'\"") for n in rest.strip("[]").split(",") if n.strip()]
            in_names = True
            continue
        if in_names:
            if not raw.startswith((" ", "\t")):
                break
            item = line.strip()
            if item.startswith("- "):
                names[len(names)] = item[2:].strip().strip("'\"")
            else:
                key, _, value = item.partition(":")
                try:
                    names[int(key)] = value.strip().strip("'\"")
                except ValueError as err:
                    raise InputError(f"{data_yaml}: unreadable names entry {item!r}") from err
    if not names:
        raise InputError(f"{data_yaml}: no 'names:' block")
    return [names[i] for i in sorted(names)]


def manifest_dict(
    onnx: Path,
    *,
    imgsz: int,
    classes: Sequence[str],
    sha256: str,
    name: str,
    licence: str = "AGPL-3.0",
) -> dict[str, Any]:
    """The sard manifest (`sard.detect.manifest.Manifest` fields) of an Ultralytics ONNX export."""
    person = [i for i, c in enumerate(classes) if c.lower() == "person"] or [0]
    return {
        "name": name,
        "head": "ultralytics",
        "input_size": imgsz,
        "dynamic": True,
        "stride": 32,
        "channel_order": "rgb",
        "scale": "div255",
        "letterbox": "center",
        "pad_value": 114,
        "classes": list(classes),
        "person_classes": person,
        "sha256": sha256,
        "licence": licence,
    }


def model_card(
    *,
    name: str,
    plan: Plan,
    classes: Sequence[str],
    sha256: str,
    metrics: Sequence[Mapping[str, Any]] = (),
    notes: str = "",
) -> str:
    """A markdown model card: what the model is, what it was trained on, how, and how well."""
    alpha = plan.extra.get("wise_alpha")
    wise = [] if alpha is None else [
        f"- WiSE-FT: weights = {1 - alpha:g} × base + {alpha:g} × fine-tune (`sard.train.wise`)"
    ]  # fmt: skip
    lines = [
        f"# {name}",
        "",
        "Licence: **AGPL-3.0** (trained with Ultralytics, which is AGPL-3.0). sard's runtime does "
        "not import Ultralytics; it runs this ONNX file with onnxruntime.",
        "",
        f"- base weights: `{plan.base}`",
        f"- data: {', '.join(f'`{d}`' for d in plan.data)}",
        f"- classes: {', '.join(classes)}",
        f"- input: {plan.imgsz} px square letterbox (centre, pad 114), RGB, /255; dynamic sizes "
        "(multiples of 32)",
        f"- profile: `{plan.profile.name}` — {plan.profile.description}",
        *wise,
        f"- sha256 of the ONNX file: `{sha256}`",
        "",
        "## Commands",
        "",
        "```sh",
        *(" ".join(_quote(a) for a in s.argv) for s in plan.steps if s.argv),
        "```",
    ]
    if metrics:
        lines += [
            "",
            "## Metrics",
            "",
            "| split | P | R | mAP@0.5 | mAP@0.5:0.95 |",
            "|---|---|---|---|---|",
        ]
        for m in metrics:
            lines.append(
                f"| {m.get('split', '-')} | {_f(m.get('precision'))} | {_f(m.get('recall'))} | "
                f"{_f(m.get('map50'))} | {_f(m.get('map50_95'))} |"
            )
    if notes:
        lines += ["", notes]
    return "\n".join(lines) + "\n"


def _f(v: Any) -> str:
    return f"{v:.3f}" if isinstance(v, (int, float)) else "-"


def _quote(arg: str) -> str:
    safe = all(c.isalnum() or c in "-_=./:,+@%" for c in arg)
    return arg if safe and arg else "'" + arg.replace("'", "'\\''") + "'"


def _copy_export(exported: Path, dest: Path) -> None:
    """The export, its DFL softmax moved to the last axis (`sard.detect.graph_dfl`: the same
    outputs, faster); a graph onnx cannot read or without the pattern is copied as it is."""
    import onnx  # here, not at import: `sard model train --help` stays light

    from sard.detect import graph_dfl

    try:
        model = onnx.load(str(exported))
    except Exception:  # DecodeError, ValueError…: the file is copied, the manifest step judges it
        shutil.copyfile(exported, dest)
        return
    if graph_dfl.softmax_last_axis(model) is None:
        onnx.save(model, str(dest))
    else:
        shutil.copyfile(exported, dest)


def finish(plan: Plan) -> dict[str, Any]:
    """After the subprocess steps: copy the export, write its manifest and model card."""
    exported = Path(plan.steps[-3].outputs[0])
    if not exported.is_file():
        raise InputError(f"{exported}: the ONNX export is missing")
    plan.onnx.parent.mkdir(parents=True, exist_ok=True)
    _copy_export(exported, plan.onnx)
    digest = sha256_file(plan.onnx)
    classes = read_names(plan.data[-1])
    data = manifest_dict(
        plan.onnx, imgsz=plan.imgsz, classes=classes, sha256=digest, name=plan.onnx.stem
    )
    parse_manifest(data, str(plan.manifest))
    plan.manifest.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    plan.card.write_text(
        model_card(name=plan.onnx.stem, plan=plan, classes=classes, sha256=digest),
        encoding="utf-8",
    )
    return {
        "onnx": str(plan.onnx),
        "manifest": str(plan.manifest),
        "card": str(plan.card),
        "sha256": digest,
    }
