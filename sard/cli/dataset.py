"""`sard dataset convert|split|slice|stats` — prepare labelled aerial images for training."""

from __future__ import annotations

import argparse
from pathlib import Path

from sard.cli.args import finite
from sard.dataset import FORMATS, SPLIT_BY, convert, dataset_stats, parse_ratios, split
from sard.errors import EXIT_OK
from sard.output import emit_json, emit_line, emit_table


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "dataset", help="convert, split and inspect labelled datasets", description=__doc__
    )
    dsub = parser.add_subparsers(
        dest="dataset_command", metavar="ACTION", required=True, parser_class=type(parser)
    )

    p = dsub.add_parser(
        "convert", help="convert VisDrone / VOC / COCO / YOLO labels to sard's YOLO layout"
    )
    p.add_argument("src", type=Path, help="source folder (COCO: the annotation JSON file)")
    p.add_argument(
        "--from", dest="source_format", choices=FORMATS, required=True, help="source format"
    )
    p.add_argument("--to", dest="dest", type=Path, required=True, help="output folder")
    p.add_argument(
        "--classes",
        default=None,
        help="SRC=DST[,SRC=DST...] class mapping by source name or id; unnamed classes are "
        "dropped (default: people classes -> person; YOLO: pass-through)",
    )
    p.add_argument(
        "--images",
        type=Path,
        default=None,
        help="COCO only: folder the JSON's file_names are relative to",
    )
    p.add_argument("--link", action="store_true", help="symlink images instead of copying them")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=run_convert)

    p = dsub.add_parser("split", help="group-aware split with no near-duplicates across splits")
    p.add_argument("folder", type=Path, help="dataset folder with images/ (and meta.csv)")
    p.add_argument(
        "--by",
        choices=SPLIT_BY,
        required=True,
        help="group frames by meta.csv session, by video (meta.csv or name), or by --pattern",
    )
    p.add_argument("--pattern", default=None, help="regex for --by regex (first group = group key)")
    p.add_argument("--meta", type=Path, default=None, help="meta.csv (default FOLDER/meta.csv)")
    p.add_argument("--ratios", default="train=0.8,eval=0.2", help="NAME=FRACTION list")
    p.add_argument(
        "--out", type=Path, default=None, help="where to write NAME.txt (default FOLDER/splits)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the group order")
    p.add_argument(
        "--max-hamming",
        type=int,
        default=4,
        help="near-duplicate dHash distance in bits (-1: no near-duplicate check)",
    )
    p.add_argument(
        "--max-thumb-diff",
        type=finite,
        default=6.0,
        help="near-duplicate 16x16 thumbnail mean abs difference (0-255)",
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=run_split)

    p = dsub.add_parser(
        "slice", help="native-resolution training tiles (slicing-aided fine-tuning, SAHI)"
    )
    p.add_argument("src", type=Path, help="dataset folder with images/ and labels/")
    p.add_argument("--to", dest="dest", type=Path, required=True, help="output folder")
    p.add_argument("--tile", type=int, default=640, help="tile side in source pixels")
    p.add_argument("--overlap", type=finite, default=0.2, help="overlap of neighbouring tiles")
    p.add_argument(
        "--min-visible",
        type=finite,
        default=0.5,
        help="keep a box cut by a tile edge when this share of it is inside (else paint it grey)",
    )
    p.add_argument(
        "--split",
        action="append",
        default=[],
        metavar="NAME",
        help="a split list of SRC to carry over, by name: SRC/splits/NAME.txt (repeatable)",
    )
    p.add_argument("--full-frame", action="store_true", help="also list each whole frame")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=run_slice)

    p = dsub.add_parser("stats", help="images, boxes and box sizes at an input size")
    p.add_argument("folder", type=Path, help="dataset folder with images/ and labels/")
    p.add_argument("--split", type=Path, default=None, help="split list (default: all images)")
    p.add_argument("--imgsz", type=int, default=640, help="detector input size (letterbox), px")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=run_stats)


def run_convert(args: argparse.Namespace) -> int:
    result = convert(
        args.source_format,
        args.src,
        args.dest,
        classes=args.classes,
        images_dir=args.images,
        link=args.link,
    )
    if args.json:
        emit_json(result.as_dict())
    else:
        emit_line(
            f"{result.dest}: {result.images} images, {result.boxes} boxes "
            f"({result.dropped} dropped), classes {', '.join(result.classes) or '-'}"
        )
    return EXIT_OK


def run_split(args: argparse.Namespace) -> int:
    result = split(
        args.folder,
        args.by,
        ratios=parse_ratios(args.ratios),
        pattern=args.pattern,
        meta_path=args.meta,
        out_dir=args.out,
        seed=args.seed,
        max_hamming=args.max_hamming,
        max_thumb_diff=args.max_thumb_diff,
    )
    if args.json:
        emit_json(result.as_dict())
    else:
        emit_table(
            [
                {"split": k, "images": v, "groups": result.groups[k]}
                for k, v in result.images.items()
            ]
        )
        emit_line(
            f"near-duplicate pairs {result.near_duplicate_pairs}, groups merged "
            f"{result.merged_groups}; lists in {result.out_dir}"
        )
    return EXIT_OK


def run_slice(args: argparse.Namespace) -> int:
    from sard.dataset.slice import slice_dataset

    result = slice_dataset(
        args.src,
        args.dest,
        tile=args.tile,
        overlap=args.overlap,
        min_visible=args.min_visible,
        splits=args.split,
        full_frame=args.full_frame,
    )
    if args.json:
        emit_json(result.as_dict())
    else:
        emit_line(
            f"{result.dest}: {result.tiles} tiles of {result.images} images "
            f"({result.empty_tiles} empty), {result.boxes} boxes, {result.masked} fragments "
            f"painted over; splits {result.splits or '-'}"
        )
    return EXIT_OK


def run_stats(args: argparse.Namespace) -> int:
    stats = dataset_stats(args.folder, split_list=args.split, imgsz=args.imgsz)
    if args.json:
        emit_json(stats.as_dict())
    else:
        emit_line(
            f"{stats.images} images ({stats.empty_images} empty), {stats.boxes} boxes; "
            f"median box {_px(stats.median_w)}x{_px(stats.median_h)} px at {stats.imgsz}"
        )
        emit_table([{"sqrt(w*h) px": k, "boxes": v} for k, v in stats.size_histogram.items()])
    return EXIT_OK


def _px(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"
