"""Calibration images: where they come from and how they are fed, exactly like the runtime feeds them.

A source is a folder of images (searched recursively) or a dataset
(`data.yaml`, COCO json, VOC folder, or a folder holding one) with an
optional `:split` suffix (default split: train). Images are read with the
datasets package's safe loader (truncated files are errors, not grey
images) and preprocessed with the runtime's own `to_rgb` + `letterbox`, so
calibration ranges are measured on the tensors the robot will feed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np

from edgegrasp.export.errors import ExportError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")
#: Below this many calibration images the ranges are noisy: warn.
RECOMMENDED_IMAGES = 300


@dataclass(frozen=True)
class CalibrationSet:
    """The images chosen for calibration and where they came from."""

    source: str
    images: tuple[Path, ...]
    available: int

    def __len__(self) -> int:
        return len(self.images)


def _split_spec(spec: str) -> tuple[Path, str | None]:
    """'data.yaml:val' -> (data.yaml, 'val'); a plain path -> (path, None)."""
    head, sep, tail = spec.rpartition(":")
    if sep and head and tail and "/" not in tail and "\\" not in tail and not Path(spec).exists():
        return Path(head), tail
    return Path(spec), None


def _is_dataset(p: Path) -> bool:
    if p.is_file():
        return p.suffix.lower() in (".yaml", ".yml", ".json")
    if not p.is_dir():
        return False
    try:
        from edgegrasp.datasets.loader import detect_format

        detect_format(p)
        return True
    except Exception:
        return False


def list_images(spec: str | os.PathLike, default_split: str = "train") -> tuple[list[Path], str]:
    """All image paths of a calibration / verification source and a description of it."""
    path, split = _split_spec(os.fspath(spec))
    if not path.exists():
        raise ExportError(f"calibration source {path}: no such file or folder")
    if _is_dataset(path):
        split = split or default_split
        try:
            from edgegrasp.datasets import load_dataset
        except ImportError as e:  # pragma: no cover - the datasets package ships with edgegrasp
            raise ExportError(f"{path}: reading a dataset needs edgegrasp.datasets ({e})") from None
        try:
            ds = load_dataset(path, split, verify_images=False)
        except Exception as e:
            raise ExportError(f"{path}: cannot read split {split!r}: {e}") from None
        images = [s.image for s in ds.samples]
        what = f"{path}:{split}"
    elif path.is_dir():
        if split:
            raise ExportError(f"{path}: a :split suffix needs a dataset (data.yaml), not a folder of images")
        images = sorted(p for p in path.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        what = str(path)
    elif path.suffix.lower() in IMAGE_SUFFIXES:
        images, what = [path], str(path)
    else:
        raise ExportError(f"calibration source {path}: expected a folder of images or a data.yaml[:split]")
    if not images:
        raise ExportError(f"calibration source {what}: no images found (looked for {', '.join(IMAGE_SUFFIXES)})")
    return images, what


def select(images: Sequence[Path], n: int) -> list[Path]:
    """n images spread evenly over the (sorted) list: deterministic and covers the whole set."""
    images = list(images)
    if n <= 0 or n >= len(images):
        return images
    idx = np.linspace(0, len(images) - 1, n).round().astype(int)
    return [images[i] for i in idx]


def calibration_set(spec: str | os.PathLike, n: int = RECOMMENDED_IMAGES, batch: int = 1) -> CalibrationSet:
    """Choose up to n images from `spec`; ExportError when there are fewer than `batch`."""
    images, what = list_images(spec)
    chosen = select(images, n)
    if len(chosen) < max(1, batch):
        raise ExportError(
            f"calibration source {what}: {len(chosen)} image(s), fewer than the calibration batch size {batch}"
        )
    return CalibrationSet(what, tuple(chosen), len(images))


def load_bgr(path: Path) -> np.ndarray:
    """uint8 HxWx3 BGR; ExportError naming the file when it cannot be decoded."""
    try:
        from edgegrasp.datasets.images import load_image
    except ImportError:  # pragma: no cover
        load_image = None
    if load_image is not None:
        try:
            return load_image(path)
        except Exception as e:
            raise ExportError(str(e)) from None
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ExportError(f"{path}: not a decodable image")
    return img


def preprocess_image(bgr: np.ndarray, imgsz: tuple[int, int], pad_value: int = 114) -> np.ndarray:
    """The runtime's preprocessing: BGR frame -> RGB -> letterbox -> CHW float32 / 255."""
    from edgegrasp.runtime.preprocess import letterbox, to_rgb

    chw, _ = letterbox(to_rgb(bgr, "bgr"), imgsz, pad_value)
    return chw


def iter_batches(
    images: Sequence[Path],
    imgsz: tuple[int, int],
    batch: int = 1,
    on_skip: Callable[[str], None] | None = None,
) -> Iterator[np.ndarray]:
    """NCHW float32 batches of `batch` images (the last one may be shorter).

    An unreadable image is skipped (on_skip gets the message); if no image
    could be read at all, ExportError.
    """
    buf: list[np.ndarray] = []
    good = 0
    for p in images:
        try:
            buf.append(preprocess_image(load_bgr(Path(p)), imgsz))
        except ExportError as e:
            if on_skip:
                on_skip(f"skipped calibration image: {e}")
            continue
        good += 1
        if len(buf) == batch:
            yield np.stack(buf)
            buf = []
    if good == 0:
        raise ExportError(f"none of the {len(images)} calibration image(s) could be read")
    if buf:  # a short last batch: only models with a dynamic batch calibrate with batch > 1
        yield np.stack(buf)


class CalibrationReader:
    """onnxruntime CalibrationDataReader over preprocessed batches (a plain iterator with get_next)."""

    def __init__(self, batches: Iterator[np.ndarray], input_name: str = "images"):
        self._it = iter(batches)
        self.input_name = input_name

    def get_next(self) -> dict[str, np.ndarray] | None:
        b = next(self._it, None)
        return None if b is None else {self.input_name: b}

    def __iter__(self):
        return self

    def __next__(self):
        b = self.get_next()
        if b is None:
            raise StopIteration
        return b


def synthetic_images(n: int, imgsz: tuple[int, int], seed: int = 0) -> list[np.ndarray]:
    """Deterministic BGR test scenes (discs, ellipses, boxes on a textured table) for verification
    when no real images are at hand; sizes differ from imgsz so the letterbox pads."""
    import cv2

    rng = np.random.default_rng(seed)
    h, w = imgsz
    out = []
    for i in range(n):
        hh, ww = int(h * rng.uniform(0.6, 1.4)), int(w * rng.uniform(0.6, 1.4))
        img = (rng.normal(150, 25, (hh, ww, 3))).clip(0, 255).astype(np.uint8)
        img = cv2.GaussianBlur(img, (5, 5), 0)
        for _ in range(int(rng.integers(2, 6))):
            color = tuple(int(c) for c in rng.integers(0, 255, 3))
            cx, cy = int(rng.integers(0, ww)), int(rng.integers(0, hh))
            r = int(rng.integers(max(3, min(hh, ww) // 12), max(4, min(hh, ww) // 4)))
            kind = i % 3
            if kind == 0:
                cv2.circle(img, (cx, cy), r, color, -1)
            elif kind == 1:
                cv2.ellipse(img, (cx, cy), (r, max(2, r // 2)), float(rng.uniform(0, 180)), 0, 360, color, -1)
            else:
                cv2.rectangle(img, (cx - r, cy - r), (cx + r, cy + r), color, -1)
        out.append(img)
    return out
