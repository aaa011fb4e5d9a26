"""Helpers the format readers and writers share: box checks, number formatting, placing images."""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from edgegrasp.datasets.dataset import DatasetError, IssueKind, IssueLog, Sample
from edgegrasp.datasets.images import check_image, read_image_size

#: default tolerance for coordinates beyond the image, as a fraction of its size
TOLERANCE = 0.01


def fmt(value: float, decimals: int = 8) -> str:
    """A float without trailing zeros: 0.5 -> '0.5', 12.0 -> '12'."""
    text = f"{float(value):.{decimals}f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def parse_number(text: str) -> float | None:
    """float(text), or None when it does not parse or is nan/inf."""
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def check_pixel_box(
    box: Sequence[float],
    width: int | None,
    height: int | None,
    log: IssueLog,
    file: str | Path,
    *,
    line: int | None = None,
    field: str | None = None,
    context: str = "",
    tolerance: float = TOLERANCE,
) -> np.ndarray | None:
    """Validate an xyxy pixel box; return it clipped to the image, or None after logging an error."""
    x1, y1, x2, y2 = (float(v) for v in box)
    pre = f"{context}: " if context else ""
    if x2 <= x1 or y2 <= y1:
        log.error(
            IssueKind.NON_POSITIVE_SIZE, file, f"{pre}box has zero or negative size "
            f"(x1={fmt(x1, 3)}, y1={fmt(y1, 3)}, x2={fmt(x2, 3)}, y2={fmt(y2, 3)}); row skipped",
            line=line, field=field,
        )
        return None
    if width and height:
        tx, ty = max(1.0, tolerance * width), max(1.0, tolerance * height)
        if x1 < -tx or y1 < -ty or x2 > width + tx or y2 > height + ty:
            log.error(
                IssueKind.OUT_OF_BOUNDS, file, f"{pre}box ({fmt(x1, 1)}, {fmt(y1, 1)}, {fmt(x2, 1)}, "
                f"{fmt(y2, 1)}) extends beyond the {width}x{height} image; row skipped",
                line=line, field=field,
            )
            return None
        x1, x2 = min(max(x1, 0.0), width), min(max(x2, 0.0), width)
        y1, y2 = min(max(y1, 0.0), height), min(max(y2, 0.0), height)
        if x2 <= x1 or y2 <= y1:
            log.error(IssueKind.OUT_OF_BOUNDS, file, f"{pre}box lies outside the image; row skipped",
                      line=line, field=field)
            return None
    return np.array([x1, y1, x2, y2], np.float32)


def image_size(path: Path, verify: bool) -> tuple[int, int]:
    """(width, height): a full decode when verify (catches corrupt/truncated files), else the header."""
    return check_image(path) if verify else read_image_size(path)


def unique_names(samples: Iterable[Sample], used: set[str] | None = None, prefix: str = "") -> list[str]:
    """A file name per sample, unique by stem (case-insensitive) so label files cannot collide."""
    used = set() if used is None else used
    out = []
    for s in samples:
        stem, suffix = s.image.stem, s.image.suffix.lower()
        cand, k = prefix + stem, 1
        while cand.lower() in used:
            cand, k = f"{prefix}{stem}_{k}", k + 1
        used.add(cand.lower())
        out.append(cand + suffix)
    return out


def place_image(src: Path, dst: Path, link: bool) -> None:
    """Copy (or symlink) an image into an output dataset."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists() or dst.is_symlink():
        if dst.resolve() == src.resolve():
            return
        dst.unlink()
    if link:
        os.symlink(src.resolve(), dst)
    else:
        shutil.copy2(src, dst)


def sample_size(sample: Sample) -> tuple[int, int]:
    if sample.width and sample.height:
        return int(sample.width), int(sample.height)
    try:
        return read_image_size(sample.image)
    except DatasetError as exc:
        raise DatasetError(f"cannot write {sample.image}: its size is unknown ({exc})", sample.image) from None
