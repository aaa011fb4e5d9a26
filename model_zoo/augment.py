"""Training augmentation on numpy arrays: mosaic, random affine, HSV jitter, flips.

Every random choice comes from the `np.random.Generator` passed in, so a
sample's augmentation depends only on (seed, epoch, index): a resumed run
replays exactly the batches the killed run would have seen.
Boxes are float32 [N, 4] xyxy pixels; images RGB uint8.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

PAD = 114


@dataclass(frozen=True)
class AugmentConfig:
    mosaic: float = 1.0  # probability of a 4-image mosaic
    degrees: float = 10.0  # random rotation range (+-), top-down scenes have no "up"
    translate: float = 0.1
    scale: tuple[float, float] = (0.5, 1.5)
    shear: float = 0.0
    fliplr: float = 0.5
    flipud: float = 0.5
    hsv_h: float = 0.015
    hsv_s: float = 0.6
    hsv_v: float = 0.4
    min_box_px: float = 2.0  # drop boxes narrower/shorter than this after augmentation
    min_area_kept: float = 0.2  # drop boxes that kept less than this fraction of their area

    @classmethod
    def none(cls) -> "AugmentConfig":
        return cls(mosaic=0.0, degrees=0.0, translate=0.0, scale=(1.0, 1.0), fliplr=0.0, flipud=0.0, hsv_h=0.0, hsv_s=0.0, hsv_v=0.0)


def resize_long_side(img: np.ndarray, boxes: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    h, w = img.shape[:2]
    r = size / max(h, w)
    if r != 1.0:
        img = cv2.resize(img, (max(1, round(w * r)), max(1, round(h * r))), interpolation=cv2.INTER_LINEAR)
    return img, boxes * np.float32(r)


def mosaic(images: list[np.ndarray], boxes: list[np.ndarray], classes: list[np.ndarray], size: int, rng: np.random.Generator):
    """Four images (long side already `size`) around a random centre of a 2*size canvas."""
    s = size
    canvas = np.full((2 * s, 2 * s, 3), PAD, np.uint8)
    xc, yc = (int(rng.uniform(0.5 * s, 1.5 * s)) for _ in range(2))
    out_boxes, out_cls = [], []
    for k, (img, b, c) in enumerate(zip(images, boxes, classes)):
        h, w = img.shape[:2]
        if k == 0:  # top left
            x1a, y1a, x2a, y2a = max(xc - w, 0), max(yc - h, 0), xc, yc
            x1b, y1b = w - (x2a - x1a), h - (y2a - y1a)
        elif k == 1:  # top right
            x1a, y1a, x2a, y2a = xc, max(yc - h, 0), min(xc + w, 2 * s), yc
            x1b, y1b = 0, h - (y2a - y1a)
        elif k == 2:  # bottom left
            x1a, y1a, x2a, y2a = max(xc - w, 0), yc, xc, min(2 * s, yc + h)
            x1b, y1b = w - (x2a - x1a), 0
        else:  # bottom right
            x1a, y1a, x2a, y2a = xc, yc, min(xc + w, 2 * s), min(2 * s, yc + h)
            x1b, y1b = 0, 0
        canvas[y1a:y2a, x1a:x2a] = img[y1b : y1b + (y2a - y1a), x1b : x1b + (x2a - x1a)]
        dx, dy = x1a - x1b, y1a - y1b
        if len(b):
            out_boxes.append(b + np.array([dx, dy, dx, dy], np.float32))
            out_cls.append(c)
    b = np.concatenate(out_boxes) if out_boxes else np.zeros((0, 4), np.float32)
    c = np.concatenate(out_cls) if out_cls else np.zeros(0, np.int64)
    return canvas, b, c


def random_affine(
    img: np.ndarray, boxes: np.ndarray, classes: np.ndarray, out_size: int, cfg: AugmentConfig, rng: np.random.Generator,
    base_scale: float | None = None,
):
    """Rotate / scale / translate `img` about its centre into an out_size x out_size image.

    base_scale: the zoom at random scale 1. Default: fit the image's long side
    to out_size. A mosaic canvas passes 1.0 so its objects keep their size and
    the output is a window on the canvas's centre (as YOLOX does).
    """
    h, w = img.shape[:2]
    if base_scale is None:
        base_scale = out_size / max(h, w)
    C = np.eye(3)
    C[0, 2], C[1, 2] = -w / 2, -h / 2
    R = np.eye(3)
    angle = rng.uniform(-cfg.degrees, cfg.degrees)
    scale = rng.uniform(*cfg.scale) * base_scale
    R[:2] = cv2.getRotationMatrix2D((0, 0), angle, scale)
    S = np.eye(3)
    S[0, 1] = np.tan(np.radians(rng.uniform(-cfg.shear, cfg.shear)))
    S[1, 0] = np.tan(np.radians(rng.uniform(-cfg.shear, cfg.shear)))
    T = np.eye(3)
    T[0, 2] = rng.uniform(0.5 - cfg.translate, 0.5 + cfg.translate) * out_size
    T[1, 2] = rng.uniform(0.5 - cfg.translate, 0.5 + cfg.translate) * out_size
    M = T @ S @ R @ C
    out = cv2.warpAffine(img, M[:2], (out_size, out_size), borderValue=(PAD, PAD, PAD))
    if len(boxes) == 0:
        return out, boxes, classes
    corners = np.stack(
        [boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]], axis=1
    ).reshape(-1, 2)
    pts = np.c_[corners, np.ones(len(corners))] @ M[:2].T
    pts = pts.reshape(-1, 4, 2)
    new = np.concatenate([pts.min(1), pts.max(1)], 1)
    if abs(angle) > 1e-3:
        # The rotated bounding box of a rotated box overstates the object; shrink it halfway
        # back towards the rotation-free extent (the object is not a rectangle filling its box).
        cx, cy = (new[:, 0] + new[:, 2]) / 2, (new[:, 1] + new[:, 3]) / 2
        bw = (boxes[:, 2] - boxes[:, 0]) * scale
        bh = (boxes[:, 3] - boxes[:, 1]) * scale
        a = np.radians(angle)
        rw = np.abs(bw * np.cos(a)) + np.abs(bh * np.sin(a))
        rh = np.abs(bw * np.sin(a)) + np.abs(bh * np.cos(a))
        tw, th = (rw + bw) / 2, (rh + bh) / 2
        tw = np.minimum(tw, new[:, 2] - new[:, 0])
        th = np.minimum(th, new[:, 3] - new[:, 1])
        new = np.stack([cx - tw / 2, cy - th / 2, cx + tw / 2, cy + th / 2], 1)
    area0 = (new[:, 2] - new[:, 0]) * (new[:, 3] - new[:, 1])
    new = new.clip(0, out_size)
    bw, bh = new[:, 2] - new[:, 0], new[:, 3] - new[:, 1]
    keep = (bw > cfg.min_box_px) & (bh > cfg.min_box_px) & (bw * bh > cfg.min_area_kept * np.maximum(area0, 1e-6))
    return out, new[keep].astype(np.float32), classes[keep]


def hsv_jitter(img: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator) -> np.ndarray:
    if not (cfg.hsv_h or cfg.hsv_s or cfg.hsv_v):
        return img
    gains = rng.uniform(-1, 1, 3) * np.array([cfg.hsv_h, cfg.hsv_s, cfg.hsv_v]) + 1
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    x = np.arange(256, dtype=np.float32)
    lut_h = ((x * gains[0]) % 180).astype(np.uint8)
    lut_s = np.clip(x * gains[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gains[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hsv[..., 0], lut_h), cv2.LUT(hsv[..., 1], lut_s), cv2.LUT(hsv[..., 2], lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def flips(img: np.ndarray, boxes: np.ndarray, cfg: AugmentConfig, rng: np.random.Generator):
    h, w = img.shape[:2]
    boxes = boxes.copy()
    if rng.random() < cfg.fliplr:
        img = img[:, ::-1]
        boxes[:, [0, 2]] = w - boxes[:, [2, 0]]
    if rng.random() < cfg.flipud:
        img = img[::-1]
        boxes[:, [1, 3]] = h - boxes[:, [3, 1]]
    return np.ascontiguousarray(img), boxes
