"""Dish outlines in the dish's own frame (metres) and the geometric grasp truth.

Outlines are built in a local frame (x along the major axis, centred at the
origin), rotated by the dish's yaw and placed on the plane of its rim. Since
the camera looks straight down, projecting a plane Z = const is a similarity
map: the image outline is the rim outline scaled by fx / Z_rim and shifted.
Grasp truth is computed from the exact image-space shape parameters (centre,
radius, axes, corners), never from the rendered pixels.

Grasp rules (docs/CONTRACTS.md, DESIGN.md):
    circle     (xc, yc - r); yaw radial (centre -> grasp), symmetry 180.
    ellipse    four axis ends on the rim are candidates; pick smallest v, ties
               (1 px) to smaller u; yaw radial, symmetry 180.
    square     midpoints of the four edges are candidates, same rule; yaw =
               edge normal, symmetry 90.
    polygon    centre of the minimum-area rectangle (the centre of a regular
               polygon); yaw = direction of the min-area rectangle's shorter
               side = a flat-to-flat normal, symmetry 360/n, folded into
               [-sym/2, sym/2).
    irregular  area centroid of the convex hull; yaw = minor principal axis of
               the hull, symmetry 180.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from edgegrasp.results import ShapeType


def fold180(deg: float) -> float:
    """Fold an axis direction into [-90, 90)."""
    return float((deg + 90.0) % 180.0 - 90.0)


def fold_sym(deg: float, sym: float) -> float:
    """Fold a direction with `sym`-degree symmetry into [-sym/2, sym/2)."""
    return float((deg + sym / 2.0) % sym - sym / 2.0)


def rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


# ----------------------------------------------------------------------------- local outlines

def circle_pts(r: float, n: int = 96) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([r * np.cos(t), r * np.sin(t)], 1)


def ellipse_pts(a: float, b: float, n: int = 96) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([a * np.cos(t), b * np.sin(t)], 1)


def rounded_rect_pts(a: float, b: float, rc: float, per_corner: int = 6) -> np.ndarray:
    """Half sizes a (x), b (y), corner radius rc. Edge midpoints stay at (+-a, 0), (0, +-b)."""
    rc = min(rc, 0.45 * min(a, b))
    pts = []
    for (sx, sy, t0) in ((1, 1, 0.0), (-1, 1, 0.5 * np.pi), (-1, -1, np.pi), (1, -1, 1.5 * np.pi)):
        cxy = np.array([sx * (a - rc), sy * (b - rc)])
        t = np.linspace(t0, t0 + 0.5 * np.pi, per_corner)
        pts.append(cxy + rc * np.stack([np.cos(t), np.sin(t)], 1))
    return np.concatenate(pts, 0)


def regular_polygon_pts(n: int, r_corner: float) -> np.ndarray:
    """Vertices at angles (2k+1) pi / n: an edge normal points along +x."""
    t = (2 * np.arange(n) + 1) * np.pi / n
    return np.stack([r_corner * np.cos(t), r_corner * np.sin(t)], 1)


def leaf_pts(length: float, width: float, n: int = 80) -> np.ndarray:
    """Leaf: pointed tip at +x, rounder base at -x, slightly asymmetric."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = 0.5 * length * np.cos(t)
    tipness = np.clip(np.cos(t), 0, 1)  # 1 at the tip, 0 on the base half
    s = np.sin(t)
    y = 0.5 * width * s * np.abs(s) ** (0.9 * tipness) * (1.0 + 0.06 * np.sign(s))
    return np.stack([x, y], 1)


def fish_pts(length: float, width: float) -> np.ndarray:
    """Fish: head at +x, tapered body, forked tail fan at -x."""
    L, W = length, width
    x0, a, b = 0.08 * L, 0.40 * L, 0.5 * W
    t = np.linspace(0, 0.80 * np.pi, 30)
    upper = np.stack([x0 + a * np.cos(t), b * np.sin(t) * (0.72 + 0.28 * np.cos(t))], 1)
    tail = np.array([[-0.50 * L, 0.46 * W], [-0.40 * L, 0.0], [-0.50 * L, -0.46 * W]])
    lower = upper[::-1] * np.array([1, -1])
    return np.concatenate([upper, tail, lower[:-1]], 0)


def chopstick_pair(length: float, width: float, rng: np.random.Generator) -> list[np.ndarray]:
    """Two tapered sticks, thick end at -x, nearly parallel, total width `width`."""
    w_back = rng.uniform(0.0060, 0.0075)
    w_tip = w_back * rng.uniform(0.45, 0.6)
    gap_back = max(width - 2 * w_back, 0.002)
    gap_tip = gap_back * rng.uniform(0.2, 1.2)
    sticks = []
    for sgn in (-1, 1):
        yb, yt = sgn * (gap_back / 2 + w_back / 2), sgn * (gap_tip / 2 + w_tip / 2)
        pts = np.array([
            [-length / 2, yb - w_back / 2], [length / 2, yt - w_tip / 2],
            [length / 2, yt + w_tip / 2], [-length / 2, yb + w_back / 2],
        ])
        sticks.append(pts)
    return sticks


def chopstick_rest_pts(length: float, width: float, n: int = 64) -> np.ndarray:
    """Dumbbell / bone: round ends joined by a narrow waist."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    x = 0.5 * length * np.cos(t)
    y = 0.5 * width * np.sin(t) * (0.5 + 0.5 * np.cos(t) ** 2)
    return np.stack([x, y], 1)


def spoon_pts(length: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Chinese soup spoon: oval bowl at +x, handle to -x. Returns (outline, bowl-well outline)."""
    L, W = length, width
    ab, bb = 0.30 * L, 0.5 * W
    bcx = 0.5 * L - ab
    wh1, wh2 = 0.30 * W, 0.36 * W
    d = math.asin(min(0.95, (wh1 / 2) / bb))
    phi = np.linspace(-(np.pi - d), np.pi - d, 48)
    bowl = np.stack([bcx + ab * np.cos(phi), bb * np.sin(phi)], 1)
    cap_c = -0.5 * L + wh2 / 2
    cap_t = np.linspace(0.5 * np.pi, 1.5 * np.pi, 9)
    cap = np.stack([cap_c + (wh2 / 2) * np.cos(cap_t), (wh2 / 2) * np.sin(cap_t)], 1)
    outline = np.concatenate([bowl, cap], 0)
    well = np.stack([bcx + 0.80 * ab * np.cos(phi * 0 + np.linspace(0, 2 * np.pi, 48, endpoint=False)),
                     0.78 * bb * np.sin(np.linspace(0, 2 * np.pi, 48, endpoint=False))], 1)
    return outline, well


# ----------------------------------------------------------------------------- grasp truth

@dataclass
class GraspTruth:
    uv: tuple[float, float]
    candidates: list[tuple[float, float]]
    yaw_deg: float
    sym_deg: float


def pick_candidate(cands: list[tuple[float, float]], tol: float = 1.0) -> int:
    """Smallest v; candidates within `tol` px of it are tied and go to the smaller u."""
    vmin = min(c[1] for c in cands)
    tied = [i for i, c in enumerate(cands) if c[1] <= vmin + tol]
    return min(tied, key=lambda i: (cands[i][0], cands[i][1]))


def hull_centroid_and_axis(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Area centroid of the convex hull of `pts` and its minor principal axis angle (deg)."""
    hull = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    x, y = hull[:, 0], hull[:, 1]
    # shoelace with origin shifted to the mean for precision
    mx, my = x.mean(), y.mean()
    x, y = x - mx, y - my
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    A = cr.sum() / 2.0
    cx = ((x + xn) * cr).sum() / (6 * A)
    cy = ((y + yn) * cr).sum() / (6 * A)
    # second moments about the origin, then shift to the centroid
    sxx = ((x * x + x * xn + xn * xn) * cr).sum() / 12.0 - A * cx * cx
    syy = ((y * y + y * yn + yn * yn) * cr).sum() / 12.0 - A * cy * cy
    sxy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * cr).sum() / 24.0 - A * cx * cy
    cov = np.array([[sxx, sxy], [sxy, syy]]) / A
    w, v = np.linalg.eigh(cov)
    minor = v[:, 0]  # smallest eigenvalue
    return np.array([cx + mx, cy + my]), math.degrees(math.atan2(minor[1], minor[0]))


def grasp_truth(shape: ShapeType, params: dict) -> GraspTruth:
    """Image-space grasp truth from exact image-space shape parameters.

    params: circle {c, r}; ellipse {c, a, b, theta}; square {c, a, b, theta};
    polygon {c, r_corner, n, theta}; irregular {outline}. theta in radians,
    the direction of the local +x axis in the image.
    """
    if shape is ShapeType.CIRCLE:
        (xc, yc), r = params["c"], params["r"]
        uv = (xc, yc - r)
        return GraspTruth(uv, [uv], fold180(-90.0), 180.0)
    if shape in (ShapeType.ELLIPSE, ShapeType.SQUARE):
        c, a, b, th = np.asarray(params["c"]), params["a"], params["b"], params["theta"]
        ex, ey = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
        dirs = [ex, ey, -ex, -ey]
        lens = [a, b, a, b]
        cands = [tuple(map(float, c + l * d)) for d, l in zip(dirs, lens)]
        i = pick_candidate(cands)
        d = dirs[i]
        yaw = fold180(math.degrees(math.atan2(d[1], d[0])))
        return GraspTruth(cands[i], cands, yaw, 180.0 if shape is ShapeType.ELLIPSE else 90.0)
    if shape is ShapeType.POLYGON:
        c, n, th = params["c"], params["n"], params["theta"]
        sym = 360.0 / n
        return GraspTruth((float(c[0]), float(c[1])), [(float(c[0]), float(c[1]))],
                          fold_sym(math.degrees(th), sym), sym)
    if shape is ShapeType.IRREGULAR:
        cen, ang = hull_centroid_and_axis(np.asarray(params["outline"]))
        uv = (float(cen[0]), float(cen[1]))
        return GraspTruth(uv, [uv], fold180(ang), 180.0)
    raise ValueError(shape)
