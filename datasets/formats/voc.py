"""Pascal VOC: `Annotations/*.xml` + `JPEGImages/`, optional `ImageSets/Main/<split>.txt`.

Class order comes from `classes.txt` (or `labels.txt`) at the root when there
is one (this writer writes it), else from the sorted set of names in all
xml files, so that every split gets the same ids. Coordinates follow the VOC
devkit: 1-based pixel indices, xmax inclusive, so a box with pixel edges
x1..x2 is written xmin = x1 + 1, xmax = x2 (`one_based=False` reads and
writes edges as they are, as some exporters do). Values are written as
decimals, not rounded to integers, so conversions round-trip exactly.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Mapping
from xml.sax.saxutils import escape

import numpy as np

from edgegrasp.datasets.dataset import DatasetError, DetectionDataset, IssueKind, IssueLog, Sample, duplicate_mask
from edgegrasp.datasets.formats._common import (
    TOLERANCE,
    check_pixel_box,
    fmt,
    image_size,
    parse_number,
    place_image,
    sample_size,
    unique_names,
)
from edgegrasp.datasets.images import IMAGE_SUFFIXES
from edgegrasp.datasets.shapes import infer_shape
from edgegrasp.fileio import atomic_write_text

_CLASS_FILES = ("classes.txt", "labels.txt")


def is_voc_root(path: Path) -> bool:
    return path.is_dir() and (path / "Annotations").is_dir()


def splits_of(root: Path) -> list[str]:
    main = root / "ImageSets" / "Main"
    found = sorted(p.stem for p in main.glob("*.txt") if "_" not in p.stem) if main.is_dir() else []
    order = {"train": 0, "val": 1, "test": 2}
    return sorted(found, key=lambda s: (order.get(s, 3), s)) or ["train"]


def _class_names(root: Path) -> list[str] | None:
    for name in _CLASS_FILES:
        f = root / name
        if f.is_file():
            return [s.strip() for s in f.read_text(encoding="utf-8-sig").splitlines() if s.strip()]
    return None


def _names_from_xml(files: list[Path]) -> list[str]:
    names: set[str] = set()
    for f in files:
        try:
            for obj in ET.parse(f).getroot().iter("object"):
                n = (obj.findtext("name") or "").strip()
                if n:
                    names.add(n)
        except (ET.ParseError, OSError):
            continue
    return sorted(names)


def read(
    root: str | Path,
    split: str = "train",
    *,
    verify_images: bool = True,
    one_based: bool = True,
    tolerance: float = TOLERANCE,
) -> DetectionDataset:
    root = Path(root)
    ann_dir = root / "Annotations"
    if not ann_dir.is_dir():
        raise DatasetError(f"{root}: not a Pascal VOC folder (no Annotations/)", root)
    main = root / "ImageSets" / "Main"
    split_file = main / f"{split}.txt"
    if split_file.is_file():
        ids = [s.split()[0] for s in split_file.read_text(encoding="utf-8-sig").splitlines() if s.strip()]
        xmls = [ann_dir / f"{i}.xml" for i in ids]
    elif main.is_dir() and any(main.glob("*.txt")):
        raise DatasetError(f"{root}: no split '{split}' (ImageSets/Main has {', '.join(splits_of(root))})", split_file)
    else:
        xmls = sorted(ann_dir.glob("*.xml"))
    names = _class_names(root) or _names_from_xml(sorted(ann_dir.glob("*.xml")))
    if not names:
        raise DatasetError(f"{root}: no class names (no classes.txt and no objects in Annotations/)", root)
    index = {n: i for i, n in enumerate(names)}
    log = IssueLog()
    samples = []
    for xml in xmls:
        s = _read_xml(xml, root, index, log, verify_images, one_based, tolerance)
        if s is not None:
            samples.append(s)
    return DetectionDataset(names, [infer_shape(n) for n in names], samples, root, log.issues, split, "voc")


def _read_xml(xml: Path, root: Path, index: dict[str, int], log: IssueLog, verify: bool, one_based: bool,
              tol: float) -> Sample | None:
    try:
        tree = ET.parse(xml).getroot()
    except FileNotFoundError:
        log.error(IssueKind.MISSING_IMAGE, xml, "annotation listed in ImageSets is missing; image skipped")
        return None
    except (ET.ParseError, OSError) as exc:
        log.error(IssueKind.UNREADABLE_LABEL, xml, f"xml does not parse ({exc}); image skipped")
        return None
    fname = (tree.findtext("filename") or "").strip()
    im = root / "JPEGImages" / fname if fname else None
    if im is None or not im.exists():
        alt = [root / "JPEGImages" / (xml.stem + s) for s in IMAGE_SUFFIXES]
        im = next((a for a in alt if a.exists()), im or alt[0])
    w = parse_number(tree.findtext("size/width") or "")
    h = parse_number(tree.findtext("size/height") or "")
    w, h = (int(w), int(h)) if w and h else (None, None)
    if verify or not (w and h):
        try:
            rw, rh = image_size(im, verify)
        except DatasetError as exc:
            log.error(exc.kind, im, f"{exc.args[0].removeprefix(f'{im}: ')}; image skipped")
            return None
        if w and h and (rw, rh) != (w, h):
            log.error(IssueKind.SIZE_MISMATCH, xml, f"image {im.name} is {rw}x{rh} but <size> says {w}x{h}; image skipped")
            return None
        w, h = rw, rh
    boxes, ids = [], []
    for k, obj in enumerate(tree.iter("object")):
        fld = f"object[{k}]"
        name = (obj.findtext("name") or "").strip()
        if name not in index:
            log.error(IssueKind.CLASS_OUT_OF_RANGE, xml, f"class {name!r} is not in the class list; object skipped",
                      field=f"{fld}.name")
            continue
        vals = []
        for tag in ("xmin", "ymin", "xmax", "ymax"):
            text = obj.findtext(f"bndbox/{tag}")
            v = parse_number(text) if text is not None else None
            if v is None:
                log.error(IssueKind.NOT_A_NUMBER, xml, f"{tag} = {text!r} is missing or not a number; object skipped",
                          field=f"{fld}.bndbox.{tag}")
                break
            vals.append(v)
        if len(vals) != 4:
            continue
        off = 1.0 if one_based else 0.0
        box = check_pixel_box((vals[0] - off, vals[1] - off, vals[2], vals[3]), w, h, log, xml,
                              field=f"{fld}.bndbox", tolerance=tol)
        if box is not None:
            boxes.append(box)
            ids.append(index[name])
    b = np.array(boxes, np.float32).reshape(-1, 4)
    c = np.array(ids, np.int64)
    dup = duplicate_mask(b, c)
    for j in np.flatnonzero(dup):
        log.warn(IssueKind.DUPLICATE_BOX, xml, "duplicate box of the same class (IoU > 0.99); dropped")
    return Sample(im, w, h, b[~dup], c[~dup], xml)


def xml_text(sample: Sample, file_name: str, names: list[str], one_based: bool = True) -> str:
    w, h = sample_size(sample)
    off = 1.0 if one_based else 0.0
    objs = []
    for (x1, y1, x2, y2), c in zip(sample.boxes.astype(np.float64), sample.class_ids):
        objs.append(
            "  <object>\n"
            f"    <name>{escape(names[int(c)])}</name>\n    <pose>Unspecified</pose>\n"
            "    <truncated>0</truncated>\n    <difficult>0</difficult>\n"
            f"    <bndbox><xmin>{fmt(x1 + off, 4)}</xmin><ymin>{fmt(y1 + off, 4)}</ymin>"
            f"<xmax>{fmt(x2, 4)}</xmax><ymax>{fmt(y2, 4)}</ymax></bndbox>\n"
            "  </object>\n"
        )
    return (
        "<annotation>\n  <folder>JPEGImages</folder>\n"
        f"  <filename>{escape(file_name)}</filename>\n"
        f"  <size><width>{w}</width><height>{h}</height><depth>3</depth></size>\n"
        "  <segmented>0</segmented>\n" + "".join(objs) + "</annotation>\n"
    )


def write(splits: Mapping[str, DetectionDataset], dst_dir: str | Path, *, link_images: bool = False,
          one_based: bool = True) -> Path:
    """Write one VOC folder holding every split (ImageSets/Main/<split>.txt); returns the folder.

    Image names that repeat across splits get a `<split>_` prefix.
    """
    dst = Path(dst_dir)
    if not splits:
        raise ValueError("no splits to write")
    first = next(iter(splits.values()))
    used: set[str] = set()
    all_stems = [s.image.stem.lower() for ds in splits.values() for s in ds.samples]
    clash = len(all_stems) != len(set(all_stems))
    for name, ds in splits.items():
        if ds.names != first.names:
            raise ValueError(f"split '{name}' has other class names than '{next(iter(splits))}'")
        fnames = unique_names(ds.samples, used, prefix=f"{name}_" if clash else "")
        for sample, fname in zip(ds.samples, fnames):
            place_image(sample.image, dst / "JPEGImages" / fname, link_images)
            atomic_write_text(dst / "Annotations" / (Path(fname).stem + ".xml"),
                              xml_text(sample, fname, first.names, one_based))
        atomic_write_text(dst / "ImageSets" / "Main" / f"{name}.txt", "".join(Path(f).stem + "\n" for f in fnames))
    atomic_write_text(dst / "classes.txt", "".join(n + "\n" for n in first.names))
    return dst
