"""The OpenCV-version normalisation layer, on real OpenCV and on simulated 4.x / 3.x conventions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from edgegrasp.grasp import cvcompat as cvc


def _line_image() -> np.ndarray:
    img = np.zeros((100, 100), np.uint8)
    cv2.line(img, (10, 20), (90, 20), 255, 1)
    cv2.line(img, (30, 10), (30, 90), 255, 1)
    return img


def test_hough_lines_p_is_n_by_4_on_this_opencv() -> None:
    lines = cvc.hough_lines_p(_line_image(), 1, np.pi / 180, 20, 20, 3)
    assert lines.ndim == 2 and lines.shape[1] == 4 and len(lines) >= 2 and lines.dtype == np.float32
    assert cvc.hough_lines_p(np.zeros((50, 50), np.uint8), 1, np.pi / 180, 20, 20, 3).shape == (0, 4)


def test_hough_lines_p_normalises_the_4x_shape(monkeypatch) -> None:
    raw = np.array([[[1, 2, 3, 4]], [[5, 6, 7, 8]]], np.int32)  # OpenCV 4.x: (N, 1, 4)
    monkeypatch.setattr(cvc.cv2, "HoughLinesP", lambda *a, **k: raw)
    out = cvc.hough_lines_p(np.zeros((5, 5), np.uint8), 1, 0.01, 1, 1, 1)
    assert out.shape == (2, 4) and out[1].tolist() == [5, 6, 7, 8]


def test_hough_circles_shapes(monkeypatch) -> None:
    monkeypatch.setattr(cvc.cv2, "HoughCircles", lambda *a, **k: np.array([[[10, 11, 5, 99.0], [1, 2, 3, 1.0]]]))
    out = cvc.hough_circles(np.zeros((5, 5), np.uint8), cv2.HOUGH_GRADIENT, 1, 1, 1, 1, 0, 0)
    assert out.shape == (2, 3) and out[0].tolist() == [10, 11, 5]
    monkeypatch.setattr(cvc.cv2, "HoughCircles", lambda *a, **k: None)
    assert cvc.hough_circles(np.zeros((5, 5), np.uint8), cv2.HOUGH_GRADIENT, 1, 1, 1, 1, 0, 0).shape == (0, 3)


def test_find_contours_arity(monkeypatch) -> None:
    img = np.zeros((40, 40), np.uint8)
    cv2.rectangle(img, (5, 5), (20, 20), 255, -1)
    assert len(cvc.find_contours(img)) == 1
    real = cv2.findContours
    monkeypatch.setattr(cvc.cv2, "findContours", lambda *a: (None, *real(*a)))  # OpenCV 3.x: (image, contours, hierarchy)
    assert len(cvc.find_contours(img)) == 1


@pytest.mark.parametrize("deg", [0, 10, 30, 45, 60, 80, 89.5, 90, 120, 170])
def test_min_area_rect_is_convention_free(deg: float) -> None:
    true = ((50.0, 40.0), (60.0, 24.0), deg)
    pts = cv2.boxPoints(true)
    r = cvc.min_area_rect(pts)
    assert r.center == pytest.approx([50, 40], abs=1e-3)
    assert sorted(r.side_lengths) == pytest.approx([24, 60], abs=1e-3)
    # the shorter side runs across the long axis: direction deg + 90
    assert abs(cvc.fold_deg(r.short_side_direction_deg() - (deg + 90))) < 0.01
    mids = r.edge_midpoints()
    assert sorted(np.hypot(*(mids - [50, 40]).T).round(3)) == pytest.approx([12, 12, 30, 30])


def test_min_area_rect_under_the_4_5_convention(monkeypatch) -> None:
    """OpenCV >= 4.5.1 reports angles in (0, 90] with width/height swapped: corners must not change."""
    real = cv2.minAreaRect
    pts = cv2.boxPoints(((50.0, 40.0), (60.0, 24.0), 30.0))
    (c, (w, h), a) = real(pts)
    alt = (c, (h, w), a + 90.0)
    monkeypatch.setattr(cvc.cv2, "minAreaRect", lambda p: alt)
    r = cvc.min_area_rect(pts)
    assert sorted(r.side_lengths) == pytest.approx([24, 60], abs=1e-3)
    assert abs(cvc.fold_deg(r.short_side_direction_deg() - 120.0)) < 0.01


@pytest.mark.parametrize("deg", [0, 20, 45, 70, 100, 150])
def test_fit_ellipse_reports_the_major_axis(deg: float) -> None:
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    th = np.radians(deg)
    x, y = 40 * np.cos(t), 20 * np.sin(t)
    pts = np.stack([60 + x * np.cos(th) - y * np.sin(th), 50 + x * np.sin(th) + y * np.cos(th)], 1)
    e = cvc.fit_ellipse(pts)
    assert e.a == pytest.approx(40, abs=0.1) and e.b == pytest.approx(20, abs=0.1)
    assert abs(cvc.fold_deg(e.major_deg - deg)) < 0.2
    ends = e.axis_ends()
    assert np.hypot(*(ends[0] - [60 + 40 * np.cos(th), 50 + 40 * np.sin(th)])) < 0.2 or np.hypot(
        *(ends[1] - [60 + 40 * np.cos(th), 50 + 40 * np.sin(th)])
    ) < 0.2


def test_fit_ellipse_survives_a_swapped_axis_convention(monkeypatch) -> None:
    t = np.linspace(0, 2 * np.pi, 100, endpoint=False)
    pts = np.stack([50 + 30 * np.cos(t), 50 + 10 * np.sin(t)], 1)  # major axis along x
    real = cv2.fitEllipseDirect
    (c, (w, h), a) = real(pts.astype(np.float32))
    # a version that mislabels the angle, whether the compiled fit or OpenCV itself answers
    monkeypatch.setattr(cvc.cv2, "fitEllipseDirect", lambda p: (c, (w, h), a + 90.0))
    monkeypatch.setattr(cvc.kernels, "ellipse_direct", lambda p: (True, c[0], c[1], w, h, a + 90.0))
    e = cvc.fit_ellipse(pts)
    assert abs(cvc.fold_deg(e.major_deg)) < 0.5
    monkeypatch.setattr(cvc.kernels, "ellipse_direct", lambda p: (False, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert abs(cvc.fold_deg(cvc.fit_ellipse(pts).major_deg)) < 0.5


def test_fold() -> None:
    assert cvc.fold_deg(90) == -90 and cvc.fold_deg(-90) == -90 and cvc.fold_deg(270) == -90
    assert cvc.fold_deg(100, 60) == pytest.approx(-20)
