"""Frame sources: an image file, a folder of images, a video file, a camera index or stream URL.

Each yields `Frame`s (BGR or gray or 16-bit image exactly as OpenCV decodes
it, with optional paired depth). Depth is a 16-bit PNG (or TIFF / .npy) file
for a single image, or a folder whose files are matched to image frames by
file stem (`images/000123.png` <-> `depth/000123.png`).

Errors name the file: `ImageReadError` for an unreadable / corrupt image,
`DepthMissingError` for a frame without a depth file (or a warning and
`depth=None` with missing_depth="warn").
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm", ".pnm")
DEPTH_EXTS = (".png", ".tif", ".tiff", ".npy", ".pgm")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv")


class SourceError(ValueError):
    """A source that cannot be opened or read."""


class ImageReadError(SourceError):
    """An image (or depth) file exists but cannot be decoded."""


class DepthMissingError(SourceError, FileNotFoundError):
    """A frame has no matching depth file."""


@dataclass
class Frame:
    """One frame. image: as decoded (BGR, gray or 16-bit); color: its channel order for the detector."""

    image: np.ndarray
    name: str
    index: int
    path: Path | None = None
    depth: np.ndarray | None = None
    depth_path: Path | None = None
    color: str = "bgr"


def _natural_key(p: Path) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def decode_image(data: bytes | np.ndarray, what: str = "image") -> np.ndarray:
    """Encoded bytes -> array (BGR / gray / 16-bit kept, EXIF orientation applied); ImageReadError if not an image."""
    buf = np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else np.asarray(data, np.uint8)
    if buf.size == 0:
        raise ImageReadError(f"{what}: empty data")
    img = None
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH)
    except cv2.error:
        img = None
    if img is None or img.size == 0:
        raise ImageReadError(f"{what}: not a decodable image ({buf.size} bytes)")
    return img


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file (unicode paths fine); raises FileNotFoundError / ImageReadError naming it."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"image not found: {p}")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ImageReadError(f"cannot read image {p}: {e}") from e
    try:
        return decode_image(data, what=f"image {p}")
    except ImageReadError:
        raise ImageReadError(f"cannot read image {p}: corrupt or not an image ({len(data)} bytes)") from None


def decode_depth(data: bytes | np.ndarray, what: str = "depth", validate: bool = True) -> np.ndarray:
    """Encoded depth (16-bit PNG / TIFF or .npy, single channel) -> HxW array; ImageReadError otherwise.

    validate=False returns whatever decoded (for callers that report a wrong dtype differently).
    """
    buf = np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) else np.asarray(data, np.uint8)
    if buf.size == 0:
        raise ImageReadError(f"{what}: empty data")
    if buf[:6].tobytes() == b"\x93NUMPY":
        import io

        try:
            d = np.load(io.BytesIO(buf.tobytes()), allow_pickle=False)
        except Exception as e:
            raise ImageReadError(f"{what}: bad .npy data: {e}") from None
    else:
        try:
            d = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        except cv2.error:
            d = None
        if d is None:
            raise ImageReadError(f"{what}: not a decodable depth image ({buf.size} bytes)")
    return check_depth(d, what=what) if validate else d


def check_depth(depth: np.ndarray, shape: Sequence[int] | None = None, what: str = "depth") -> np.ndarray:
    """Validate a depth frame: HxW (or HxWx1) uint16 / integer units or float metres, optionally of size shape[:2]."""
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        raise ImageReadError(f"{what}: depth must be single-channel HxW, got shape {d.shape}")
    if d.dtype == np.uint8:
        raise ImageReadError(f"{what}: depth is 8-bit; expected 16-bit depth units (e.g. millimetres) or float metres")
    if not (np.issubdtype(d.dtype, np.integer) or np.issubdtype(d.dtype, np.floating)):
        raise ImageReadError(f"{what}: depth has unsupported dtype {d.dtype}")
    if shape is not None and tuple(d.shape) != tuple(shape[:2]):
        raise ImageReadError(
            f"{what}: depth is {d.shape[1]}x{d.shape[0]} but the image is {shape[1]}x{shape[0]} (W x H)"
        )
    return d


def read_depth(path: str | os.PathLike, shape: Sequence[int] | None = None) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise DepthMissingError(f"depth file not found: {p}")
    d = decode_depth(p.read_bytes(), what=f"depth {p}")
    return d if shape is None else check_depth(d, shape, what=f"depth {p}")


def list_images(folder: str | os.PathLike) -> list[Path]:
    """Image files directly in folder (not recursive, hidden files skipped), in natural order."""
    d = Path(folder)
    return sorted(
        (p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS and not p.name.startswith(".")),
        key=_natural_key,
    )


class DepthMatcher:
    """Finds the depth frame for an image: one file, or a folder matched by stem."""

    def __init__(self, depth: str | os.PathLike | None, missing: str = "error") -> None:
        if missing not in ("error", "warn"):
            raise ValueError(f"missing must be 'error' or 'warn', got {missing!r}")
        self.missing = missing
        self.file: Path | None = None
        self.by_stem: dict[str, Path] = {}
        if depth is None:
            self.enabled = False
            return
        self.enabled = True
        p = Path(depth)
        if p.is_dir():
            for f in sorted(p.iterdir()):
                if f.is_file() and f.suffix.lower() in DEPTH_EXTS and not f.name.startswith("."):
                    self.by_stem.setdefault(f.stem, f)
        elif p.is_file():
            self.file = p
        else:
            raise SourceError(f"depth path not found: {p}")

    def find(self, frame_name: str, stem: str) -> Path | None:
        if not self.enabled:
            return None
        path = self.file if self.file is not None else self.by_stem.get(stem)
        if path is None:
            msg = f"no depth frame for {frame_name} (looked for {stem}.* in the depth folder)"
            if self.missing == "error":
                raise DepthMissingError(msg)
            warnings.warn(msg, stacklevel=3)
        return path

    def load(self, frame: Frame, stem: str) -> Frame:
        path = self.find(frame.name, stem)
        if path is not None:
            frame.depth = read_depth(path, frame.image.shape)
            frame.depth_path = path
        return frame


class FrameSource:
    """Iterable of Frames; use as a context manager so cameras / videos are released."""

    kind = "source"

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - abstract
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ImageFilesSource(FrameSource):
    """One image file or a folder of images (or an explicit list of files)."""

    kind = "images"

    def __init__(
        self,
        paths: Sequence[Path],
        depth: str | os.PathLike | None = None,
        missing_depth: str = "error",
        skip_unreadable: bool = False,
    ) -> None:
        self.paths = list(paths)
        self.depth = DepthMatcher(depth, missing_depth)
        self.skip_unreadable = skip_unreadable
        self.skipped: list[tuple[Path, str]] = []

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Frame]:
        for i, p in enumerate(self.paths):
            try:
                img = read_image(p)
            except (ImageReadError, FileNotFoundError) as e:
                if not self.skip_unreadable:
                    raise
                self.skipped.append((p, str(e)))
                warnings.warn(f"skipping unreadable image: {e}", stacklevel=2)
                continue
            yield self.depth.load(Frame(image=img, name=p.name, index=i, path=p), p.stem)


class VideoSource(FrameSource):
    """A video file, a camera index or a stream URL, read with cv2.VideoCapture.

    Depth pairing for videos uses the frame index as the stem: a depth folder
    holding 000000.png, 000001.png, ... (any zero padding) matches frame 0, 1, ...
    """

    def __init__(
        self,
        target: str | int,
        depth: str | os.PathLike | None = None,
        missing_depth: str = "error",
        max_frames: int | None = None,
    ) -> None:
        self.target = target
        self.kind = "camera" if isinstance(target, int) else "video"
        self.max_frames = max_frames
        self.depth = DepthMatcher(depth, missing_depth)
        if self.depth.by_stem:
            self.depth.by_stem = {str(int(s)) if s.isdigit() else s: p for s, p in self.depth.by_stem.items()}
        self.cap = cv2.VideoCapture(target)
        if not self.cap.isOpened():
            self.cap.release()
            what = f"camera {target}" if isinstance(target, int) else f"video {target}"
            raise SourceError(f"cannot open {what} (missing device, unsupported codec or not a video)")
        self._label = f"cam{target}" if isinstance(target, int) else Path(str(target)).stem

    def __len__(self) -> int:
        n = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT)) if self.kind == "video" else 0
        if n <= 0:
            raise TypeError("this source has no known length")
        return min(n, self.max_frames) if self.max_frames else n

    def __iter__(self) -> Iterator[Frame]:
        i = 0
        while self.max_frames is None or i < self.max_frames:
            ok, img = self.cap.read()
            if not ok or img is None:
                break
            name = f"{self._label}_{i:06d}"
            yield self.depth.load(Frame(image=img, name=name, index=i), str(i))
            i += 1

    def close(self) -> None:
        self.cap.release()


def open_source(
    source: str | os.PathLike | int,
    depth: str | os.PathLike | None = None,
    missing_depth: str = "error",
    skip_unreadable: bool = False,
    max_frames: int | None = None,
) -> FrameSource:
    """Pick the source for `source`: an int or digit string is a camera index, a URL a stream,
    a folder a folder of images, a video extension a video file, else an image file."""
    if isinstance(source, int) or (isinstance(source, str) and source.isdigit() and not Path(source).exists()):
        return VideoSource(int(source), depth, missing_depth, max_frames)
    s = os.fspath(source)
    if re.match(r"^[a-z][a-z0-9+.-]*://", s, re.I):
        return VideoSource(s, depth, missing_depth, max_frames)
    p = Path(s)
    if p.is_dir():
        paths = list_images(p)
        if not paths:
            raise SourceError(f"no images ({', '.join(IMAGE_EXTS)}) in folder {p}")
        if depth is not None and Path(depth).is_file() and len(paths) > 1:
            raise SourceError(f"depth {depth} is one file but {p} holds {len(paths)} images: give a depth folder")
        return ImageFilesSource(paths, depth, missing_depth, skip_unreadable)
    if not p.exists():
        raise SourceError(f"source not found: {p}")
    if p.suffix.lower() in VIDEO_EXTS:
        return VideoSource(str(p), depth, missing_depth, max_frames)
    return ImageFilesSource([p], depth, missing_depth, skip_unreadable)
