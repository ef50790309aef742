"""`sard model list|inspect|install|quantize` (and `train`, when the training recipe is installed).

A MODEL is a path or the name of a store or project model, with or without ``.onnx`` (the
rule `detect.model` follows).

- ``list`` shows the store's and the project's models: size, head, input size, licence, and
  which one `sard run` would load;
- ``inspect MODEL`` prints the manifest sard would use, where it came from, the hash, and the
  model's inputs and outputs;
- ``install PATH|URL --sha256 H`` copies or downloads (resumable) into the model store and
  refuses a file whose hash differs;
- ``quantize MODEL --mode int8|w8a16 --calib DIR --out OUT`` (static QDQ, see docs/detection.md);
- ``tune MODEL DATASET --split val [--write]`` chooses the operating point on validation data.
"""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path
from typing import Any

from sard.cli.args import add_config, config_of
from sard.detect.catalog import list_models
from sard.detect.manifest import find_manifest, sha256_file
from sard.detect.quantize import QuantOptions, quantize
from sard.detect.session import file_session
from sard.detect.store import download, install_file, resolve_model
from sard.errors import EXIT_OK, ModelError, UsageError
from sard.output import emit_json, emit_line, emit_table, emit_warning


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "model",
        help="inspect, install and quantize detector models",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    msub = parser.add_subparsers(dest="model_command", metavar="ACTION", parser_class=type(parser))
    p = msub.add_parser("list", help="the store's and the project's models, and the default")
    add_config(p, "sard TOML config whose detect.model and camera.kind pick the default")
    p.add_argument("--json", action="store_true", help="one JSON object per model")
    p.set_defaults(handler=_list)

    p = msub.add_parser("inspect", help="print a model's manifest and tensors")
    p.add_argument("path", metavar="MODEL", help="ONNX model: a path or a store/project name")
    p.add_argument("--manifest", help="manifest JSON to use instead of the found one")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_inspect)

    p = msub.add_parser("install", help="copy or download a model into the store")
    p.add_argument("source", help="a local path or an http(s) URL")
    p.add_argument("--sha256", required=True, help="expected sha256 (hex)")
    p.add_argument(
        "--dest",
        help="store folder (default: the model store, $STATE_DIRECTORY/models, else "
        "$XDG_DATA_HOME/sard/models, else ~/.local/share/sard/models)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_install)

    p = msub.add_parser("quantize", help="static int8 / w8a16 quantization")
    p.add_argument("input", metavar="MODEL", help="fp32 ONNX model: a path or a store name")
    p.add_argument("--mode", choices=("int8", "w8a16"), required=True)
    p.add_argument("--calib", required=True, help="folder of calibration images (≥ 50)")
    p.add_argument("--out", required=True, help="output ONNX (a .json manifest is written too)")
    p.add_argument("--size", type=int, help="calibration input size (default: manifest)")
    p.add_argument("--count", type=int, default=64, help="calibration images to use")
    p.add_argument("--manifest", help="manifest JSON of the input model")
    p.add_argument("--per-tensor", action="store_true", help="per-tensor weight scales")
    p.add_argument("--format", choices=("qdq", "qoperator"), default="qdq")
    p.add_argument("--method", choices=("minmax", "entropy", "percentile"), default="minmax")
    p.add_argument(
        "--keep-tail",
        action="store_true",
        help="also quantize the head's tail (breaks mixed box/score outputs)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_quantize)

    from sard.cli.tune import register as register_tune

    register_tune(msub)

    from sard.train.cli import register_train  # its parser only; Ultralytics runs as a child

    register_train(msub)
    parser.set_defaults(handler=_usage)


def _usage(args: argparse.Namespace) -> int:
    raise UsageError("sard model: choose an action: list, inspect, install, quantize, tune")


def _list(args: argparse.Namespace) -> int:
    cfg = config_of(args)
    try:
        default: Path | None = resolve_model(cfg.detect.model, cfg.camera.kind)
    except ModelError as err:
        default = None
        emit_warning(f"no default model: {err}")
    entries = list_models(default)
    if args.json:
        for entry in entries:
            emit_json(entry.to_json())
        return EXIT_OK
    rows = []
    for e in entries:
        m = e.manifest
        size = f"{m.input_size}{' dyn' if m.dynamic else ''}" if m else None
        rows.append({
            "default": "*" if e.default else "", "name": e.path.name, "where": e.where,
            "for": e.camera_kind, "MB": f"{e.bytes / 1e6:.1f}", "head": m.head if m else None,
            "input": size, "licence": e.licence, "sha256": e.sha256[:12],
            "note": e.error or (m.name if m else None),
        })  # fmt: skip
    emit_table(rows)
    if default is not None:
        emit_line(f"default (*): {default}")
    return EXIT_OK


def _inspect(args: argparse.Namespace) -> int:
    path = resolve_model(args.path)
    digest = sha256_file(path)
    session = file_session(path)
    meta = dict(session.get_modelmeta().custom_metadata_map)
    manifest, source = find_manifest(
        path, meta, digest, Path(args.manifest) if args.manifest else None
    )
    record: dict[str, Any] = {
        "path": str(path), "bytes": path.stat().st_size, "sha256": digest,
        "manifest_source": source, "manifest": manifest.model_dump(mode="json"),
        "inputs": [{"name": i.name, "shape": i.shape, "type": i.type}
                   for i in session.get_inputs()],
        "outputs": [{"name": o.name, "shape": o.shape, "type": o.type}
                    for o in session.get_outputs()],
    }  # fmt: skip
    if args.json:
        emit_json(record)
        return EXIT_OK
    m = record["manifest"]
    emit_line(f"{path}  {record['bytes']} bytes  sha256 {digest}")
    emit_line(f"manifest: {source}  name: {m.get('name')}  licence: {m.get('licence')}")
    emit_line(
        f"head: {m['head']}  input: {m['input_size']} (dynamic={m['dynamic']}, "
        f"stride {m['stride']})  {m['channel_order']}  scale {m['scale']}  "
        f"letterbox {m['letterbox']} pad {m['pad_value']}"
    )
    persons = [m["classes"][i] for i in m["person_classes"]]
    emit_line(f"classes: {len(m['classes'])}  person classes: {m['person_classes']} {persons}")
    point = {k: v for k, v in m["operating_point"].items() if v is not None}
    emit_line("operating point: " + ("  ".join(f"{k} {v}" for k, v in point.items()) or "none "
              "(the [detect] defaults)"))  # fmt: skip
    for kind in ("inputs", "outputs"):
        for t in record[kind]:
            emit_line(f"{kind[:-1]}: {t['name']} {t['shape']} {t['type']}")
    return EXIT_OK


def _install(args: argparse.Namespace) -> int:
    sha = args.sha256.strip().lower()
    if len(sha) != 64 or any(c not in "0123456789abcdef" for c in sha):
        raise UsageError("--sha256: expected 64 hex digits")
    dest = Path(args.dest) if args.dest else None
    if args.source.startswith(("http://", "https://")):
        target = asyncio.run(download(args.source, sha, dest, progress=not args.no_progress))
    else:
        target = install_file(Path(args.source), sha, dest)
    if args.json:
        emit_json({"installed": str(target), "sha256": sha})
    else:
        emit_line(f"installed {target} (sha256 ok)")
    return EXIT_OK


def _quantize(args: argparse.Namespace) -> int:
    opts = QuantOptions(per_channel=not args.per_tensor, fmt=args.format, method=args.method,
                        exclude_tail=not args.keep_tail)  # fmt: skip
    src, out = resolve_model(args.input), Path(args.out)
    manifest = quantize(src, out, args.mode, Path(args.calib), input_size=args.size,
                        n_calib=args.count, options=opts,
                        manifest_path=Path(args.manifest) if args.manifest else None)  # fmt: skip
    record = {"input": str(src), "output": str(out), "mode": args.mode,
              "bytes_in": src.stat().st_size, "bytes_out": out.stat().st_size,
              "sha256": manifest.sha256, "manifest": str(out.with_suffix(".json"))}  # fmt: skip
    if args.json:
        emit_json(record)
    else:
        emit_line(
            f"{out}: {args.mode}, {record['bytes_in']} → {record['bytes_out']} bytes, "
            f"manifest {record['manifest']}"
        )
    return EXIT_OK
