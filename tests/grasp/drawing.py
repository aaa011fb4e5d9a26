"""Drawn test images of known ground truth for the grasp tests (supersampled, sub-pixel exact).

Coordinates follow CONTRACTS: u right, v down, origin at the top-left pixel's centre.
"""

from __future__ import annotations

import cv2
import numpy as np

SS = 4  # supersampling factor


def background(h: int, w: int, rng: np.random.Generator, kind: str = "texture") -> np.ndarray:
    """A textured, noisy background (uint8 HxWx3)."""
    if kind == "flat":
        img = np.full((h, w, 3), 70, np.float32)
    else:
        low = cv2.resize(rng.uniform(40, 110, (h // 16 + 2, w // 16 + 2, 3)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
        yy, xx = np.mgrid[0:h, 0:w]
        stripes = 8 * np.sin(xx * 0.35 + yy * 0.12)[..., None]  # wood-grain like texture
        img = low + stripes
    img += rng.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def circle_pts(xc, yc, r, n=720):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([xc + r * np.cos(t), yc + r * np.sin(t)], 1)


def ellipse_pts(xc, yc, a, b, deg, n=720):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    th = np.radians(deg)
    x, y = a * np.cos(t), b * np.sin(t)
    return np.stack([xc + x * np.cos(th) - y * np.sin(th), yc + x * np.sin(th) + y * np.cos(th)], 1)


def regular_polygon_pts(xc, yc, R, n, deg):
    t = np.radians(deg) + np.arange(n) * 2 * np.pi / n
    return np.stack([xc + R * np.cos(t), yc + R * np.sin(t)], 1)


def leaf_pts(xc, yc, L, W, deg, wobble=0.12, seed=0, n=400):
    """A leaf-like irregular outline: pointed ends, asymmetric bulges."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = L / 2 * np.cos(t)
    y = W / 2 * np.sin(t) * (1 - 0.35 * np.cos(t)) * np.abs(np.sin(t)) ** 0.3
    k = rng.uniform(-wobble, wobble, 3)
    y = y * (1 + k[0] * np.sin(3 * t) + k[1] * np.cos(2 * t)) + k[2] * W * np.cos(t) ** 2
    th = np.radians(deg)
    return np.stack([xc + x * np.cos(th) - y * np.sin(th), yc + x * np.sin(th) + y * np.cos(th)], 1)


def fill(img: np.ndarray, pts: np.ndarray, color, scale_about=None, scale=1.0) -> None:
    """Fill a polygon given in image coordinates, anti-aliased by supersampling, in place."""
    pts = np.asarray(pts, np.float64)
    if scale_about is not None:
        pts = scale_about + (pts - scale_about) * scale
    h, w = img.shape[:2]
    lo = np.floor(pts.min(0)).astype(int) - 2
    hi = np.ceil(pts.max(0)).astype(int) + 3
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [w, h])
    if np.any(hi <= lo):
        return
    sw, sh = (hi - lo) * SS
    mask = np.zeros((sh, sw), np.uint8)
    hp = (pts - lo) * SS + (SS - 1) / 2.0
    cv2.fillPoly(mask, [np.round(hp * 8).astype(np.int32)], 255, lineType=cv2.LINE_8, shift=3)
    a = cv2.resize(mask, (hi[0] - lo[0], hi[1] - lo[1]), interpolation=cv2.INTER_AREA).astype(np.float32)[..., None] / 255
    roi = img[lo[1] : hi[1], lo[0] : hi[0]].astype(np.float32)
    img[lo[1] : hi[1], lo[0] : hi[0]] = np.clip(roi * (1 - a) + np.asarray(color, np.float32) * a + 0.5, 0, 255).astype(np.uint8)


def dish(img, pts, rng, color=None, rim_frac=0.8):
    """A dish: the outline filled, with a slightly darker inner well (a second edge inside)."""
    color = np.array(color if color is not None else rng.uniform(190, 245, 3))
    fill(img, pts, color)
    c = pts.mean(0)
    fill(img, pts, color * 0.88, scale_about=c, scale=rim_frac)


def noise(img, rng, sigma=4.0):
    return np.clip(img.astype(np.float32) + rng.normal(0, sigma, img.shape), 0, 255).astype(np.uint8)


def bbox(pts) -> list[float]:
    """Tight box in the pixel-edge convention (as detectors and the synthetic truth give them): extent + 0.5."""
    lo, hi = np.min(pts, 0), np.max(pts, 0)
    return [float(lo[0]) + 0.5, float(lo[1]) + 0.5, float(hi[0]) + 0.5, float(hi[1]) + 0.5]


def hull_centroid(pts):
    h = cv2.convexHull(np.asarray(pts, np.float32)).reshape(-1, 2).astype(np.float64)
    x, y = h[:, 0], h[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cr = x * y1 - x1 * y
    A = cr.sum() / 2
    return np.array([((x + x1) * cr).sum() / (6 * A), ((y + y1) * cr).sum() / (6 * A)]), h


def stick_scene(seed: int = 700, h: int = 200, w: int = 240):
    """A straight stick 6 px wide across a textured table: (image, stick corners, box, unit direction)."""
    rng = np.random.default_rng(seed)
    img = background(h, w, rng)
    a, b = np.array([60.0, 150.0]), np.array([180.0, 50.0])
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]]) * 3.0
    stick = np.array([a - n, b - n, b + n, a + n])
    dish(img, stick, rng)
    return noise(img, rng), stick, bbox(stick), d


def chopstick_pair(img, back, tip, rng, w_back=6.0, w_tip=3.0, gap_back=4.0, gap_tip=2.0, color=None):
    """Two tapered sticks side by side from `back` (thick ends) to `tip`, drawn in place: their eight
    corners (the pair's hull is the grasp truth's outline)."""
    back, tip = np.asarray(back, np.float64), np.asarray(tip, np.float64)
    d = (tip - back) / np.linalg.norm(tip - back)
    n = np.array([-d[1], d[0]])
    color = np.array(color if color is not None else rng.uniform(150, 230, 3))
    corners = []
    for sgn in (-1.0, 1.0):
        cb, ct = sgn * (gap_back + w_back) / 2, sgn * (gap_tip + w_tip) / 2  # the stick's centre line
        quad = np.array([back + (cb - w_back / 2) * n, tip + (ct - w_tip / 2) * n,
                         tip + (ct + w_tip / 2) * n, back + (cb + w_back / 2) * n])
        fill(img, quad, color)
        corners.append(quad)
    return np.concatenate(corners)
