"""One entry point for every format: `load_dataset`, `load_splits`, `convert`.

What `path` may be:

- a YOLO `data.yaml` (or a folder holding one),
- a COCO instances json, or a folder with `<split>/annotations.json` (the
  synthetic layout) or `annotations/instances_<split>*.json`,
- a Pascal VOC folder (holding `Annotations/`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from edgegrasp.datasets.dataset import DatasetError, DetectionDataset
from edgegrasp.datasets.formats import coco, voc, yolo
from edgegrasp.datasets.formats._common import TOLERANCE

FORMATS = ("yolo", "coco", "voc")


def detect_format(path: str | Path) -> tuple[str, Path]:
    """(format, the path its reader takes); raises DatasetError when nothing fits."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such file or folder", p)
    if p.is_file():
        if p.suffix.lower() in (".yaml", ".yml"):
            return "yolo", p
        if p.suffix.lower() == ".json":
            return "coco", p
        raise DatasetError(f"{p}: expected a data.yaml, a COCO .json or a Pascal VOC folder", p)
    for name in ("data.yaml", "data.yml"):
        if (p / name).is_file():
            return "yolo", p / name
    if voc.is_voc_root(p):
        return "voc", p
    if _coco_split_files(p):
        return "coco", p
    if (p / "annotations.json").is_file():
        return "coco", p / "annotations.json"
    raise DatasetError(
        f"{p}: no data.yaml, no Annotations/ (VOC) and no COCO annotations json found in this folder", p
    )


def _coco_split_files(folder: Path) -> dict[str, Path]:
    found: dict[str, Path] = {}
    for split in ("train", "val", "test"):
        direct = folder / split / "annotations.json"
        if direct.is_file():
            found[split] = direct
            continue
        hits = sorted((folder / "annotations").glob(f"instances_{split}*.json")) if (folder / "annotations").is_dir() else []
        if hits:
            found[split] = hits[0]
    return found


def available_splits(path: str | Path) -> list[str]:
    """The splits a dataset defines, in train, val, test order."""
    fmt, p = detect_format(path)
    if fmt == "yolo":
        return yolo.splits_of(p)
    if fmt == "voc":
        return voc.splits_of(p)
    if p.is_dir():
        return list(_coco_split_files(p))
    return [coco.split_name(p)]


def load_dataset(
    path: str | Path,
    split: str = "train",
    *,
    verify_images: bool = True,
    drop_image_on_bad_row: bool = False,
    tolerance: float = TOLERANCE,
) -> DetectionDataset:
    """Read one split of a dataset in any supported format.

    Bad rows and bad images never raise: they are skipped and recorded in
    `dataset.issues`. verify_images=True decodes every image once (catches
    corrupt and truncated files; about 3 ms per 640x640 JPEG); False reads
    sizes from the file headers only. drop_image_on_bad_row=True skips a whole
    image whose label file has a bad row (its unlabelled object would
    otherwise teach the model "background"). Raises DatasetError only when
    the dataset itself cannot be read (missing data.yaml, unknown split).
    A single COCO json is one split whatever `split` says.
    """
    fmt, p = detect_format(path)
    if fmt == "yolo":
        return yolo.read(p, split, verify_images=verify_images, drop_image_on_bad_row=drop_image_on_bad_row,
                         tolerance=tolerance)
    if fmt == "voc":
        return voc.read(p, split, verify_images=verify_images, tolerance=tolerance)
    if p.is_dir():
        files = _coco_split_files(p)
        if split not in files:
            raise DatasetError(f"{p}: no '{split}' split (it has: {', '.join(files) or 'none'})", p)
        return coco.read(files[split], verify_images=verify_images, split=split, tolerance=tolerance)
    return coco.read(p, verify_images=verify_images, tolerance=tolerance)


def load_splits(path: str | Path, splits: Sequence[str] | None = None, **kwargs) -> dict[str, DetectionDataset]:
    """{split: dataset} for the given splits (default: all the dataset defines)."""
    names = list(splits) if splits else available_splits(path)
    return {s: load_dataset(path, s, **kwargs) for s in names}


def convert(
    src: str | Path,
    dst_dir: str | Path,
    to: str = "coco",
    *,
    splits: Sequence[str] | None = None,
    link_images: bool = False,
    verify_images: bool = True,
) -> tuple[Path, dict[str, DetectionDataset]]:
    """Convert a dataset (any format, all its splits by default) into `dst_dir`.

    Images are copied (or symlinked with link_images=True). Output layouts:
    yolo: `dst/data.yaml` + `dst/<split>/{images,labels}`; coco:
    `dst/<split>/annotations.json` + `dst/<split>/images`; voc: one VOC
    folder with `ImageSets/Main/<split>.txt` and `classes.txt`. Returns (the
    path to pass to `load_dataset`, the datasets read from `src`, whose
    `issues` say what was skipped). Samples dropped on reading are not written.
    """
    to = to.lower()
    if to not in FORMATS:
        raise ValueError(f"unknown format {to!r}; expected one of {', '.join(FORMATS)}")
    data = load_splits(src, splits, verify_images=verify_images)
    dst = Path(dst_dir)
    if dst.exists() and dst.resolve() == Path(src).resolve():
        raise ValueError("destination must differ from the source")
    if to == "yolo":
        out = yolo.write(data, dst, link_images=link_images)
    elif to == "voc":
        out = voc.write(data, dst, link_images=link_images)
    else:
        from edgegrasp.datasets.formats._common import place_image, unique_names

        for name, ds in data.items():
            fnames = unique_names(ds.samples)
            for sample, fname in zip(ds.samples, fnames):
                place_image(sample.image, dst / name / "images" / fname, link_images)
            coco.write(ds, dst / name / "annotations.json", [f"images/{f}" for f in fnames])
        out = dst
    return out, data
