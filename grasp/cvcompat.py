"""The one place where OpenCV version differences are normalised.

Everything else in `edgegrasp.grasp` calls these wrappers and never looks at
OpenCV's raw return conventions. What differs between OpenCV 4.x and 5.x (and
what this module turns into one form):

- `cv2.HoughLinesP` returns (N, 4) on 5.x and (N, 1, 4) on 4.x, or None:
  `hough_lines_p` always returns float32 (N, 4) rows x1, y1, x2, y2.
- `cv2.HoughCircles` returns (1, N, 3) (sometimes (1, N, 4) with votes) or
  None: `hough_circles` returns float32 (N, 3) rows xc, yc, r.
- `cv2.findContours` returns (contours, hierarchy) on 4.x/5.x and
  (image, contours, hierarchy) on 3.x: `find_contours` returns the list.
- `cv2.minAreaRect` angles lie in [-90, 0) on 5.x (and on 4.x before 4.5.1)
  and in (0, 90] on 4.5.1+; which side is "width" follows the angle.
  `min_area_rect` returns a `Rect` built from `cv2.boxPoints` (corner order
  and side directions computed geometrically), so no caller depends on the
  angle convention.
- `cv2.fitEllipseDirect` (Fitzgibbon's direct ellipse fit; as accurate as
  `cv2.fitEllipse` on the synthetic scenes and 3-4x faster on a few hundred
  points) returns ((xc, yc), (w, h), angle) with the first axis
  along `angle`; which axis is the major one and the angle range have
  changed between versions. `fit_ellipse` returns an `Ellipse` with the
  semi-major axis `a`, semi-minor `b` and the major axis direction, checked
  against the input points' spread so that a convention change cannot flip
  major and minor silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from edgegrasp.grasp import kernels

CV_MAJOR = int(cv2.__version__.split(".")[0])


def fold_deg(angle: float, period: float = 180.0) -> float:
    """Fold an angle in degrees into [-period/2, period/2)."""
    half = period / 2.0
    return float((float(angle) + half) % period - half)


@dataclass(frozen=True)
class Rect:
    """A rotated rectangle in image pixels (u right, v down).

    corners: float64 (4, 2) in order around the rectangle, so that edge i runs
    from corners[i] to corners[(i + 1) % 4]. center: (2,). side_lengths: the
    lengths of edge 0 and edge 1 (edges 2 and 3 repeat them).
    """

    center: np.ndarray
    corners: np.ndarray

    @property
    def side_lengths(self) -> tuple[float, float]:
        (x0, y0), (x1, y1), (x2, y2) = self.corners[:3].tolist()
        return math.hypot(x1 - x0, y1 - y0), math.hypot(x2 - x1, y2 - y1)

    def edge_midpoints(self) -> np.ndarray:
        """(4, 2) midpoints of the four edges."""
        c = self.corners
        return (c + c[[1, 2, 3, 0]]) / 2.0

    def short_side_direction_deg(self) -> float:
        """Direction of the shorter side (the narrow extent), folded to [-90, 90)."""
        (x0, y0), (x1, y1), (x2, y2) = self.corners[:3].tolist()  # numpy's functions, on floats
        e0, e1 = (x1 - x0, y1 - y0), (x2 - x1, y2 - y1)
        e = e0 if np.hypot(*e0) <= np.hypot(*e1) else e1
        return fold_deg(float(np.degrees(np.arctan2(e[1], e[0]))))


@dataclass(frozen=True)
class Ellipse:
    """A fitted ellipse: centre, semi-axes a >= b and the major axis direction."""

    center: np.ndarray
    a: float
    b: float
    major_deg: float  # direction of the major axis, folded to [-90, 90)

    def axis_ends(self) -> np.ndarray:
        """(4, 2): both major axis ends, then both minor axis ends."""
        t = np.radians(self.major_deg)
        co, si = float(np.cos(t)), float(np.sin(t))
        cx, cy = self.center.tolist()
        a, b = self.a, self.b  # the arithmetic of centre +- semi-axis * direction, on floats (a third of the time)
        return np.array([[cx + a * co, cy + a * si], [cx - a * co, cy - a * si],
                         [cx + b * -si, cy + b * co], [cx - b * -si, cy - b * co]])


def hough_lines_p(
    edges: np.ndarray, rho: float, theta: float, threshold: int, min_line_length: float, max_line_gap: float
) -> np.ndarray:
    """Probabilistic Hough lines as float32 (N, 4) rows x1, y1, x2, y2 (N may be 0)."""
    lines = cv2.HoughLinesP(
        edges, rho, theta, int(threshold), minLineLength=float(min_line_length), maxLineGap=float(max_line_gap)
    )
    if lines is None:
        return np.zeros((0, 4), np.float32)
    return np.asarray(lines, dtype=np.float32).reshape(-1, 4)


def hough_circles(
    image: np.ndarray,
    method: int,
    dp: float,
    min_dist: float,
    param1: float,
    param2: float,
    min_radius: int,
    max_radius: int,
) -> np.ndarray:
    """Hough circles as float32 (N, 3) rows xc, yc, r, strongest first (N may be 0)."""
    circles = cv2.HoughCircles(
        image, method, dp, min_dist, param1=param1, param2=param2, minRadius=int(min_radius), maxRadius=int(max_radius)
    )
    if circles is None:
        return np.zeros((0, 3), np.float32)
    circles = np.asarray(circles, dtype=np.float32)
    return circles.reshape(-1, circles.shape[-1])[:, :3]


def find_contours(binary: np.ndarray, mode: int = cv2.RETR_EXTERNAL, method: int = cv2.CHAIN_APPROX_NONE) -> list:
    """Contours as a list of int32 (K, 1, 2) arrays, whatever the OpenCV version's return arity."""
    out = cv2.findContours(binary, mode, method)
    contours = out[-2]  # (contours, hierarchy) on 4.x/5.x; (image, contours, hierarchy) on 3.x
    return list(contours)


def min_area_rect(points: np.ndarray) -> Rect:
    """Minimum-area rectangle of (K, 2) points, as a version-independent `Rect`."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 2)
    (cx, cy), _, _ = raw = cv2.minAreaRect(pts)
    corners = cv2.boxPoints(raw).astype(np.float64).reshape(4, 2)
    return Rect(center=np.array([cx, cy], np.float64), corners=corners)


def fit_ellipse(points: np.ndarray) -> Ellipse:
    """Fit an ellipse to (K >= 5, 2) points; returns semi-axes a >= b and the major direction.

    OpenCV's box convention (first axis along `angle`) is used as a first
    reading, then checked against the points' second moments: if the points
    spread more along the axis read as minor, the reading is flipped.
    """
    pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 2)  # one compiled layout for the kernels
    ok, cx, cy, w, h, ang = kernels.ellipse_direct(pts)  # cv2.fitEllipseDirect's numbers, without its call
    if not ok:  # the cases OpenCV settles its own way (random offsets, its other fit, an error)
        (cx, cy), (w, h), ang = cv2.fitEllipseDirect(pts)
    if w >= h:
        a, b, major = w / 2.0, h / 2.0, ang
    else:
        a, b, major = h / 2.0, w / 2.0, ang + 90.0
    if a - b > 0.02 * a and len(pts) >= 5:
        t = math.radians(major)
        c, s = math.cos(t), math.sin(t)
        sxx, sxy, syy = kernels.second_moments(pts, float(cx), float(cy))  # second moments (times K)
        along = c * c * sxx + 2 * c * s * sxy + s * s * syy
        across = s * s * sxx - 2 * c * s * sxy + c * c * syy
        if along < across:
            major += 90.0  # the version's convention disagrees with the data: trust the data
    return Ellipse(center=np.array([cx, cy], np.float64), a=float(a), b=float(b), major_deg=fold_deg(major))
