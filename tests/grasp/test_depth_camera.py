"""Depth at the grasp point, intrinsics, deprojection and camera-to-robot transforms (known answers)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import drawing as D  # noqa: E402

from edgegrasp.grasp import (  # noqa: E402
    CameraIntrinsics,
    GraspParams,
    as_transform,
    camera_to_robot,
    depth_at,
    extract_grasp,
    top_surface_depth,
    transform_from_xz_rotations,
)

CAM = CameraIntrinsics(fx=360.0, fy=360.0, cx=79.5, cy=59.5, width=160, height=120)


# ------------------------------------------------------------------ depth_at


def test_median_ignores_holes_and_outliers() -> None:
    d = np.full((50, 50), 600, np.uint16)
    d[20:27, 20:27] = 0  # holes around the point...
    d[23, 23] = 610
    d[21, 25] = 612
    d[25, 21] = 608
    d[22, 22] = 3000  # ...and a wild outlier
    z, note = depth_at(d, 23, 23)  # 7x7 window: three valid values besides the outlier
    assert note is None and z == pytest.approx(0.610)


def test_median_of_noisy_window() -> None:
    rng = np.random.default_rng(0)
    d = (600 + rng.normal(0, 2, (40, 40))).round().astype(np.uint16)
    d[rng.random((40, 40)) < 0.3] = 0
    z, _ = depth_at(d, 20.4, 19.6)
    assert abs(z - 0.600) < 0.002


def test_float_metres_and_depth_scale() -> None:
    f = np.full((10, 10), 0.75, np.float32)
    f[5, 5] = np.nan
    assert depth_at(f, 5, 5)[0] == pytest.approx(0.75)
    u = np.full((10, 10), 7500, np.uint16)  # 0.1 mm units
    assert depth_at(u, 5, 5, depth_scale=0.0001)[0] == pytest.approx(0.75)


def test_no_depth_cases() -> None:
    assert depth_at(None, 3, 3) == (None, None)
    z, note = depth_at(np.zeros((20, 20), np.uint16), 10, 10)
    assert z is None and "holes" in note
    z, note = depth_at(np.ones((20, 20), np.uint16), 50, 10)
    assert z is None and "outside" in note
    z, note = depth_at(np.ones((2, 3, 4), np.uint16), 1, 1)
    assert z is None and "shape" in note


def test_top_surface_depth_prefers_the_nearest_surface() -> None:
    rng = np.random.default_rng(1)
    # a window half on a rim at 560 mm, half on the table at 600 mm, plus holes
    d = np.full((20, 20), 600, np.uint16)
    d[:, :9] = 560
    d = (d + rng.normal(0, 1.5, d.shape)).round().astype(np.uint16)
    d[rng.random(d.shape) < 0.2] = 0
    z, _ = top_surface_depth(d, np.array([4, 4, 13, 13]))
    assert abs(z - 0.560) < 0.002
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True
    z2, _ = top_surface_depth(d, mask, (0, 0))
    assert abs(z2 - 0.560) < 0.002


# ------------------------------------------------------------------ extract_grasp with depth


def _plate_scene():
    rng = np.random.default_rng(2)
    img = D.background(120, 160, rng)
    pts = D.circle_pts(80.0, 62.0, 30.0)
    D.dish(img, pts, rng)
    depth = np.full((120, 160), 600, np.uint16)  # table at 0.6 m
    yy, xx = np.mgrid[0:120, 0:160]
    depth[np.hypot(xx - 80.0, yy - 62.0) <= 30] = 580  # the dish top 2 cm above it
    return img, pts, depth


def test_grasp_gets_depth_camera_and_robot_xyz() -> None:
    img, pts, depth = _plate_scene()
    T = transform_from_xz_rotations(180.0, 0.0, (0.1, 0.2, 0.6))
    g = extract_grasp(img, D.bbox(pts), "circle", depth=depth, camera=CAM, cam_to_robot=T)
    assert g.ok and g.reason is None
    assert g.depth_m == pytest.approx(0.580, abs=1e-6)  # the rim top, not the table beside it
    X, Y, Z = g.camera_xyz
    assert X == pytest.approx((g.u - CAM.cx) * 0.58 / CAM.fx)
    assert Y == pytest.approx((g.v - CAM.cy) * 0.58 / CAM.fy)
    assert Z == pytest.approx(0.58)
    assert g.robot_xyz == pytest.approx((0.1 + X, 0.2 - Y, 0.6 - Z))


def test_missing_depth_keeps_the_pixel_grasp() -> None:
    img, pts, _ = _plate_scene()
    g = extract_grasp(img, D.bbox(pts), "circle", depth=None, camera=CAM)
    assert g.ok and g.depth_m is None and g.camera_xyz is None and g.reason is None


def test_all_holes_keep_ok_with_a_depth_note() -> None:
    img, pts, _ = _plate_scene()
    g = extract_grasp(img, D.bbox(pts), "circle", depth=np.zeros((120, 160), np.uint16), camera=CAM)
    assert g.ok and g.depth_m is None and g.camera_xyz is None
    assert g.reason.startswith("depth:")


def test_depth_without_camera_gives_depth_only() -> None:
    img, pts, depth = _plate_scene()
    g = extract_grasp(img, D.bbox(pts), "circle", depth=depth)
    assert g.ok and g.depth_m == pytest.approx(0.58) and g.camera_xyz is None and "camera" in g.reason


def test_median_depth_mode() -> None:
    img, pts, depth = _plate_scene()
    g = extract_grasp(img, D.bbox(pts), "polygon", depth=depth, camera=CAM, params=GraspParams(depth_mode="median"))
    assert g.ok and g.depth_m == pytest.approx(0.58)  # the centre pixel lies on the dish


# ------------------------------------------------------------------ camera


def test_intrinsics_from_json_and_dict(tmp_path) -> None:
    d = {"fx": 500.0, "fy": 501.0, "cx": 207.5, "cy": 206.5, "width": 416, "height": 416, "depth_scale": 0.001}
    p = tmp_path / "camera.json"
    p.write_text(json.dumps(d))
    cam = CameraIntrinsics.from_json(p)
    assert cam == CameraIntrinsics.from_dict(d) == CameraIntrinsics.from_json(json.dumps(d))
    assert cam.to_dict() == d
    assert CameraIntrinsics.from_dict({k: v for k, v in d.items() if k != "depth_scale"}).depth_scale == 0.001
    with pytest.raises(ValueError, match="fx"):
        CameraIntrinsics.from_dict({"fy": 1, "cx": 0, "cy": 0, "width": 1, "height": 1})
    with pytest.raises(ValueError):
        CameraIntrinsics(fx=0, fy=1, cx=0, cy=0, width=1, height=1)


def test_deproject_known_answers() -> None:
    cam = CameraIntrinsics(fx=500, fy=400, cx=200, cy=100, width=400, height=200)
    assert cam.deproject(200, 100, 0.7) == pytest.approx((0, 0, 0.7))
    assert cam.deproject(300, 100, 0.5) == pytest.approx((0.1, 0, 0.5))
    assert cam.deproject(200, 20, 1.0) == pytest.approx((0, -0.2, 1.0))
    x, y, z = cam.deproject(123.0, 45.0, 0.62)
    assert cam.project(x, y, z) == pytest.approx((123.0, 45.0))
    assert cam.metres_to_px(0.1, 0.5) == pytest.approx(90.0)


def test_camera_looking_straight_down_from_0_6_m() -> None:
    """Camera 0.6 m above the robot base, optical axis pointing down, image +u along robot +x."""
    T = transform_from_xz_rotations(180.0, 0.0, (0.0, 0.0, 0.6))
    assert camera_to_robot((0, 0, 0.6), T) == pytest.approx((0, 0, 0))  # the table point below the camera
    assert camera_to_robot((0, 0, 0.5), T) == pytest.approx((0, 0, 0.1))  # 10 cm above the table
    assert camera_to_robot((0.1, 0, 0.6), T) == pytest.approx((0.1, 0, 0))  # image right = robot +x
    assert camera_to_robot((0, 0.1, 0.6), T) == pytest.approx((0, -0.1, 0))  # image down = robot -y
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3)) and np.linalg.det(T[:3, :3]) == pytest.approx(1)


def test_rotation_order_x_then_z() -> None:
    """Rotated about x first, then about the robot's z: image +u ends along robot +y for rz = 90."""
    T = transform_from_xz_rotations(180.0, 90.0, (0.5, -0.2, 0.6))
    assert camera_to_robot((0.1, 0, 0.6), T) == pytest.approx((0.5, -0.1, 0.0))
    assert camera_to_robot((0, 0.1, 0.6), T) == pytest.approx((0.6, -0.2, 0.0))
    # a camera tilted 30 degrees from straight down (rx = 150) sees its optical axis hit z = 0 ahead of it
    T2 = transform_from_xz_rotations(150.0, 0.0, (0.0, 0.0, 0.6))
    z_axis = T2[:3, :3] @ np.array([0, 0, 1.0])
    assert z_axis == pytest.approx((0, -0.5, -np.sqrt(3) / 2))


def test_as_transform_validates() -> None:
    assert as_transform(np.eye(4)).shape == (4, 4)
    assert as_transform(np.eye(4)[:3]).shape == (4, 4)
    with pytest.raises(ValueError):
        as_transform(np.eye(3))
    with pytest.raises(ValueError):
        as_transform(np.full((4, 4), np.nan))
