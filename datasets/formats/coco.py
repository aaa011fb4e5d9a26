"""COCO instances json (bbox only).

Reading: categories sorted by id become class ids 0..n-1; a class's shape
type is the category's non-standard "shape" key, else its supercategory
when that is a shape type name (as the synthetic set writes it), else
inferred from the name; `file_name` is
looked up relative to `image_root` if given, else the json's folder, then
its `images/` subfolder. Crowd annotations are skipped with a warning. Each
bad annotation is an `Issue` whose field is `annotations[i].bbox` (its index
in the json list) and the annotation is skipped.

Writing: image ids 1..N in sample order, category id = class id + 1,
supercategory and "shape" = the shape type, bbox [x, y, w, h] in pixels
rounded to 1e-4.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np

from edgegrasp.datasets.dataset import DatasetError, DetectionDataset, IssueKind, IssueLog, Sample, duplicate_mask
from edgegrasp.datasets.formats._common import TOLERANCE, check_pixel_box, image_size, parse_number, sample_size
from edgegrasp.datasets.shapes import resolve_shapes
from edgegrasp.fileio import atomic_write_text
from edgegrasp.results import ShapeType

#: category id written for class id c is c + CATEGORY_OFFSET (image ids likewise start at 1)
CATEGORY_OFFSET = 1


def _load_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: file not found", path) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path}: not a readable COCO json file: {exc}", path) from None
    if not isinstance(data, dict) or not isinstance(data.get("images"), list) or not isinstance(data.get("categories"), list):
        raise DatasetError(f"{path}: not a COCO instances file (needs 'images' and 'categories' lists)", path)
    return data


def _resolve_image(file_name: str, json_dir: Path, image_root: Path | None) -> Path:
    if image_root is not None:
        return image_root / file_name
    candidates = [json_dir / file_name, json_dir / "images" / file_name, json_dir / "images" / Path(file_name).name]
    return next((c for c in candidates if c.exists()), candidates[0])


def read(
    json_path: str | Path,
    *,
    image_root: str | Path | None = None,
    verify_images: bool = True,
    split: str | None = None,
    tolerance: float = TOLERANCE,
) -> DetectionDataset:
    path = Path(json_path)
    data = _load_json(path)
    log = IssueLog()
    try:
        cats = sorted(data["categories"], key=lambda c: int(c["id"]))
        cat_index = {int(c["id"]): i for i, c in enumerate(cats)}
        names = [str(c["name"]) for c in cats]
    except (KeyError, TypeError, ValueError):
        raise DatasetError(f"{path}: every category needs an integer 'id' and a 'name'", path) from None
    if not names:
        raise DatasetError(f"{path}: no categories", path)
    try:
        shapes = resolve_shapes(names, {i: sh for i, c in enumerate(cats) if (sh := _category_shape(c))}, source=str(path))
    except ValueError as exc:
        raise DatasetError(str(exc), path) from None

    root = None if image_root is None else Path(image_root)
    images: dict[int, dict] = {}
    for k, img in enumerate(data["images"]):
        try:
            images[int(img["id"])] = img
        except (KeyError, TypeError, ValueError):
            log.error(IssueKind.FIELD_COUNT, path, "image entry without an integer 'id'; skipped", field=f"images[{k}]")
    per_image: dict[int, list[tuple[int, Sequence, int]]] = {i: [] for i in images}
    for k, ann in enumerate(data.get("annotations") or []):
        fld = f"annotations[{k}]"
        aid = ann.get("id", "?") if isinstance(ann, dict) else "?"
        if not isinstance(ann, dict):
            log.error(IssueKind.FIELD_COUNT, path, "annotation is not an object; skipped", field=fld)
            continue
        if ann.get("image_id") not in per_image:
            log.error(IssueKind.FIELD_COUNT, path, f"annotation id {aid}: image_id {ann.get('image_id')!r} is not "
                      "in images; skipped", field=f"{fld}.image_id")
            continue
        if ann.get("category_id") not in cat_index:
            log.error(IssueKind.CLASS_OUT_OF_RANGE, path, f"annotation id {aid}: category_id "
                      f"{ann.get('category_id')!r} is not in categories; skipped", field=f"{fld}.category_id")
            continue
        if ann.get("iscrowd"):
            log.warn(IssueKind.CROWD_SKIPPED, path, f"annotation id {aid}: iscrowd annotation skipped", field=fld)
            continue
        bbox = ann.get("bbox")
        if not isinstance(bbox, (list, tuple)) or len(bbox) != 4:
            log.error(IssueKind.FIELD_COUNT, path, f"annotation id {aid}: bbox must be [x, y, w, h]; skipped",
                      field=f"{fld}.bbox")
            continue
        vals = [parse_number(v) if not isinstance(v, bool) else None for v in bbox]
        if any(v is None for v in vals):
            log.error(IssueKind.NOT_A_NUMBER, path, f"annotation id {aid}: bbox {bbox!r} holds a non-number; skipped",
                      field=f"{fld}.bbox")
            continue
        per_image[ann["image_id"]].append((cat_index[ann["category_id"]], vals, k))

    samples: list[Sample] = []
    for iid, img in images.items():
        file_name = str(img.get("file_name", ""))
        im = _resolve_image(file_name, path.parent, root)
        w, h = _int_or_none(img.get("width")), _int_or_none(img.get("height"))
        if verify_images or not (w and h):
            try:
                rw, rh = image_size(im, verify_images)
            except DatasetError as exc:
                log.error(exc.kind, im, f"{exc.args[0].removeprefix(f'{im}: ')} (image id {iid}); image skipped")
                continue
            if w and h and (rw, rh) != (w, h):
                log.error(IssueKind.SIZE_MISMATCH, im, f"image is {rw}x{rh} but {path.name} says {w}x{h} (image id "
                          f"{iid}); its boxes cannot be trusted, image skipped")
                continue
            w, h = rw, rh
        boxes, ids = [], []
        for cls, (x, y, bw, bh), k in per_image[iid]:
            box = check_pixel_box((x, y, x + bw, y + bh), w, h, log, path, field=f"annotations[{k}].bbox",
                                  context=f"image {file_name}", tolerance=tolerance)
            if box is not None:
                boxes.append(box)
                ids.append(cls)
        b = np.array(boxes, np.float32).reshape(-1, 4)
        c = np.array(ids, np.int64)
        dup = duplicate_mask(b, c)
        for j in np.flatnonzero(dup):
            log.warn(IssueKind.DUPLICATE_BOX, path, f"image {file_name}: duplicate box of class {names[c[j]]}; dropped")
        samples.append(Sample(im, w, h, b[~dup], c[~dup], path))
    return DetectionDataset(names, shapes, samples, path.parent, log.issues, split or split_name(path), "coco")


def _category_shape(cat: dict) -> str | None:
    """A category's "shape", else its supercategory where that names a shape type (the synthetic set's way)."""
    if cat.get("shape"):
        return str(cat["shape"])
    sup = str(cat.get("supercategory") or "").strip().lower()
    return sup if sup in {s.value for s in ShapeType} else None


def _int_or_none(v) -> int | None:
    try:
        return int(v) if v else None
    except (TypeError, ValueError):
        return None


def split_name(json_path: Path) -> str:
    """'val' for ds/val/annotations.json or instances_val2017.json; else 'train'."""
    for token in (json_path.parent.name.lower(), json_path.stem.lower()):
        for s in ("train", "val", "test"):
            if token == s or token.startswith(f"instances_{s}") or token.endswith(f"_{s}"):
                return s
    return "train"


def to_coco_dict(dataset: DetectionDataset, file_names: Sequence[str] | None = None) -> dict:
    """The COCO instances dict of a dataset (image ids 1..N, category id = class id + 1)."""
    images, annotations = [], []
    for i, s in enumerate(dataset.samples):
        w, h = (s.width, s.height) if s.width and s.height else sample_size(s)
        images.append({"id": i + 1, "file_name": file_names[i] if file_names else str(s.image), "width": int(w),
                       "height": int(h)})
        for (x1, y1, x2, y2), c in zip(s.boxes.astype(np.float64), s.class_ids):
            bw, bh = x2 - x1, y2 - y1
            annotations.append({
                "id": len(annotations) + 1, "image_id": i + 1, "category_id": int(c) + CATEGORY_OFFSET,
                "bbox": [round(x1, 4), round(y1, 4), round(bw, 4), round(bh, 4)], "area": round(bw * bh, 4),
                "iscrowd": 0,
            })
    categories = [
        {"id": i + CATEGORY_OFFSET, "name": n, "supercategory": sh.value, "shape": sh.value}
        for i, (n, sh) in enumerate(zip(dataset.names, dataset.shapes))
    ]
    return {"info": {"description": "written by edgegrasp"}, "licenses": [], "images": images,
            "annotations": annotations, "categories": categories}


def write(dataset: DetectionDataset, json_path: str | Path, file_names: Sequence[str] | None = None) -> Path:
    """Write one split as a COCO json; `file_names` (relative to the json's folder) default to absolute paths."""
    out = Path(json_path)
    atomic_write_text(out, json.dumps(to_coco_dict(dataset, file_names)))
    return out
