import math

import cv2
import numpy as np
import pytest

from edgegrasp.results import ShapeType
from edgegrasp.synth import geometry as geo
from edgegrasp.synth.camera import Camera


def test_camera_intrinsics_and_roundtrip():
    cam = Camera.from_fov(416)
    assert cam.fx == cam.fy == pytest.approx(208 / math.tan(math.radians(30)))
    assert (cam.cx, cam.cy) == (207.5, 207.5)
    xyz = np.array([[0.1, -0.05, 0.6], [0.0, 0.0, 0.7]])
    assert np.allclose(cam.backproject(cam.project(xyz), xyz[:, 2]), xyz)


def test_pick_candidate_rule():
    assert geo.pick_candidate([(5, 10), (1, 3), (9, 3.5)]) == 1  # tie within 1 px -> smaller u
    assert geo.pick_candidate([(5, 10), (9, 3), (1, 4.5)]) == 1


def test_square_candidates_are_edge_midpoints():
    g = geo.grasp_truth(ShapeType.SQUARE, {"c": np.array([100.0, 100.0]), "a": 40, "b": 20,
                                           "theta": math.radians(30)})
    c = np.array([100, 100])
    ex = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    ey = np.array([-ex[1], ex[0]])
    want = [c + 40 * ex, c + 20 * ey, c - 40 * ex, c - 20 * ey]
    assert np.allclose(g.candidates, want)
    assert g.uv == pytest.approx(tuple(c - 40 * ex))  # smallest v (80 vs 82.7 for c - 20 ey)
    assert g.sym_deg == 90
    # closing axis = edge normal of the chosen edge (-ex: 210 deg -> folded 30)
    assert g.yaw_deg == pytest.approx(30.0)


def test_ellipse_axis_ends_and_circle():
    g = geo.grasp_truth(ShapeType.ELLIPSE, {"c": np.array([50.0, 60.0]), "a": 30, "b": 10, "theta": 0.0})
    assert g.uv == pytest.approx((50.0, 50.0)) and len(g.candidates) == 4 and g.yaw_deg == -90
    g = geo.grasp_truth(ShapeType.CIRCLE, {"c": (10.0, 40.0), "r": 12.5})
    assert g.uv == (10.0, 27.5) and g.yaw_deg == -90


def test_polygon_yaw_folded_by_symmetry():
    for th in (0.0, 25.0, 61.0, -100.0):
        g = geo.grasp_truth(ShapeType.POLYGON, {"c": (1.0, 2.0), "r_corner": 30, "n": 6, "theta": math.radians(th)})
        assert -30 <= g.yaw_deg < 30 and g.sym_deg == 60
        k = (g.yaw_deg - th) / 60
        assert k == pytest.approx(round(k), abs=1e-9)


def test_polygon_yaw_is_min_area_rect_short_side():
    pts = geo.regular_polygon_pts(6, 50.0) @ geo.rot(math.radians(17)).T + 200
    (cx, cy), (w, h), ang = cv2.minAreaRect(pts.astype(np.float32))
    g = geo.grasp_truth(ShapeType.POLYGON, {"c": (200.0, 200.0), "r_corner": 50, "n": 6, "theta": math.radians(17)})
    assert (cx, cy) == pytest.approx(g.uv, abs=1e-3)
    # direction of the shorter side, independently from the rect's corners
    box = cv2.boxPoints(((cx, cy), (w, h), ang))
    e = [box[1] - box[0], box[2] - box[1]]
    short = min(e, key=np.linalg.norm)
    d = math.degrees(math.atan2(short[1], short[0]))
    assert geo.fold_sym(d, 60) == pytest.approx(g.yaw_deg, abs=0.05)


def test_irregular_hull_centroid_and_minor_axis():
    rect = np.array([[0, 0], [40, 0], [40, 10], [0, 10], [20, 5]], float)  # an interior point too
    c, ang = geo.hull_centroid_and_axis(rect)
    assert c == pytest.approx([20, 5])
    assert geo.fold180(ang) == pytest.approx(-90)
    tri = np.array([[0, 0], [30, 0], [0, 30]], float)
    c, _ = geo.hull_centroid_and_axis(tri)
    m = cv2.moments(tri.astype(np.float32))
    assert c == pytest.approx([m["m10"] / m["m00"], m["m01"] / m["m00"]])
