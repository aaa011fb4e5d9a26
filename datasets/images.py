"""Reading images safely: a corrupt or truncated file is a clear `DatasetError`, never a silent None.

`cv2.imread` returns None for a file it cannot decode, and decodes a
truncated JPEG "successfully" (grey below the cut, a libjpeg warning on
stderr). `load_image` reads the bytes, checks that JPEG/PNG/WebP data is
complete (JPEG: an end-of-image marker after the last scan; PNG: the IEND
chunk; WebP: the RIFF length), then decodes with `cv2.imdecode`.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from edgegrasp.datasets.dataset import DatasetError, IssueKind

#: image suffixes a split folder is searched for (lower case, with the dot)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")


def is_image_file(path: str | Path) -> bool:
    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def _integrity_problem(data: bytes) -> tuple[str, str] | None:
    """(kind, message) when the bytes are visibly incomplete or not an image, else None."""
    if not data:
        return IssueKind.CORRUPT_IMAGE, "empty file"
    if data[:3] == b"\xff\xd8\xff":  # JPEG
        sos = data.rfind(b"\xff\xda")  # last start-of-scan (progressive files have several)
        if sos < 0:
            return IssueKind.TRUNCATED_IMAGE, "JPEG has no image data (no start-of-scan marker)"
        # 0xFF inside entropy-coded data is always stuffed (FF 00), so an FF D9 after the last
        # scan is the real end-of-image marker; bytes after it (phone metadata) are harmless.
        if data.find(b"\xff\xd9", sos + 2) < 0:
            return IssueKind.TRUNCATED_IMAGE, "JPEG is truncated (no end-of-image marker after the last scan)"
        return None
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if data.rfind(b"IEND") < 0:
            return IssueKind.TRUNCATED_IMAGE, "PNG is truncated (no IEND chunk)"
        return None
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP" and len(data) >= 8:
        (riff_len,) = struct.unpack("<I", data[4:8])
        if len(data) < riff_len + 8:
            return IssueKind.TRUNCATED_IMAGE, f"WebP is truncated ({len(data)} of {riff_len + 8} bytes)"
    return None


def load_image(path: str | Path, *, rgb: bool = False) -> np.ndarray:
    """Read an image as uint8 [H, W, 3] (BGR, OpenCV's order, unless rgb=True).

    Raises `DatasetError` naming the file when it is missing, empty,
    truncated or not decodable (its `kind` is the matching `IssueKind`).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"{p}: image file not found", p, IssueKind.MISSING_IMAGE) from None
    except OSError as exc:
        raise DatasetError(f"{p}: cannot read image: {exc.strerror or exc}", p, IssueKind.CORRUPT_IMAGE) from None
    problem = _integrity_problem(data)
    if problem is not None:
        raise DatasetError(f"{p}: {problem[1]}", p, problem[0])
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.size == 0:
        raise DatasetError(f"{p}: not a decodable image ({len(data)} bytes)", p, IssueKind.CORRUPT_IMAGE)
    if rgb:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return image


def check_image(path: str | Path) -> tuple[int, int]:
    """Decode the image fully and return (width, height); raises `DatasetError` like `load_image`."""
    image = load_image(path)
    return int(image.shape[1]), int(image.shape[0])


def read_image_size(path: str | Path) -> tuple[int, int]:
    """(width, height) from the PNG/JPEG header without decoding; decodes other formats.

    Ignores EXIF orientation (as the header does): use `check_image` where
    that matters. Raises `DatasetError` for a missing or unreadable file.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(64 * 1024)
    except FileNotFoundError:
        raise DatasetError(f"{p}: image file not found", p, IssueKind.MISSING_IMAGE) from None
    except OSError as exc:
        raise DatasetError(f"{p}: cannot read image: {exc}", p, IssueKind.CORRUPT_IMAGE) from None
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        return int(w), int(h)
    if head[:2] == b"\xff\xd8":
        size = _jpeg_size(head)
        if size is not None:
            return size
    return check_image(p)


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    i = 2
    n = len(data)
    while i + 9 < n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (seg_len,) = struct.unpack(">H", data[i + 2 : i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # SOFn
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return int(w), int(h)
        i += 2 + seg_len
    return None
