"""Grasp points and yaw per shape type on drawn images of known geometry (real OpenCV, textured backgrounds)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import drawing as D  # noqa: E402

from edgegrasp.grasp import GraspParams, extract_grasp  # noqa: E402
from edgegrasp.grasp.cvcompat import fold_deg  # noqa: E402
from edgegrasp.results import ShapeType  # noqa: E402

PX_TOL = 2.0
YAW_TOL = 3.0


def yaw_err(a: float, b: float, sym: float) -> float:
    return abs((a - b + sym / 2.0) % sym - sym / 2.0)


def nearest(g, cands) -> float:
    c = np.asarray(cands, np.float64).reshape(-1, 2)
    return float(np.min(np.hypot(c[:, 0] - g.u, c[:, 1] - g.v)))


def scene(seed: int, kind: str = "texture", h: int = 200, w: int = 240):
    rng = np.random.default_rng(seed)
    return D.background(h, w, rng, kind), rng


# ------------------------------------------------------------------ circle


@pytest.mark.parametrize("seed,r", [(0, 22), (1, 35), (2, 50), (3, 64), (4, 28), (5, 44)])
def test_circle_rim_point_above_centre(seed: int, r: float) -> None:
    img, rng = scene(seed)
    xc, yc = 120 + rng.uniform(-15, 15), 100 + rng.uniform(-10, 10)
    pts = D.circle_pts(xc, yc, r)
    D.dish(img, pts, rng)
    img = D.noise(img, rng)
    g = extract_grasp(img, D.bbox(pts), ShapeType.CIRCLE)
    assert g.ok, g.reason
    assert np.hypot(g.u - xc, g.v - (yc - r)) < PX_TOL
    assert g.yaw_deg == pytest.approx(-90.0)


def test_circle_on_plain_background_and_gray_input() -> None:
    img, rng = scene(10, "flat")
    pts = D.circle_pts(100.3, 90.7, 40.2)
    D.dish(img, pts, rng, color=(220, 220, 220))
    gray = img[:, :, 0].copy()
    g = extract_grasp(gray, D.bbox(pts), "circle")
    assert g.ok and np.hypot(g.u - 100.3, g.v - (90.7 - 40.2)) < 1.0



@pytest.mark.parametrize("seed,ratio", [(20, 0.55), (21, 0.7), (22, 0.8)])
def test_round_dish_seen_at_an_angle_is_fitted_as_an_ellipse(seed: int, ratio: float) -> None:
    """A plate photographed from the side: its rim is an ellipse with a level major axis, in a box too
    flat for a circle. The circle class then takes the ellipse's rim point nearest the top (the far rim)."""
    img, rng = scene(seed)
    xc, yc, a = 120.0, 100.0, 64.0
    pts = D.ellipse_pts(xc, yc, a, a * ratio, 0.0)
    D.dish(img, pts, rng)
    img = D.noise(img, rng)
    g = extract_grasp(img, D.bbox(pts), "circle", params=GraspParams(note_method=True))
    assert g.ok and "seen at an angle" in g.reason
    assert np.hypot(g.u - xc, g.v - (yc - a * ratio)) < PX_TOL
    assert yaw_err(g.yaw_deg, -90.0, 180.0) < YAW_TOL  # the jaws close along the image's vertical
    off = extract_grasp(img, D.bbox(pts), "circle", params=GraspParams(circle_tilted_aspect=0.0))
    assert not off.ok and off.reason == "no plausible circle in the box"
    # seen from above (a square box) nothing changes: the circle path
    img2, rng2 = scene(seed + 10)
    pts2 = D.circle_pts(xc, yc, 45.0)
    D.dish(img2, pts2, rng2)
    g2 = extract_grasp(D.noise(img2, rng2), D.bbox(pts2), "circle", params=GraspParams(note_method=True))
    assert g2.ok and "seen at an angle" not in (g2.reason or "") and np.hypot(g2.u - xc, g2.v - (yc - 45.0)) < PX_TOL


# ------------------------------------------------------------------ square


def square_truth(c: np.ndarray, corners: np.ndarray) -> tuple[np.ndarray, float]:
    mids = (corners + np.roll(corners, -1, 0)) / 2
    i = min(range(4), key=lambda i: (mids[i][1], mids[i][0]))
    return mids, fold_deg(np.degrees(np.arctan2(*(mids[i] - c)[::-1])))


@pytest.mark.parametrize("deg", list(range(0, 90, 7)) + [89])
def test_square_edge_midpoint_and_normal(deg: int) -> None:
    img, rng = scene(100 + deg)
    c = np.array([120.0 + rng.uniform(-5, 5), 100.0 + rng.uniform(-5, 5)])
    corners = D.regular_polygon_pts(c[0], c[1], 52, 4, deg + 45)
    D.dish(img, corners, rng)
    img = D.noise(img, rng)
    g = extract_grasp(img, D.bbox(corners), ShapeType.SQUARE)
    assert g.ok, g.reason
    mids, _ = square_truth(c, corners)
    assert nearest(g, mids) < PX_TOL
    assert yaw_err(g.yaw_deg, deg, 90.0) < YAW_TOL
    # the chosen point follows the CONTRACTS rule (smallest v, ties within 1 px to the smaller u)
    assert g.v <= mids[:, 1].min() + 1.0 + PX_TOL


@pytest.mark.parametrize("deg", [10, 35, 60])
def test_rectangle_edge_midpoint(deg: int) -> None:
    img, rng = scene(200 + deg)
    c = np.array([120.0, 100.0])
    t = np.radians(deg)
    e1, e2 = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
    corners = np.array([c + sx * 60 * e1 + sy * 28 * e2 for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    D.dish(img, corners, rng)
    img = D.noise(img, rng)
    g = extract_grasp(img, D.bbox(corners), "square")
    assert g.ok, g.reason
    assert nearest(g, (corners + np.roll(corners, -1, 0)) / 2) < PX_TOL
    assert yaw_err(g.yaw_deg, deg, 90.0) < YAW_TOL


@pytest.mark.parametrize("deg,seed", [(43, 0), (47, 1), (40, 2)])
def test_rectangle_whose_end_merges_into_a_shadow_is_closed_at_the_box(deg: int, seed: int) -> None:
    """A long dark dish near 45 deg whose upper end runs into a wide shadow of its colour: straight edges give
    both long sides and one end only, and near 45 deg the box alone cannot tell a long rectangle from a
    square. The fourth side is put where the rectangle meets the box (GraspParams.square_box_side);
    without that candidate the fit misses the true edge midpoints."""
    img = np.full((200, 240, 3), (150, 180, 200), np.uint8)
    rng = np.random.default_rng(seed)
    c = np.array([120.0, 100.0])
    t = np.radians(deg)
    e1, e2 = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
    corners = np.array([c + sx * 60 * e1 + sy * 24 * e2 for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    dark = (45, 45, 45)
    D.fill(img, corners, dark)
    D.fill(img, np.array([c - 60 * e1 - 45 * e2, c - 95 * e1 - 45 * e2, c - 95 * e1 + 45 * e2, c - 60 * e1 + 45 * e2]),
           dark)  # a wide shadow beyond the upper end, whose midpoint is the grasp (the topmost edge midpoint)
    img = D.noise(img, rng, 3.0)
    mids = (corners + np.roll(corners, -1, 0)) / 2
    given = GraspParams(square_box_refiner_model="")  # the fit in this box, which the refiner would move
    g = extract_grasp(img, D.bbox(corners), "square", params=given)
    assert g.ok, g.reason
    assert nearest(g, mids) < PX_TOL
    assert yaw_err(g.yaw_deg, deg, 90.0) < YAW_TOL
    off = extract_grasp(img, D.bbox(corners), "square", params=given.replace(square_box_side=False))
    assert not off.ok or nearest(off, mids) > 2 * PX_TOL


# ------------------------------------------------------------------ polygon


@pytest.mark.parametrize("n,deg", [(6, 0), (6, 17), (6, 41), (8, 5), (8, 22), (8, 33)])
def test_regular_polygon_centre_and_flat_normal(n: int, deg: float) -> None:
    img, rng = scene(300 + n * 10 + deg)
    xc, yc = 118.4, 97.6
    # vertices at deg + 180/n: an edge normal (flat-to-flat direction) points along deg
    pts = D.regular_polygon_pts(xc, yc, 58, n, deg + 180.0 / n)
    D.dish(img, pts, rng)
    img = D.noise(img, rng)
    g = extract_grasp(img, D.bbox(pts), ShapeType.POLYGON)
    assert g.ok, g.reason
    assert np.hypot(g.u - xc, g.v - yc) < PX_TOL
    assert yaw_err(g.yaw_deg, deg, 360.0 / n) < YAW_TOL


# ------------------------------------------------------------------ ellipse


@pytest.mark.parametrize("deg,ratio", [(0, 0.6), (25, 0.7), (50, 0.55), (75, 0.65), (110, 0.6), (160, 0.75)])
def test_ellipse_axis_end(deg: float, ratio: float) -> None:
    img, rng = scene(400 + int(deg))
    xc, yc, a = 120.0, 100.0, 62.0
    b = a * ratio
    pts = D.ellipse_pts(xc, yc, a, b, deg)
    D.dish(img, pts, rng)
    img = D.noise(img, rng)
    g = extract_grasp(img, D.bbox(pts), ShapeType.ELLIPSE)
    assert g.ok, g.reason
    th = np.radians(deg)
    ex, ey = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    c = np.array([xc, yc])
    ends = np.array([c + a * ex, c - a * ex, c + b * ey, c - b * ey])
    assert nearest(g, ends) < PX_TOL
    # CONTRACTS rule: the topmost axis end (ties within 1 px to the smaller u)
    k = min(range(4), key=lambda i: (ends[i][1] > ends[:, 1].min() + 1.0, ends[i][0]))
    assert np.hypot(g.u - ends[k][0], g.v - ends[k][1]) < PX_TOL
    # yaw: radial direction centre -> grasp point
    radial = fold_deg(np.degrees(np.arctan2(ends[k][1] - yc, ends[k][0] - xc)))
    assert yaw_err(g.yaw_deg, radial, 180.0) < YAW_TOL


@pytest.mark.parametrize("seed,deg,shrink", [(0, 20, 3), (1, 60, 3), (2, 100, 4), (3, 140, 3), (4, 80, 2), (5, 35, 4)])
def test_pale_rim_behind_a_short_detector_box(seed: int, deg: float, shrink: float) -> None:
    """A sauce boat: a rim 8 grey levels off the table around a strong, dark well, and a box that
    ends `shrink` px inside the rim on every side (what the detector gives for such dishes). The
    grasp is on the faint outer rim, not on the well's edge 13 px inside it."""
    rng = np.random.default_rng(800 + seed)
    img = np.clip(np.full((200, 240, 3), 200, np.float32) + rng.normal(0, 3, (200, 240, 3)), 0, 255).astype(np.uint8)
    xc, yc, a, b = 120 + rng.uniform(-5, 5), 100 + rng.uniform(-5, 5), 60.0, 34.0
    pts = D.ellipse_pts(xc, yc, a, b, deg)
    D.fill(img, pts, (208, 208, 210))
    D.fill(img, pts, (70, 140, 215), scale_about=np.array([xc, yc]), scale=0.78)
    img = D.noise(img, rng)
    box = np.array(D.bbox(pts)) + [shrink, shrink, -shrink, -shrink]
    g = extract_grasp(img, box, ShapeType.ELLIPSE)
    assert g.ok, g.reason
    th = np.radians(deg)
    ex, ey = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    c = np.array([xc, yc])
    assert nearest(g, [c + a * ex, c - a * ex, c + b * ey, c - b * ey]) < PX_TOL


# ------------------------------------------------------------------ irregular


@pytest.mark.parametrize("seed,deg", [(0, 0), (1, 30), (2, 65), (3, 100), (4, 145)])
def test_leaf_hull_centroid_and_minor_axis(seed: int, deg: float) -> None:
    img, rng = scene(500 + seed)
    pts = D.leaf_pts(120, 100, 130, 55, deg, seed=seed)
    D.dish(img, pts, rng, rim_frac=0.85)
    img = D.noise(img, rng)
    # the fit in the box as given (the irregular refiner's own point is tested in test_box_refiner.py)
    g = extract_grasp(img, D.bbox(pts), ShapeType.IRREGULAR, params=GraspParams(irregular_box_refiner_model=""))
    assert g.ok, g.reason
    cen, hull = D.hull_centroid(pts)
    assert np.hypot(g.u - cen[0], g.v - cen[1]) < PX_TOL
    # minor principal axis of the hull: across the leaf
    x, y = (hull - cen).T
    cov = np.cov(np.stack([x, y]))  # the hull's vertex spread: the same axes for an elongated leaf
    w, v = np.linalg.eigh(cov)
    minor = fold_deg(np.degrees(np.arctan2(v[1, 0], v[0, 0])))
    assert yaw_err(g.yaw_deg, minor, 180.0) < YAW_TOL + 2.0


# ------------------------------------------------------------------ image kinds and boxes


def _one_dish():
    img, rng = scene(900)
    pts = D.regular_polygon_pts(121.0, 98.0, 55, 6, 30 + 10)
    D.dish(img, pts, rng)
    return D.noise(img, rng), pts, np.array([121.0, 98.0])


@pytest.mark.parametrize("kind", ["bgr", "rgb", "gray", "gray3d", "uint16", "float", "bgra"])
def test_image_kinds(kind: str) -> None:
    img, pts, c = _one_dish()
    im = {
        "bgr": img,
        "rgb": img[:, :, ::-1],
        "gray": img.mean(axis=2).astype(np.uint8),
        "gray3d": img.mean(axis=2, keepdims=True).astype(np.uint8),
        "uint16": img.astype(np.uint16) * 257,
        "float": img.astype(np.float32) / 255.0,
        "bgra": np.dstack([img, np.full(img.shape[:2], 255, np.uint8)]),
    }[kind]
    g = extract_grasp(im, D.bbox(pts), "polygon")
    assert g.ok, g.reason
    assert np.hypot(g.u - c[0], g.v - c[1]) < PX_TOL


@pytest.mark.parametrize("seed", range(4))
def test_detector_like_box_jitter(seed: int) -> None:
    """Boxes off by up to 2 px on each side (a detector's error) still give the rim point."""
    img, rng = scene(950 + seed)
    xc, yc, r = 118.0, 101.0, 45.0
    pts = D.circle_pts(xc, yc, r)
    D.dish(img, pts, rng)
    img = D.noise(img, rng)
    box = np.array(D.bbox(pts)) + rng.uniform(-2, 2, 4)
    g = extract_grasp(img, box, "circle")
    assert g.ok, g.reason
    assert np.hypot(g.u - xc, g.v - (yc - r)) < PX_TOL


def test_dark_dish_on_light_table() -> None:
    rng = np.random.default_rng(7)
    img = np.clip(D.background(200, 240, rng) + 120, 0, 255).astype(np.uint8)
    corners = D.regular_polygon_pts(120, 100, 50, 4, 45 + 20)
    D.dish(img, corners, rng, color=(40, 35, 30))
    g = extract_grasp(D.noise(img, rng), D.bbox(corners), "square")
    assert g.ok, g.reason
    assert nearest(g, (corners + np.roll(corners, -1, 0)) / 2) < PX_TOL


def test_paper_path_only_still_works_on_a_clean_scene() -> None:
    img, rng = scene(960, "flat")
    pts = D.circle_pts(120, 100, 40)
    D.dish(img, pts, rng)
    g = extract_grasp(img, D.bbox(pts), "circle", params=GraspParams(use_fallbacks=False))
    assert g.ok and g.reason is None
    assert np.hypot(g.u - 120, g.v - 60) < PX_TOL


def test_downscaled_work_crop_maps_back() -> None:
    """A big dish is fitted on a downscaled crop; the point must map back to full-image pixels."""
    rng = np.random.default_rng(11)
    img = D.background(400, 400, rng)
    pts = D.circle_pts(201.5, 205.0, 150.0)
    D.dish(img, pts, rng)
    g = extract_grasp(D.noise(img, rng), D.bbox(pts), "circle", params=GraspParams(work_px=96))
    assert g.ok and np.hypot(g.u - 201.5, g.v - 55.0) < PX_TOL
