"""Convert labelled aerial datasets (VisDrone DET, Pascal VOC, COCO JSON, YOLO) to YOLO layout.

Every reader yields `SourceImage`s whose objects carry the source's class name and id and a box
already normalised to the image; `convert` maps classes (`ClassMap`), drops the rest, and writes
``DEST/images``, ``DEST/labels``, ``DEST/classes.txt`` and ``DEST/all.txt``
(see `sard.dataset.labels`).

Format facts the readers rely on:
- VisDrone2019-DET: ``SRC/images/<stem>.jpg`` + ``SRC/annotations/<stem>.txt``, one object per line
  ``x,y,w,h,score,category,truncation,occlusion`` (pixels, top-left). Category 0 = *ignored region*
  (never a label), 1 pedestrian, 2 people, 3 bicycle, 4 car, 5 van, 6 truck, 7 tricycle,
  8 awning-tricycle, 9 bus, 10 motor, 11 others. Score 0 in ground truth also marks a box to ignore.
- Pascal VOC (HERIDAL ships it): one XML per image with ``<size>`` and ``<object><name>`` +
  ``<bndbox>`` (1-based inclusive pixel corners); XMLs and images anywhere under SRC, matched by
  ``<filename>`` then by stem.
- COCO: one JSON with ``images``, ``annotations`` (``bbox`` = ``[x, y, w, h]`` pixels, top-left;
  ``iscrowd`` 1 is dropped like an ignored region) and ``categories``.
- YOLO: ``SRC/images`` + ``SRC/labels`` (+ ``classes.txt`` for names), passed through.
"""

from __future__ import annotations

import json
import os
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from sard.dataset.labels import (
    IMAGE_SUFFIXES,
    Box,
    box_from_pixels,
    image_size,
    list_images,
    read_yolo_labels,
    write_yolo_labels,
)
from sard.errors import InputError, UsageError

SourceFormat = Literal["visdrone", "voc", "coco", "yolo"]
FORMATS: tuple[SourceFormat, ...] = ("visdrone", "voc", "coco", "yolo")

VISDRONE_CATEGORIES = (
    "ignored-regions",
    "pedestrian",
    "people",
    "bicycle",
    "car",
    "van",
    "truck",
    "tricycle",
    "awning-tricycle",
    "bus",
    "motor",
    "others",
)
"""VisDrone DET category names by id (id 0 is an ignored region, never a label)."""

DEFAULT_CLASSES: Mapping[SourceFormat, str] = {
    "visdrone": "pedestrian=person,people=person",
    "voc": "person=person,human=person,people=person,pedestrian=person",
    "coco": "person=person",
    "yolo": "",
}
"""Default ``--classes`` per format; YOLO's empty default passes every class through unchanged."""


@dataclass(frozen=True, slots=True)
class SourceObject:
    """An object as the source labels it: class name, class id (if the format has one), box."""

    name: str
    cid: int | None
    box: Box


@dataclass(slots=True)
class SourceImage:
    """One source image, the stem it gets in the output, and its objects."""

    image: Path
    stem: str
    objects: list[SourceObject] = field(default_factory=list)


class ClassMap:
    """``SRC=DST`` pairs (comma-separated; SRC = source class name or id, case-insensitive).

    Output classes are numbered in order of first appearance of their DST name; source classes not
    named are dropped. An empty map passes classes through with their source id and name.
    """

    def __init__(self, spec: str) -> None:
        self.pairs: dict[str, str] = {}
        self.names: list[str] = []
        for item in (s.strip() for s in spec.split(",")):
            if not item:
                continue
            src, sep, dst = item.partition("=")
            if not sep or not src.strip() or not dst.strip():
                raise UsageError(f"--classes: expected SRC=DST, got {item!r}")
            self.pairs[src.strip().lower()] = dst.strip()
            if dst.strip() not in self.names:
                self.names.append(dst.strip())

    @property
    def passthrough(self) -> bool:
        return not self.pairs

    def resolve(self, name: str, cid: int | None) -> str | None:
        """The output class name of a source class, or None to drop it."""
        if cid is not None and str(cid) in self.pairs:
            return self.pairs[str(cid)]
        return self.pairs.get(name.lower())


@dataclass(frozen=True, slots=True)
class ConvertResult:
    dest: Path
    source_format: SourceFormat
    images: int
    boxes: int
    dropped: int
    classes: list[str]
    per_class: dict[str, int]

    def as_dict(self) -> dict[str, Any]:
        return {
            "dest": str(self.dest),
            "from": self.source_format,
            "images": self.images,
            "boxes": self.boxes,
            "dropped_boxes": self.dropped,
            "classes": self.classes,
            "per_class": self.per_class,
        }


def convert(
    source_format: SourceFormat,
    src: Path,
    dest: Path,
    *,
    classes: str | None = None,
    images_dir: Path | None = None,
    link: bool = False,
) -> ConvertResult:
    """Convert ``src`` (a folder, or a COCO JSON file) into a sard YOLO folder at ``dest``.

    ``classes`` overrides `DEFAULT_CLASSES`; ``images_dir`` is where COCO's ``file_name``s live
    (default: beside the JSON, or its ``images/``); ``link`` symlinks images instead of copying.
    """
    if source_format not in FORMATS:
        raise UsageError(f"--from must be one of {', '.join(FORMATS)}, got {source_format!r}")
    if not src.exists():
        raise InputError(f"{src}: no such file or directory")
    cmap = ClassMap(DEFAULT_CLASSES[source_format] if classes is None else classes)
    if (dest / "labels").is_dir() and any((dest / "labels").iterdir()):
        raise UsageError(f"{dest}: already holds labels/; convert into an empty folder")
    if source_format == "visdrone":
        images = list(read_visdrone(src))
    elif source_format == "voc":
        images = list(read_voc(src))
    elif source_format == "coco":
        images = list(read_coco(src, images_dir))
    else:
        images = list(read_yolo(src))
    stems = [im.stem for im in images]
    if len(set(stems)) != len(stems):
        dup = next(s for s in stems if stems.count(s) > 1)
        raise InputError(f"{src}: two images map to the same output name {dup!r}")

    names: list[str] = list(cmap.names)
    if cmap.passthrough:
        names = _passthrough_names(images)
        if source_format == "yolo":
            known = _yolo_names(src)
            names = known + names[len(known) :]
    (dest / "images").mkdir(parents=True, exist_ok=True)
    (dest / "labels").mkdir(parents=True, exist_ok=True)
    per_class = dict.fromkeys(names, 0)
    n_boxes = n_dropped = 0
    listing: list[str] = []
    for im in images:
        out: list[Box] = []
        for obj in im.objects:
            if cmap.passthrough:
                cls = obj.cid if obj.cid is not None else names.index(obj.name)
            else:
                dst = cmap.resolve(obj.name, obj.cid)
                if dst is None:
                    n_dropped += 1
                    continue
                cls = names.index(dst)
            if obj.box.w <= 0 or obj.box.h <= 0:
                n_dropped += 1
                continue
            out.append(Box(cls, obj.box.cx, obj.box.cy, obj.box.w, obj.box.h))
            per_class[names[cls]] = per_class.get(names[cls], 0) + 1
        target = dest / "images" / f"{im.stem}{im.image.suffix.lower()}"
        _place(im.image, target, link=link)
        write_yolo_labels(dest / "labels" / f"{im.stem}.txt", out)
        listing.append(f"images/{target.name}")
        n_boxes += len(out)
    (dest / "classes.txt").write_text("".join(n + "\n" for n in names), encoding="utf-8")
    (dest / "all.txt").write_text("".join(p + "\n" for p in listing), encoding="utf-8")
    return ConvertResult(dest, source_format, len(images), n_boxes, n_dropped, names, per_class)


def _passthrough_names(images: list[SourceImage]) -> list[str]:
    top = max((o.cid for im in images for o in im.objects if o.cid is not None), default=-1)
    by_id: dict[int, str] = {}
    for im in images:
        for o in im.objects:
            if o.cid is not None:
                by_id.setdefault(o.cid, o.name)
    return [by_id.get(i, str(i)) for i in range(top + 1)]


def _place(src: Path, dst: Path, *, link: bool) -> None:
    if dst.exists() or dst.is_symlink():
        dst.unlink()
    if link:
        os.symlink(src.resolve(), dst)
    else:
        shutil.copy2(src, dst)


# --- readers -----------------------------------------------------------------------------------


def read_visdrone(src: Path) -> Iterator[SourceImage]:
    """VisDrone DET: ``src/images/*.jpg`` + ``src/annotations/*.txt`` (no txt = no objects)."""
    ann_dir = src / "annotations"
    if not ann_dir.is_dir():
        raise InputError(
            f"{ann_dir}: no such directory (VisDrone DET has images/ and annotations/)"
        )
    for img in list_images(src / "images"):
        width, height = image_size(img)
        ann = ann_dir / f"{img.stem}.txt"
        objects: list[SourceObject] = []
        if ann.exists():
            objects = list(_visdrone_objects(ann, width, height))
        yield SourceImage(img, img.stem, objects)


def _visdrone_objects(ann: Path, width: int, height: int) -> Iterator[SourceObject]:
    for lineno, raw in enumerate(ann.read_text(encoding="utf-8").splitlines(), start=1):
        line = raw.strip().rstrip(",")
        if not line:
            continue
        parts = [p.strip() for p in line.split(",")]
        if len(parts) < 6:
            raise InputError(
                f"{ann}:{lineno}: expected 'x,y,w,h,score,category,truncation,occlusion', "
                f"got {len(parts)} fields"
            )
        try:
            x, y, w, h, score, cat = (int(float(p)) for p in parts[:6])
        except ValueError as err:
            raise InputError(f"{ann}:{lineno}: not a number: {line!r}") from err
        if not 0 <= cat < len(VISDRONE_CATEGORIES):
            raise InputError(f"{ann}:{lineno}: unknown VisDrone category {cat}")
        if cat == 0 or score == 0:  # ignored region / box ignored by the benchmark
            continue
        box = box_from_pixels(0, (x, y, w, h), width, height)
        yield SourceObject(VISDRONE_CATEGORIES[cat], cat, box)


def read_voc(src: Path) -> Iterator[SourceImage]:
    """Pascal VOC XMLs anywhere under ``src``; images found by ``<filename>`` or the XML's stem."""
    if not src.is_dir():
        raise InputError(f"{src}: no such directory")
    by_name: dict[str, Path] = {}
    by_stem: dict[str, Path] = {}
    for p in sorted(src.rglob("*")):
        if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file():
            by_name.setdefault(p.name, p)
            by_stem.setdefault(p.stem, p)
    xmls = sorted(src.rglob("*.xml"))
    if not xmls:
        raise InputError(f"{src}: no Pascal VOC .xml files found")
    for xml_path in xmls:
        try:
            root = ET.parse(xml_path).getroot()
        except ET.ParseError as err:
            raise InputError(f"{xml_path}:{err.position[0]}: malformed XML: {err}") from err
        fname = (root.findtext("filename") or "").strip()
        img = by_name.get(Path(fname).name) if fname else None
        img = img or by_stem.get(xml_path.stem)
        if img is None:
            raise InputError(f"{xml_path}: no image {fname or xml_path.stem} under {src}")
        width, height = _voc_size(root, xml_path) or image_size(img)
        objects: list[SourceObject] = []
        for obj in root.iter("object"):
            name = (obj.findtext("name") or "").strip()
            bb = obj.find("bndbox")
            if not name or bb is None:
                raise InputError(f"{xml_path}: <object> without <name> or <bndbox>")
            try:
                x0, y0, x1, y1 = (
                    float(bb.findtext(k) or "") for k in ("xmin", "ymin", "xmax", "ymax")
                )
            except ValueError as err:
                raise InputError(f"{xml_path}: <bndbox> of {name!r} is not four numbers") from err
            # 1-based inclusive corners → 0-based (the Ultralytics VOC converter's convention)
            box = box_from_pixels(0, (x0 - 1, y0 - 1, x1 - x0, y1 - y0), width, height)
            objects.append(SourceObject(name, None, box))
        yield SourceImage(img, img.stem, objects)


def _voc_size(root: ET.Element, xml_path: Path) -> tuple[int, int] | None:
    size = root.find("size")
    if size is None:
        return None
    try:
        w, h = int(float(size.findtext("width") or 0)), int(float(size.findtext("height") or 0))
    except ValueError as err:
        raise InputError(f"{xml_path}: <size> is not numeric") from err
    return (w, h) if w > 0 and h > 0 else None


def read_coco(src: Path, images_dir: Path | None = None) -> Iterator[SourceImage]:
    """A COCO detection JSON; ``file_name``s resolve against ``images_dir`` (see `convert`)."""
    if src.is_dir():
        raise InputError(f"{src}: --from coco takes the annotation JSON file, not a directory")
    try:
        doc = json.loads(src.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise InputError(f"{src}:{err.lineno}: malformed JSON: {err.msg}") from err
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list):
        raise InputError(f"{src}: not a COCO detection file (no 'images' list)")
    cats = {int(c["id"]): str(c["name"]) for c in doc.get("categories", [])}
    roots = [images_dir] if images_dir else [src.parent / "images", src.parent]
    anns: dict[int, list[dict[str, Any]]] = {}
    for a in doc.get("annotations", []):
        anns.setdefault(int(a["image_id"]), []).append(a)
    for entry in doc["images"]:
        try:
            iid, fname = int(entry["id"]), str(entry["file_name"])
            width, height = int(entry["width"]), int(entry["height"])
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(
                f"{src}: image entry without id/file_name/width/height: {entry}"
            ) from err
        img = next((r / fname for r in roots if (r / fname).is_file()), None)
        if img is None:
            raise InputError(f"{src}: image {fname} not found in {', '.join(map(str, roots))}")
        objects: list[SourceObject] = []
        for a in anns.get(iid, []):
            if a.get("iscrowd", 0):
                continue
            cid = int(a["category_id"])
            if cid not in cats:
                raise InputError(f"{src}: annotation {a.get('id')} has unknown category {cid}")
            x, y, w, h = (float(v) for v in a["bbox"])
            objects.append(
                SourceObject(cats[cid], cid, box_from_pixels(0, (x, y, w, h), width, height))
            )
        stem = str(Path(fname).with_suffix("")).replace("/", "__").replace("\\", "__")
        yield SourceImage(img, stem, objects)


def read_yolo(src: Path) -> Iterator[SourceImage]:
    """YOLO ``src/images`` + ``src/labels``; class names from ``src/classes.txt`` if present."""
    names = _yolo_names(src)
    for img in list_images(src / "images"):
        objects = [
            SourceObject(names[b.cls] if b.cls < len(names) else str(b.cls), b.cls, b)
            for b in read_yolo_labels(src / "labels" / f"{img.stem}.txt")
        ]
        yield SourceImage(img, img.stem, objects)


def _yolo_names(src: Path) -> list[str]:
    names_file = src / "classes.txt"
    lines = names_file.read_text(encoding="utf-8").splitlines() if names_file.exists() else []
    return [n.strip() for n in lines if n.strip()]
