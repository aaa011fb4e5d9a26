"""Image -> model input, exactly as docs/CONTRACTS.md says.

Letterbox: resize keeping the aspect ratio, pad with 114 (before scaling) so
the image sits in the centre (an odd padding puts the extra pixel on the
bottom / right), RGB, CHW, float32 pixel / 255.

`letterbox` and `to_rgb` are pure functions: the INT8 calibration reader of
`edgegrasp.export` reuses them so calibration sees what the runtime feeds.

Box coordinates are continuous pixel coordinates (pixel i spans [i, i + 1)),
so an edge at x in the original image lies at x * sx + pad_x in the input,
with sx = new_w / w the actual per-axis resize factor; mapping back is the
exact inverse.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

COLOR_ORDERS = ("bgr", "rgb")


@dataclass(frozen=True)
class LetterboxTransform:
    """Maps boxes between original-image pixels and model-input pixels.

    scale: (sx, sy), the resize factor actually applied per axis (equal up to
    rounding of the resized size); pad: (left, top) padding in input pixels;
    orig_shape / input_shape: (H, W).
    """

    scale: tuple[float, float]
    pad: tuple[int, int]
    orig_shape: tuple[int, int]
    input_shape: tuple[int, int]

    @property
    def ratio(self) -> float:
        """The nominal aspect-preserving ratio min(H / h, W / w)."""
        (h, w), (H, W) = self.orig_shape, self.input_shape
        return min(H / h, W / w)

    def to_original(self, xyxy: np.ndarray, clip: bool = True) -> np.ndarray:
        """Input-pixel boxes [N, 4] -> original-image pixels (clipped to the image by default)."""
        b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4).copy()
        sx, sy = self.scale
        px, py = self.pad
        b[:, [0, 2]] = (b[:, [0, 2]] - px) / sx
        b[:, [1, 3]] = (b[:, [1, 3]] - py) / sy
        if clip:
            h, w = self.orig_shape
            b[:, [0, 2]] = b[:, [0, 2]].clip(0, w)
            b[:, [1, 3]] = b[:, [1, 3]].clip(0, h)
        return b.astype(np.float32)

    def to_input(self, xyxy: np.ndarray) -> np.ndarray:
        """Original-image boxes [N, 4] -> model-input pixels."""
        b = np.asarray(xyxy, dtype=np.float64).reshape(-1, 4).copy()
        sx, sy = self.scale
        px, py = self.pad
        b[:, [0, 2]] = b[:, [0, 2]] * sx + px
        b[:, [1, 3]] = b[:, [1, 3]] * sy + py
        return b.astype(np.float32)

    def points_to_original(self, uv: np.ndarray) -> np.ndarray:
        """Input-pixel points [N, 2] -> original pixels (no clipping)."""
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 2).copy()
        p[:, 0] = (p[:, 0] - self.pad[0]) / self.scale[0]
        p[:, 1] = (p[:, 1] - self.pad[1]) / self.scale[1]
        return p.astype(np.float32)


def _imgsz(imgsz: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(imgsz, (int, np.integer)):
        return int(imgsz), int(imgsz)
    h, w = (int(v) for v in imgsz)
    if h <= 0 or w <= 0:
        raise ValueError(f"imgsz must be positive, got {imgsz}")
    return h, w


def _to_uint8(image: np.ndarray) -> np.ndarray:
    dt = image.dtype
    if dt == np.uint8:
        return image
    if dt == np.uint16:  # full 16-bit range -> 8-bit: 65535 / 257 = 255
        return ((image.astype(np.uint32) + 128) // 257).astype(np.uint8)
    if dt == np.bool_:
        return image.astype(np.uint8) * 255
    if np.issubdtype(dt, np.floating):
        f = np.nan_to_num(image.astype(np.float32, copy=False), nan=0.0, posinf=255.0, neginf=0.0)
        # Floats in [0, 1] are taken as normalised; anything larger as 0..255.
        if f.size and float(f.max()) <= 1.0:
            f = f * 255.0
        return np.clip(np.rint(f), 0, 255).astype(np.uint8)
    if np.issubdtype(dt, np.integer):
        mx = int(image.max()) if image.size else 0
        if mx <= 255:
            return np.clip(image, 0, 255).astype(np.uint8)
        if mx <= 65535:
            return _to_uint8(np.clip(image, 0, 65535).astype(np.uint16))
        raise ValueError(f"integer image of dtype {dt} has values up to {mx}; expected 8- or 16-bit range")
    raise TypeError(f"unsupported image dtype {dt}")


def to_rgb(image: np.ndarray, color: str = "bgr") -> np.ndarray:
    """Any supported image -> uint8 HxWx3 RGB (C-contiguous).

    color says the channel order of 3- and 4-channel inputs: "bgr" (OpenCV
    frames, BGRA) or "rgb" (PIL / imageio, RGBA). Gray HxW / HxWx1 is
    replicated; alpha is dropped. uint16 is scaled by 1/257, floats in
    [0, 1] by 255 (other floats are taken as 0..255), bool to 0/255.
    """
    color = str(color).lower()
    if color not in COLOR_ORDERS:
        raise ValueError(f"color must be one of {COLOR_ORDERS}, got {color!r}")
    if not isinstance(image, np.ndarray):
        raise TypeError(f"expected a numpy image array, got {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
        raise ValueError(
            f"unsupported image shape {image.shape}: expected HxW, HxWx1, HxWx3 or HxWx4 (channels last)"
        )
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"empty image of shape {image.shape}")
    img = _to_uint8(image)
    if img.ndim == 2:
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        code = cv2.COLOR_BGRA2RGB if color == "bgr" else cv2.COLOR_RGBA2RGB
        return cv2.cvtColor(np.ascontiguousarray(img), code)
    if color == "bgr":
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img)


def letterbox_transform(orig_shape: Sequence[int], imgsz: int | Sequence[int]) -> LetterboxTransform:
    """The transform letterbox() applies to an image of shape (h, w) (pure arithmetic)."""
    h, w = int(orig_shape[0]), int(orig_shape[1])
    H, W = _imgsz(imgsz)
    r = min(H / h, W / w)
    new_w = min(W, max(1, int(round(w * r))))
    new_h = min(H, max(1, int(round(h * r))))
    left = (W - new_w) // 2
    top = (H - new_h) // 2
    return LetterboxTransform(scale=(new_w / w, new_h / h), pad=(left, top), orig_shape=(h, w), input_shape=(H, W))


def letterbox_image(rgb: np.ndarray, imgsz: int | Sequence[int], pad_value: int = 114) -> tuple[np.ndarray, LetterboxTransform]:
    """uint8 HxWx3 -> padded uint8 HxWx3 of size imgsz (no scaling, no transpose)."""
    t = letterbox_transform(rgb.shape[:2], imgsz)
    H, W = t.input_shape
    h, w = t.orig_shape
    new_w, new_h = int(round(w * t.scale[0])), int(round(h * t.scale[1]))
    if (new_h, new_w) != (h, w):
        rgb = cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    if (new_h, new_w) == (H, W):
        return np.ascontiguousarray(rgb), t
    left, top = t.pad
    out = cv2.copyMakeBorder(
        rgb, top, H - new_h - top, left, W - new_w - left, cv2.BORDER_CONSTANT, value=(pad_value,) * 3
    )
    return out, t


def letterbox(
    image: np.ndarray,
    imgsz: int | Sequence[int],
    pad_value: int = 114,
    scale: float = 1.0 / 255.0,
) -> tuple[np.ndarray, LetterboxTransform]:
    """RGB image (any kind `to_rgb` takes with color="rgb") -> (CHW float32 [3, H, W], transform).

    Pure: same input, same output; the image is not modified.
    """
    rgb = to_rgb(image, "rgb")
    padded, t = letterbox_image(rgb, imgsz, pad_value)
    chw = np.empty((3, *t.input_shape), dtype=np.float32)
    np.multiply(padded.transpose(2, 0, 1), np.float32(scale), out=chw, casting="unsafe")
    return chw, t


def preprocess(
    images: np.ndarray | Sequence[np.ndarray],
    imgsz: int | Sequence[int],
    color: str = "bgr",
    pad_value: int = 114,
    scale: float = 1.0 / 255.0,
    channel_order: str = "RGB",
) -> tuple[np.ndarray, list[LetterboxTransform]]:
    """One image or a list -> (NCHW float32 batch, one transform per image)."""
    if isinstance(images, np.ndarray):
        images = [images]
    if len(images) == 0:
        raise ValueError("no images to preprocess")
    H, W = _imgsz(imgsz)
    batch = np.empty((len(images), 3, H, W), dtype=np.float32)
    transforms = []
    for i, img in enumerate(images):
        chw, t = letterbox(to_rgb(img, color), (H, W), pad_value, scale)
        batch[i] = chw if channel_order.upper() == "RGB" else chw[::-1]
        transforms.append(t)
    return batch, transforms
