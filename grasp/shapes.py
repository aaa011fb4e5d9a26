"""Per-shape grasp geometry (the paper's Algorithm 1), on one crop.

Each `fit_<shape>(crop)` returns a `ShapeFit` in crop pixels or raises
`NoGrasp(reason)`. The paper's method is the primary path of each; where it
finds nothing the documented fallback is a contour of an Otsu mask of the
crop (`params.use_fallbacks`), and the fit's `note` says so.

| shape | primary path | grasp point | yaw (closing axis) |
|---|---|---|---|
| circle | Canny -> Gaussian -> HoughCircles (radius and centre gated by the box), then a least-squares circle fit to the Canny pixels near the Hough circle | rim point above the centre (xc, yc - r) | radial: -90 |
| square | Canny -> HoughLinesP -> intersections of pairs crossing at 90 +- 5 deg -> minAreaRect, sides refined by line fits to nearby Canny pixels | midpoint of an edge (CONTRACTS rule) | the edge normal |
| polygon | Gaussian -> Otsu -> opening -> largest contour -> minAreaRect | the rectangle's centre | the rectangle's shorter side |
| ellipse | Canny -> closing -> largest contour -> fitEllipse, refit to the Canny pixels near the first fit | an axis end (CONTRACTS rule) | radial (centre -> point) |
| irregular | Canny -> HoughLinesP (short segments) -> convex hull of the end points | area centroid of the hull | the hull's minor principal axis |

CONTRACTS rule for several equally valid points: the smallest v; ties
within 1 px go to the smaller u.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from edgegrasp.grasp import cvcompat as cvc
from edgegrasp.grasp.params import GraspParams


class NoGrasp(Exception):
    """No grasp could be found on this crop; the message is the reason."""


@dataclass
class ShapeFit:
    """A grasp found on a crop, in crop pixels.

    point: the grasp pixel. yaw_deg: the closing axis, folded to [-90, 90).
    center: the dish centre. extent_closing / extent_across: the dish's
    extent along the closing axis and across it (pixels), for pick planning.
    rim: True when the gripper grips the rim at `point` (circle, square,
    ellipse), False when it straddles the whole dish (polygon, irregular).
    note: set when a fallback was used.
    """

    point: np.ndarray
    yaw_deg: float
    center: np.ndarray
    extent_closing: float
    extent_across: float
    rim: bool
    note: str | None = None


@dataclass
class Crop:
    """A grayscale crop around one detection box, with cached edge maps."""

    gray: np.ndarray  # uint8 HxW
    box: np.ndarray  # (4,) x1, y1, x2, y2 in crop pixels
    params: GraspParams = field(default_factory=GraspParams)

    @property
    def side(self) -> float:
        return float(min(self.box[2] - self.box[0], self.box[3] - self.box[1]))

    @property
    def box_center(self) -> np.ndarray:
        return np.array([(self.box[0] + self.box[2]) / 2.0, (self.box[1] + self.box[3]) / 2.0])

    @cached_property
    def blurred(self) -> np.ndarray:
        s = self.params.blur_sigma
        return cv2.GaussianBlur(self.gray, (0, 0), s) if s > 0 else self.gray

    @cached_property
    def otsu(self) -> tuple[float, np.ndarray]:
        """Otsu threshold and the foreground mask (255 = dish), polarity chosen from the crop border."""
        t, m = cv2.threshold(self.blurred, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        border = np.concatenate([m[0], m[-1], m[:, 0], m[:, -1]])
        if border.size and np.mean(border > 0) > 0.5:
            m = cv2.bitwise_not(m)
        return float(t), m

    @cached_property
    def canny_thresholds(self) -> tuple[float, float]:
        p = self.params
        if not p.canny_auto:
            return p.canny_low, p.canny_high
        t, m = self.otsu
        fg = self.blurred[m > 0]
        bg = self.blurred[m == 0]
        contrast = abs(float(fg.mean()) - float(bg.mean())) if fg.size and bg.size else 0.0
        # A step of height C gives a Sobel-3 gradient of about 4 C: keep edges above a fraction of it.
        high = max(p.canny_min_high, p.canny_auto_high * 4.0 * contrast)
        return high * p.canny_low_ratio, high

    @cached_property
    def edges(self) -> np.ndarray:
        lo, hi = self.canny_thresholds
        return cv2.Canny(self.blurred, lo, hi, L2gradient=True)

    @cached_property
    def edge_points(self) -> np.ndarray:
        ys, xs = np.nonzero(self.edges)
        return np.stack([xs, ys], axis=1).astype(np.float64)


# ---------------------------------------------------------------- helpers


def choose_candidate(points: np.ndarray, tie_px: float = 1.0) -> int:
    """CONTRACTS rule: the candidate with the smallest v; ties within `tie_px` go to the smaller u."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    vmin = pts[:, 1].min()
    near = np.nonzero(pts[:, 1] <= vmin + tie_px)[0]
    return int(near[np.argmin(pts[near, 0])])


def direction_deg(vec: np.ndarray) -> float:
    """Direction of a 2-D vector (from +u towards +v), folded to [-90, 90)."""
    return cvc.fold_deg(np.degrees(np.arctan2(vec[1], vec[0])))


def fit_circle_lsq(points: np.ndarray) -> tuple[float, float, float] | None:
    """Algebraic (Kasa) least-squares circle through (K, 2) points."""
    if len(points) < 3:
        return None
    x, y = points[:, 0], points[:, 1]
    A = np.stack([x, y, np.ones_like(x)], axis=1)
    b = x * x + y * y
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    xc, yc = sol[0] / 2.0, sol[1] / 2.0
    r2 = sol[2] + xc * xc + yc * yc
    if not np.isfinite(r2) or r2 <= 0:
        return None
    return float(xc), float(yc), float(np.sqrt(r2))


def largest_contour(binary: np.ndarray) -> np.ndarray | None:
    contours = cvc.find_contours(binary)
    if not contours:
        return None
    return max(contours, key=cv2.contourArea)


def mask_contour(crop: Crop) -> np.ndarray:
    """Largest external contour of the crop's Otsu foreground (after an opening); NoGrasp if implausible."""
    p = crop.params
    _, m = crop.otsu
    if p.polygon_open_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (p.polygon_open_px, p.polygon_open_px))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
    c = largest_contour(m)
    box_area = (crop.box[2] - crop.box[0]) * (crop.box[3] - crop.box[1])
    if c is None or len(c) < 5 or cv2.contourArea(c) < p.min_fill_frac * box_area:
        raise NoGrasp("no dish outline found in the box")
    return c.reshape(-1, 2).astype(np.float64)


def _extents(points: np.ndarray, yaw_deg: float) -> tuple[float, float]:
    t = np.radians(yaw_deg)
    d = np.array([np.cos(t), np.sin(t)])
    n = np.array([-d[1], d[0]])
    a, b = points @ d, points @ n
    return float(a.max() - a.min()), float(b.max() - b.min())


def _check_plausible_rect(crop: Crop, rect: "cvc.Rect | np.ndarray") -> bool:
    """The axis-aligned extent of a rectangle (or of outline points) should roughly match the detection box."""
    pts = rect.corners if isinstance(rect, cvc.Rect) else np.asarray(rect).reshape(-1, 2)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    bw, bh = crop.box[2] - crop.box[0], crop.box[3] - crop.box[1]
    tol = 0.2 * crop.side + 3.0
    return bool(
        abs((hi[0] - lo[0]) - bw) <= tol
        and abs((hi[1] - lo[1]) - bh) <= tol
        and np.all(np.abs((lo + hi) / 2 - crop.box_center) <= tol)
    )


# ---------------------------------------------------------------- circle


def fit_circle(crop: Crop) -> ShapeFit:
    p = crop.params
    side, bc = crop.side, crop.box_center
    rmin, rmax = p.circle_r_min_frac * side, p.circle_r_max_frac * side
    best: tuple[float, float, float] | None = None
    note = None
    eb = cv2.GaussianBlur(crop.edges, (0, 0), max(p.blur_sigma, 0.8))
    circles = cvc.hough_circles(
        eb, cv2.HOUGH_GRADIENT, p.circle_dp, max(side, 1.0), p.circle_param1, p.circle_param2,
        int(np.floor(rmin)), int(np.ceil(rmax)),
    )  # fmt: skip
    if len(circles):
        d_c = np.hypot(circles[:, 0] - bc[0], circles[:, 1] - bc[1])
        ok = (d_c <= p.circle_center_tol_frac * side) & (circles[:, 2] >= rmin) & (circles[:, 2] <= rmax)
        if np.any(ok):
            cand = circles[ok]
            # Prefer the circle that fills the box (the outer rim): centre offset + radius misfit.
            score = np.hypot(cand[:, 0] - bc[0], cand[:, 1] - bc[1]) + np.abs(cand[:, 2] - side / 2.0)
            best = tuple(float(x) for x in cand[int(np.argmin(score))])
    if best is not None:
        best = _refine_circle(crop, best)
    elif p.use_fallbacks:
        c = mask_contour(crop)
        fit = fit_circle_lsq(c)
        if fit is None:
            raise NoGrasp("no circle found")
        best, note = fit, "fallback: circle fitted to the Otsu outline"
    else:
        raise NoGrasp("no circle found")
    xc, yc, r = best
    if np.hypot(xc - bc[0], yc - bc[1]) > p.circle_center_tol_frac * side or not (rmin <= r <= rmax):
        raise NoGrasp("no plausible circle in the box")
    return ShapeFit(
        point=np.array([xc, yc - r]), yaw_deg=-90.0, center=np.array([xc, yc]),
        extent_closing=2 * r, extent_across=2 * r, rim=True, note=note,
    )  # fmt: skip


def _refine_circle(crop: Crop, circ: tuple[float, float, float]) -> tuple[float, float, float]:
    p = crop.params
    pts = crop.edge_points
    xc, yc, r = circ
    for _ in range(max(0, p.circle_refine_iters)):
        d = np.abs(np.hypot(pts[:, 0] - xc, pts[:, 1] - yc) - r)
        sel = pts[d <= p.circle_refine_band_px]
        if len(sel) < max(12, 0.5 * r):  # too little of the rim to trust a fit
            break
        fit = fit_circle_lsq(sel)
        if fit is None or np.hypot(fit[0] - xc, fit[1] - yc) > 2 * p.circle_refine_band_px or abs(fit[2] - r) > 2 * p.circle_refine_band_px:
            break
        xc, yc, r = fit
    return xc, yc, r


# ---------------------------------------------------------------- square


def _segment_intersections(lines: np.ndarray, angle_tol_deg: float, reach: float) -> np.ndarray:
    """Intersections of segment pairs that cross at 90 +- tol degrees and lie within `reach` of both."""
    if len(lines) < 2:
        return np.zeros((0, 2))
    p = lines[:, :2].astype(np.float64)
    d = (lines[:, 2:] - lines[:, :2]).astype(np.float64)
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 0
    p, d, length = p[keep], d[keep], length[keep]
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180.0
    i, j = np.triu_indices(len(p), k=1)
    diff = np.abs(((ang[i] - ang[j]) % 180.0) - 90.0)
    sel = diff <= angle_tol_deg
    i, j = i[sel], j[sel]
    if len(i) == 0:
        return np.zeros((0, 2))
    cross = d[i, 0] * d[j, 1] - d[i, 1] * d[j, 0]
    w = p[j] - p[i]
    s = (w[:, 0] * d[j, 1] - w[:, 1] * d[j, 0]) / cross
    t = (w[:, 0] * d[i, 1] - w[:, 1] * d[i, 0]) / cross
    beyond_i = np.maximum(0, np.maximum(-s, s - 1)) * length[i]
    beyond_j = np.maximum(0, np.maximum(-t, t - 1)) * length[j]
    ok = (beyond_i <= reach) & (beyond_j <= reach)
    return p[i[ok]] + s[ok, None] * d[i[ok]]


def _intersect_lines(p1: np.ndarray, d1: np.ndarray, p2: np.ndarray, d2: np.ndarray) -> np.ndarray | None:
    cross = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(cross) < 1e-9:
        return None
    w = p2 - p1
    s = (w[0] * d2[1] - w[1] * d2[0]) / cross
    return p1 + s * d1


def _refine_rect(crop: Crop, rect: cvc.Rect) -> cvc.Rect:
    """Refit each side of the rectangle to the Canny pixels within a band of it (away from the corners)."""
    p = crop.params
    pts = crop.edge_points
    c = rect.corners
    lines = []
    for k in range(4):
        a, b = c[k], c[(k + 1) % 4]
        e = b - a
        L = float(np.hypot(*e))
        if L < 4:
            return rect
        e = e / L
        n = np.array([-e[1], e[0]])
        rel = pts - a
        along, off = rel @ e, rel @ n
        sel = (np.abs(off) <= p.square_refine_band_px) & (along >= 0.15 * L) & (along <= 0.85 * L)
        if np.count_nonzero(sel) >= max(8, 0.2 * L):
            vx, vy, x0, y0 = cv2.fitLine(pts[sel].astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
            lines.append((np.array([x0, y0], np.float64), np.array([vx, vy], np.float64)))
        else:
            lines.append((a, e))
    corners = []
    for k in range(4):
        q = _intersect_lines(*lines[k - 1], *lines[k])
        if q is None:
            return rect
        corners.append(q)
    corners = np.array(corners)
    # Reject a refinement that moved a corner far (a band that caught another edge).
    if np.max(np.hypot(*(corners - c).T)) > 3 * p.square_refine_band_px:
        return rect
    return cvc.Rect(center=corners.mean(axis=0), corners=corners)


def fit_square(crop: Crop) -> ShapeFit:
    p = crop.params
    side = crop.side
    note = None
    lines = cvc.hough_lines_p(
        crop.edges, p.hough_rho, np.radians(p.hough_theta_deg), p.hough_threshold,
        max(4.0, p.hough_min_line_frac * side), p.hough_max_gap_px,
    )  # fmt: skip
    rect = None
    if len(lines) >= 2:
        if len(lines) > 80:  # keep the longest: O(n^2) pairs
            lens = np.hypot(lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1])
            lines = lines[np.argsort(-lens)[:80]]
        pts = _segment_intersections(lines, p.square_angle_tol_deg, p.square_corner_reach_frac * side)
        h, w = crop.gray.shape
        inside = (pts[:, 0] >= -2) & (pts[:, 0] <= w + 1) & (pts[:, 1] >= -2) & (pts[:, 1] <= h + 1)
        pts = pts[inside]
        if len(pts) >= 3:
            r = cvc.min_area_rect(pts)
            if min(r.side_lengths) >= 0.3 * side and _check_plausible_rect(crop, r):
                rect = r
    if rect is None:
        if not p.use_fallbacks:
            raise NoGrasp("no square corners found")
        rect = cvc.min_area_rect(mask_contour(crop))
        note = "fallback: minAreaRect of the Otsu outline"
        if not _check_plausible_rect(crop, rect):
            raise NoGrasp("no square outline found in the box")
    if p.square_refine:
        rect = _refine_rect(crop, rect)
    mids = rect.edge_midpoints()
    k = choose_candidate(mids)
    yaw = direction_deg(mids[k] - rect.center)
    l0, l1 = rect.side_lengths
    # Edge k has length l_{k%2}; the closing axis is its normal, across which the dish spans the other side.
    ext_closing, ext_across = (l1, l0) if k % 2 == 0 else (l0, l1)
    return ShapeFit(mids[k], yaw, rect.center, ext_closing, ext_across, rim=True, note=note)


# ---------------------------------------------------------------- polygon


def fit_polygon(crop: Crop) -> ShapeFit:
    c = mask_contour(crop)
    if not _check_plausible_rect(crop, c):
        raise NoGrasp("polygon outline does not match the box")
    rect = cvc.min_area_rect(c)
    yaw = rect.short_side_direction_deg()
    l0, l1 = rect.side_lengths
    return ShapeFit(rect.center.copy(), yaw, rect.center.copy(), min(l0, l1), max(l0, l1), rim=False)


# ---------------------------------------------------------------- ellipse


def _ellipse_band(pts: np.ndarray, e: cvc.Ellipse, band: float) -> np.ndarray:
    t = np.radians(e.major_deg)
    rel = pts - e.center
    x = rel @ np.array([np.cos(t), np.sin(t)])
    y = rel @ np.array([-np.sin(t), np.cos(t)])
    k = np.sqrt((x / e.a) ** 2 + (y / e.b) ** 2)
    dist = np.abs(1.0 - 1.0 / np.maximum(k, 1e-9)) * np.hypot(x, y)
    return pts[dist <= band]


def fit_ellipse(crop: Crop) -> ShapeFit:
    p = crop.params
    note = None
    e = None
    edges = crop.edges
    if p.ellipse_close_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (p.ellipse_close_px, p.ellipse_close_px))
        edges = cv2.morphologyEx(edges, cv2.MORPH_CLOSE, k)
    c = largest_contour(edges)
    box_area = (crop.box[2] - crop.box[0]) * (crop.box[3] - crop.box[1])
    if c is not None and len(c) >= 5 and cv2.contourArea(c) >= p.min_fill_frac * box_area:
        e = cvc.fit_ellipse(c.reshape(-1, 2))
    elif p.use_fallbacks:
        e = cvc.fit_ellipse(mask_contour(crop))
        note = "fallback: ellipse fitted to the Otsu outline"
    else:
        raise NoGrasp("no closed outline found")
    if not (np.isfinite(e.a) and np.isfinite(e.b) and e.b > 0.15 * crop.side and e.a < 0.8 * max(crop.box[2] - crop.box[0], crop.box[3] - crop.box[1])):
        raise NoGrasp("no plausible ellipse in the box")
    # Refine: refit to the raw Canny pixels near the first fit (the closed contour sits ~1 px outside).
    for _ in range(2):
        sel = _ellipse_band(crop.edge_points, e, p.ellipse_refine_band_px)
        if len(sel) < max(20, 0.5 * (e.a + e.b)):
            break
        e2 = cvc.fit_ellipse(sel)
        if not (np.isfinite(e2.a) and np.isfinite(e2.b)) or np.hypot(*(e2.center - e.center)) > 3 * p.ellipse_refine_band_px or abs(e2.a - e.a) > 3 * p.ellipse_refine_band_px or abs(e2.b - e.b) > 3 * p.ellipse_refine_band_px:
            break
        e = e2
    if abs(np.hypot(*(e.center - crop.box_center))) > 0.25 * crop.side + 3:
        raise NoGrasp("ellipse centre far from the box centre")
    ends = e.axis_ends()
    if p.ellipse_axis == "major":
        cand = ends[:2]
    elif p.ellipse_axis == "minor":
        cand = ends[2:]
    else:
        cand = ends
    k = choose_candidate(cand)
    pt = cand[k]
    yaw = direction_deg(pt - e.center)
    on_major = p.ellipse_axis == "major" or (p.ellipse_axis == "any" and k < 2)
    ext = (2 * e.a, 2 * e.b) if on_major else (2 * e.b, 2 * e.a)
    return ShapeFit(pt, yaw, e.center.copy(), ext[0], ext[1], rim=True, note=note)


# ---------------------------------------------------------------- irregular


def _hull_centroid_axes(hull: np.ndarray) -> tuple[np.ndarray, float]:
    """Area centroid and minor principal axis direction (deg) of a convex polygon."""
    m = cv2.moments(hull.astype(np.float32).reshape(-1, 1, 2))
    if m["m00"] <= 1e-6:
        raise NoGrasp("degenerate outline")
    cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
    major = 0.5 * np.degrees(np.arctan2(2 * m["mu11"], m["mu20"] - m["mu02"]))
    return np.array([cx, cy]), cvc.fold_deg(major + 90.0)


def fit_irregular(crop: Crop) -> ShapeFit:
    p = crop.params
    note = None
    lines = cvc.hough_lines_p(
        crop.edges, p.hough_rho, np.radians(p.hough_theta_deg), p.irregular_threshold,
        p.irregular_min_line_px, p.hough_max_gap_px,
    )  # fmt: skip
    pts = lines.reshape(-1, 2).astype(np.float64)
    # Keep end points inside the detection box (plus a little): the crop margin is background.
    b = crop.box
    tol = 2.0
    if len(pts):
        inb = (pts[:, 0] >= b[0] - tol) & (pts[:, 0] <= b[2] + tol) & (pts[:, 1] >= b[1] - tol) & (pts[:, 1] <= b[3] + tol)
        pts = pts[inb]
    hull = None
    box_area = (b[2] - b[0]) * (b[3] - b[1])
    if len(pts) >= 3:
        h = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)
        if len(h) >= 3 and cv2.contourArea(h.astype(np.float32)) >= p.min_fill_frac * box_area:
            hull = h
    if hull is None:
        if not p.use_fallbacks:
            raise NoGrasp("no outline segments found")
        hull = cv2.convexHull(mask_contour(crop).astype(np.float32)).reshape(-1, 2).astype(np.float64)
        note = "fallback: hull of the Otsu outline"
    center, yaw = _hull_centroid_axes(hull)
    ec, ea = _extents(hull, yaw)
    return ShapeFit(center, yaw, center.copy(), ec, ea, rim=False, note=note)


FITTERS = {
    "circle": fit_circle,
    "square": fit_square,
    "polygon": fit_polygon,
    "ellipse": fit_ellipse,
    "irregular": fit_irregular,
}
