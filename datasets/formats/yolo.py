"""Ultralytics-style YOLO datasets: a data.yaml plus one `class cx cy w h` txt per image.

data.yaml keys: `path` (dataset root; relative to the yaml's folder; default
that folder), `train` / `val` / `test` (each a folder of images, a .txt list
of image paths, an image, or a list of these; relative to `path`), `names`
(a list, or a dict {id: name} with ids 0..n-1), optional `nc`, optional
`shapes` ({id or name: circle|square|polygon|ellipse|irregular}).

An image's label file is found by Ultralytics' rule: the last `images`
folder in its path becomes `labels` and the suffix `.txt`
(`ds/train/images/a.jpg` -> `ds/train/labels/a.txt`). No label file, or an
empty one, means a background image.

Row checks (each failure is an `Issue` with the line number; the row is
skipped): field count (5, or a polygon `class x1 y1 x2 y2 ...` with at least
3 points, which is replaced by its bounding box and warned about), numbers,
class id in range, values within 0..1 (+- tolerance), positive size, box
edges within the image (+- tolerance, then clipped), duplicates (same class,
IoU > 0.99: dropped with a warning).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from edgegrasp.datasets.dataset import (
    DatasetError,
    DetectionDataset,
    IssueKind,
    IssueLog,
    Sample,
    duplicate_mask,
)
from edgegrasp.datasets.formats._common import TOLERANCE, fmt, image_size, parse_number, place_image, sample_size, unique_names
from edgegrasp.datasets.images import is_image_file
from edgegrasp.datasets.shapes import resolve_shapes
from edgegrasp.fileio import atomic_write_text
from edgegrasp.results import ShapeType

SPLITS = ("train", "val", "test")
_BOX_FIELDS = ("cx", "cy", "w", "h")


@dataclass
class YoloConfig:
    """What a data.yaml says: root folder, classes, shape types and the split entries."""

    yaml_path: Path
    root: Path
    names: list[str]
    shapes: list[ShapeType]
    splits: dict[str, Any]  # split -> entry as written (str or list)


def read_config(data_yaml: str | Path) -> YoloConfig:
    """Parse a data.yaml; raises DatasetError naming the file and key for anything unusable."""
    p = Path(data_yaml)
    if p.is_dir():
        p = p / "data.yaml"
    try:
        cfg = yaml.safe_load(p.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise DatasetError(f"{p}: file not found", p) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise DatasetError(f"{p}: not a readable YAML file: {exc}", p) from None
    if not isinstance(cfg, dict):
        raise DatasetError(f"{p}: expected a mapping with keys path, train, val, names", p)
    names = _parse_names(cfg.get("names"), p)
    if "nc" in cfg and cfg["nc"] is not None and int(cfg["nc"]) != len(names):
        raise DatasetError(f"{p}: nc is {cfg['nc']} but names has {len(names)} entries", p)
    try:
        shapes = resolve_shapes(names, cfg.get("shapes"), source=str(p))
    except ValueError as exc:
        raise DatasetError(str(exc), p) from None
    root = Path(str(cfg["path"])).expanduser() if cfg.get("path") not in (None, "") else Path(".")
    if not root.is_absolute():
        root = p.parent / root
    splits = {k: cfg[k] for k in SPLITS if cfg.get(k) not in (None, "", [])}
    return YoloConfig(p, root, names, shapes, splits)


def _parse_names(raw: Any, p: Path) -> list[str]:
    if isinstance(raw, (list, tuple)):
        names = [str(n) for n in raw]
    elif isinstance(raw, dict):
        try:
            items = sorted((int(k), str(v)) for k, v in raw.items())
        except (TypeError, ValueError):
            raise DatasetError(f"{p}: names: keys must be integer class ids", p) from None
        ids = [k for k, _ in items]
        if ids != list(range(len(ids))):
            raise DatasetError(f"{p}: names: class ids must be 0..{len(ids) - 1} without gaps, got {ids}", p)
        names = [v for _, v in items]
    else:
        raise DatasetError(f"{p}: names: expected a list or a dict {{id: name}}", p)
    if not names:
        raise DatasetError(f"{p}: names is empty", p)
    return names


def image_to_label_path(image: str | Path) -> Path:
    """Ultralytics' rule: the last `images` folder becomes `labels`, suffix `.txt`."""
    parts = list(Path(image).parts)
    for i in range(len(parts) - 2, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            break
    return Path(*parts).with_suffix(".txt")


def split_images(cfg: YoloConfig, split: str, log: IssueLog) -> tuple[list[Path], list[Path]]:
    """(image paths, folders scanned) of a split; missing images from .txt lists stay in the list."""
    if split not in cfg.splits:
        have = ", ".join(cfg.splits) or "none"
        raise DatasetError(f"{cfg.yaml_path}: no '{split}' split (it has: {have})", cfg.yaml_path)
    entry = cfg.splits[split]
    entries = entry if isinstance(entry, (list, tuple)) else [entry]
    images: list[Path] = []
    folders: list[Path] = []
    for e in entries:
        q = Path(str(e)).expanduser()
        q = q if q.is_absolute() else cfg.root / q
        if q.is_dir():
            folders.append(q)
            images.extend(sorted(f for f in q.rglob("*") if f.is_file() and is_image_file(f)))
        elif q.is_file() and q.suffix.lower() == ".txt":
            images.extend(_read_list_file(q, cfg.root))
        elif q.is_file() and is_image_file(q):
            images.append(q)
        else:
            raise DatasetError(f"{cfg.yaml_path}: {split}: {q} does not exist (or is not a folder, .txt or image)", q)
    seen: set[Path] = set()
    unique = []
    for im in images:
        key = im.resolve()
        if key in seen:
            log.warn(IssueKind.DUPLICATE_IMAGE, im, f"listed more than once in split '{split}'; kept once")
            continue
        seen.add(key)
        unique.append(im)
    return unique, folders


def _read_list_file(txt: Path, root: Path) -> list[Path]:
    out = []
    for raw in txt.read_text(encoding="utf-8-sig").splitlines():
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        q = Path(s).expanduser()
        if not q.is_absolute():
            near = txt.parent / q
            q = near if near.exists() or not (root / q).exists() else root / q
        out.append(q)
    return out


def parse_label_text(
    text: str,
    file: str | Path,
    num_classes: int,
    width: int,
    height: int,
    log: IssueLog,
    tolerance: float = TOLERANCE,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Parse YOLO label rows -> (boxes xyxy px float32 [N, 4], class ids int64 [N], rows with errors)."""
    boxes, ids, lines = [], [], []
    bad = 0
    for lineno, raw in enumerate(text.splitlines(), start=1):
        row = raw.strip()
        if not row:
            continue
        parsed = _parse_row(row.split(), file, lineno, num_classes, width, height, log, tolerance)
        if parsed is None:
            bad += 1
            continue
        boxes.append(parsed[0])
        ids.append(parsed[1])
        lines.append(lineno)
    b = np.array(boxes, np.float32).reshape(-1, 4)
    c = np.array(ids, np.int64)
    dup = duplicate_mask(b, c)
    for j in np.flatnonzero(dup):
        log.warn(IssueKind.DUPLICATE_BOX, file, "duplicate of an earlier box of the same class (IoU > 0.99); dropped",
                 line=lines[j])
    return b[~dup], c[~dup], bad


def _parse_row(
    fields: list[str], file, line: int, num_classes: int, width: int, height: int, log: IssueLog, tol: float
) -> tuple[np.ndarray, int] | None:
    n = len(fields)
    polygon = n > 5 and (n - 1) % 2 == 0
    if n != 5 and not polygon:
        what = "an odd number of coordinates" if n > 5 else f"{n} field{'s' if n != 1 else ''}"
        log.error(IssueKind.FIELD_COUNT, file, f"expected 5 fields 'class cx cy w h' (or a polygon "
                  f"'class x1 y1 x2 y2 x3 y3 ...'), got {what}; row skipped", line=line)
        return None
    cls_v = parse_number(fields[0])
    if cls_v is None or cls_v != int(cls_v):
        log.error(IssueKind.NOT_A_NUMBER, file, f"class id {fields[0]!r} is not an integer; row skipped",
                  line=line, field="class")
        return None
    cls = int(cls_v)
    if not 0 <= cls < num_classes:
        log.error(IssueKind.CLASS_OUT_OF_RANGE, file, f"class id {cls} is outside 0..{num_classes - 1}; row skipped",
                  line=line, field="class")
        return None
    names = _BOX_FIELDS if not polygon else [f"{a}{k}" for k in range(1, (n - 1) // 2 + 1) for a in "xy"]
    values = []
    for name, text in zip(names, fields[1:]):
        v = parse_number(text)
        if v is None:
            log.error(IssueKind.NOT_A_NUMBER, file, f"{name} = {text!r} is not a number; row skipped",
                      line=line, field=name)
            return None
        values.append(v)
    if not polygon:
        for name, v in zip(("w", "h"), values[2:]):
            if v <= 0:
                log.error(IssueKind.NON_POSITIVE_SIZE, file, f"{name} = {fmt(v, 6)} is not positive; row skipped",
                          line=line, field=name)
                return None
    for name, v in zip(names, values):
        if v < -tol or v > 1 + tol:
            log.error(IssueKind.OUT_OF_BOUNDS, file, f"{name} = {fmt(v, 6)} is outside 0..1 (normalised "
                      f"coordinates; tolerance {tol}); row skipped", line=line, field=name)
            return None
    if polygon:
        xs, ys = np.array(values[0::2]), np.array(values[1::2])
        x1, x2, y1, y2 = xs.min(), xs.max(), ys.min(), ys.max()
        if x2 <= x1 or y2 <= y1:
            log.error(IssueKind.NON_POSITIVE_SIZE, file, "polygon has zero width or height; row skipped", line=line)
            return None
        log.warn(IssueKind.POLYGON_CONVERTED, file, f"polygon row with {len(xs)} points replaced by its bounding box",
                 line=line)
    else:
        cx, cy, w, h = values
        x1, y1, x2, y2 = cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2
        if x1 < -tol or y1 < -tol or x2 > 1 + tol or y2 > 1 + tol:
            log.error(IssueKind.OUT_OF_BOUNDS, file, f"box edges ({fmt(x1, 4)}, {fmt(y1, 4)}, {fmt(x2, 4)}, "
                      f"{fmt(y2, 4)}) extend beyond the image (tolerance {tol}); row skipped", line=line)
            return None
    box = np.clip(np.array([x1, y1, x2, y2], np.float64), 0.0, 1.0) * np.array([width, height, width, height])
    if box[2] <= box[0] or box[3] <= box[1]:
        log.error(IssueKind.OUT_OF_BOUNDS, file, "box lies outside the image; row skipped", line=line)
        return None
    return box.astype(np.float32), cls


def read(
    data_yaml: str | Path,
    split: str = "train",
    *,
    verify_images: bool = True,
    drop_image_on_bad_row: bool = False,
    tolerance: float = TOLERANCE,
) -> DetectionDataset:
    """Read one split of a YOLO dataset; bad rows/images become issues and are skipped."""
    cfg = read_config(data_yaml)
    log = IssueLog()
    images, folders = split_images(cfg, split, log)
    samples: list[Sample] = []
    expected_labels: set[Path] = set()
    for im in images:
        label = image_to_label_path(im)
        expected_labels.add(label.resolve())
        try:
            width, height = image_size(im, verify_images)
        except DatasetError as exc:
            log.error(exc.kind, im, f"{exc.args[0].removeprefix(f'{im}: ')}; image skipped")
            continue
        if not label.is_file():
            samples.append(Sample(im, width, height))
            continue
        try:
            text = label.read_bytes().decode("utf-8-sig")
        except (OSError, UnicodeDecodeError) as exc:
            log.error(IssueKind.UNREADABLE_LABEL, label, f"label file is not readable text ({exc}); image skipped")
            continue
        boxes, ids, bad = parse_label_text(text, label, len(cfg.names), width, height, log, tolerance)
        if bad and drop_image_on_bad_row:
            log.error(IssueKind.BAD_ROW_IMAGE_DROPPED, label, f"{bad} bad row(s): image skipped so that its "
                      "unlabelled objects do not count as background")
            continue
        samples.append(Sample(im, width, height, boxes, ids, label))
    _orphans(folders, expected_labels, log)
    return DetectionDataset(cfg.names, cfg.shapes, samples, cfg.root, log.issues, split, "yolo")


def _orphans(folders: list[Path], expected: set[Path], log: IssueLog) -> None:
    for folder in folders:
        label_dir = image_to_label_path(folder / "x").parent
        if label_dir == folder or not label_dir.is_dir():
            continue
        for txt in sorted(label_dir.rglob("*.txt")):
            if txt.name != "classes.txt" and txt.resolve() not in expected:
                log.warn(IssueKind.ORPHAN_LABEL, txt, "label file has no matching image; ignored")


def label_text(sample: Sample) -> str:
    """YOLO rows for a sample (normalised, up to 8 decimals)."""
    w, h = sample_size(sample)
    rows = []
    for (x1, y1, x2, y2), c in zip(sample.boxes.astype(np.float64), sample.class_ids):
        vals = ((x1 + x2) / 2 / w, (y1 + y2) / 2 / h, (x2 - x1) / w, (y2 - y1) / h)
        rows.append(" ".join([str(int(c))] + [fmt(v) for v in vals]))
    return "".join(r + "\n" for r in rows)


def write(splits: Mapping[str, DetectionDataset], dst_dir: str | Path, *, link_images: bool = False) -> Path:
    """Write `dst/data.yaml` and `dst/<split>/{images,labels}`; returns the data.yaml path."""
    dst = Path(dst_dir)
    if not splits:
        raise ValueError("no splits to write")
    first = next(iter(splits.values()))
    for name, ds in splits.items():
        if ds.names != first.names:
            raise ValueError(f"split '{name}' has other class names than '{next(iter(splits))}'")
        for sample, fname in zip(ds.samples, unique_names(ds.samples)):
            place_image(sample.image, dst / name / "images" / fname, link_images)
            atomic_write_text(dst / name / "labels" / (Path(fname).stem + ".txt"), label_text(sample))
    cfg = {
        "path": ".",
        **{name: f"{name}/images" for name in splits},
        "names": dict(enumerate(first.names)),
        "shapes": {i: s.value for i, s in enumerate(first.shapes)},
    }
    out = dst / "data.yaml"
    atomic_write_text(out, yaml.safe_dump(cfg, sort_keys=False, allow_unicode=True))
    return out


def splits_of(data_yaml: str | Path) -> list[str]:
    return list(read_config(data_yaml).splits)


__all__: Sequence[str] = ["read", "write", "read_config", "image_to_label_path", "parse_label_text", "label_text"]
