"""Per-shape grasp geometry (the paper's Algorithm 1), on one crop.

Each `fit_<shape>(crop)` returns a `ShapeFit` in crop pixels or raises
`NoGrasp(reason)`.

How each shape is found
-----------------------
The paper's method gives the first candidate outline of each shape; a few
alternative candidates (listed per shape) are built from the same crop, and
every candidate is scored by one criterion:

    score = edge support - box_weight * box misfit / box side

*edge support*: the share of points sampled along the candidate outline that
lie within `support_px` of an edge pixel of a weaker Canny map
(`support_canny_scale`) and where the image gradient (of the strongest colour
channel, as Canny takes it) runs along the outline's normal
(`support_angle_deg`: texture crossing the outline does not count); *box
misfit*: how far the candidate's extent disagrees with the detection box (the
box is the dish's visible extent, so a whole dish is tangent to all four
sides; only on the sides facing the principal point may a deep dish's outer
wall, seen in perspective, widen the box by up to `wall_allow_frac` of the box
centre's distance from the principal point). The best candidate is then
refined on the Canny pixels near it (least-squares circle, ellipse refit, line
fits per square side). The paper's candidate wins ties (`prefer_paper_margin`);
when it scores `early_accept_score` the costlier alternatives are not built.
When a non-paper candidate wins, `ShapeFit.note` says which. The *colour mask*
marks colours much more common inside the box than in the crop margin around
it (`color_ratio`), which textured tables fill too.

Speed: all maps of a crop are computed once, lazily, and shared (one blur, one
per-channel Sobel that feeds both Canny maps and the orientation check, the
masks); candidates of one kind are scored in one vectorised batch; cheap
alternatives (box-inscribed outlines) are scored with the paper's candidate.

| shape | paper's candidate | alternatives | grasp point | yaw (closing axis) |
|---|---|---|---|---|
| circle | Canny -> Gaussian -> HoughCircles (on the edge map downscaled to `circle_hough_px`; + the concentric radii of each Hough centre's radial edge profile) | circle inscribed in the box; circles fitted to the mask outlines in `circle_mask_outlines` (none by default) | rim point above the centre (xc, yc - r) | radial: -90 |
| square | Canny -> HoughLinesP -> intersections of pairs crossing at 90 +- 5 deg -> minAreaRect | minAreaRect of the `square_mask_outlines` (colour); rectangles on the outer straight edges of each dominant line direction; the rectangle of that direction inscribed in the box; the best three also with each side snapped to the outermost parallel edge (line fits) | midpoint of an edge (CONTRACTS rule) | the edge normal |
| polygon | Gaussian -> Otsu -> opening -> largest contour -> minAreaRect | contour of the closed Canny outline; of the colour mask | the rectangle's centre | the rectangle's shorter side |
| ellipse | Canny -> closing -> largest contour -> fitEllipseDirect | ellipses fitted to the `ellipse_max_chains` longest edge chains and to the `ellipse_mask_outlines` (colour); concentric copies through outer edge peaks; the ellipse inscribed in the box | an axis end (CONTRACTS rule) | radial (centre -> point) |
| irregular | Canny -> convex hull of the edge chains (`irregular_hull_source` "chains"; "hough": the paper's short HoughLinesP segments' end points) | hull of the long parallel edges (sticks); hull of the Otsu / colour mask / closed Canny outline; smaller hulls preferred (`irregular_area_weight`); when none fits (`irregular_stick_score`), a band along a box diagonal | area centroid of the hull; when the hull scores below `irregular_centroid_below` (or is a band) and the centroid network (`irregular_centroid_model`, `edgegrasp.grasp.centroid_net`) puts the centroid more than `irregular_centroid_agree` of the box diagonal away, the network's point | the hull's minor principal axis |

CONTRACTS rule for several equally valid points: the smallest v; ties
within 1 px go to the smaller u.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from edgegrasp.grasp import centroid_net
from edgegrasp.grasp import cvcompat as cvc
from edgegrasp.grasp import kernels
from edgegrasp.grasp.params import GraspParams


class cached_property:  # noqa: N801 - functools.cached_property without its lock (3.11 takes one per access)
    """Compute on first access, then store in the instance (a non-data descriptor: the stored value wins)."""

    def __init__(self, func):
        self.func = func
        self.name = func.__name__
        self.__doc__ = func.__doc__

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, obj, objtype=None):
        if obj is None:
            return self
        value = obj.__dict__[self.name] = self.func(obj)
        return value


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
    note: set when a non-paper candidate or a fallback won.
    outline: the dish outline (centre grasps), the region whose top gives the depth.
    score: how well the fitted outline fits the crop (`Crop.score`: edge support minus box misfit; for
    irregular dishes without the area term that ranks their hulls, and -inf for a band, which is no
    outline); `extract` reports it, clipped to 0..1, as `Grasp.quality`.
    """

    point: np.ndarray
    yaw_deg: float
    center: np.ndarray
    extent_closing: float
    extent_across: float
    rim: bool
    note: str | None = None
    outline: np.ndarray | None = None
    score: float = float("nan")


_KERNELS: dict = {}


def _ellipse_kernel(k: int) -> np.ndarray:
    key = ("e", k)
    if key not in _KERNELS:
        _KERNELS[key] = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    return _KERNELS[key]


def _gauss_kernel(k: int, sigma: float) -> np.ndarray:
    """The 1-D Gaussian of side k (0: OpenCV's side for 8-bit images, round(6 sigma + 1) made odd)."""
    key = ("g", k, float(sigma))
    if key not in _KERNELS:
        _KERNELS[key] = cv2.getGaussianKernel(k if k > 0 else int(round(sigma * 6 + 1)) | 1, sigma)
    return _KERNELS[key]


def _disc_kernel(radius: float) -> np.ndarray:
    """Pixels within `radius` of the centre (1.5 -> the 3 x 3 square)."""
    key = ("d", float(radius))
    if key not in _KERNELS:
        r = int(np.floor(radius))
        y, x = np.mgrid[-r : r + 1, -r : r + 1]
        _KERNELS[key] = (x * x + y * y <= radius * radius + 1e-9).astype(np.uint8)
    return _KERNELS[key]


def _disc_is_square3(radius: float) -> bool:
    """Whether `_disc_kernel(radius)` is the whole 3 x 3 square (what kernels.canny_pair dilates by)."""
    key = ("d3", radius)
    if key not in _KERNELS:
        k = _disc_kernel(radius)
        _KERNELS[key] = k.shape == (3, 3) and bool(k.all())
    return _KERNELS[key]


_COS_OF_DEG: dict[float, float] = {}  # Crop._cos_support's cosines, by angle


@dataclass
class Crop:
    """A grayscale crop around one detection box, with cached edge maps.

    box: the dish's extent x1, y1, x2, y2 in crop pixels (CONTRACTS centre
    coordinates). pp: the camera's principal point in crop pixels.
    """

    gray: np.ndarray | None  # uint8 HxW (None: the gray of `color`, computed when needed)
    box: np.ndarray
    params: GraspParams = field(default_factory=GraspParams)
    pp: np.ndarray | None = None
    color: np.ndarray | None = None  # uint8 HxWx3, same pixels as gray (for colour edges)
    # An irregular fit that scores below this gets its point from the caller (`extract_grasp`: the box
    # refiner's centroid), so `fit_irregular` does not run the centroid network for it.
    caller_point_below: float = -math.inf

    def __post_init__(self) -> None:
        self.box = np.ascontiguousarray(self.box, np.float64)  # the kernels take float64 boxes
        # The same four numbers as Python floats, for scalar arithmetic (on numpy scalars it costs
        # several times as much, and the crop's helpers do a lot of it).
        self.box_floats: tuple[float, float, float, float] = tuple(self.box.tolist())
        if self.gray is None:
            if self.color is None:
                raise ValueError("a crop needs gray or colour pixels")
            self.__dict__.pop("gray", None)
        self.hw = (self.gray if self.color is None else self.color).shape[:2]

    def __getattr__(self, name: str):
        if name == "gray":  # gray levels of the colour crop, on first use
            g = cv2.cvtColor(self.__dict__["color"], cv2.COLOR_BGR2GRAY)
            self.__dict__["gray"] = g
            return g
        raise AttributeError(name)

    @cached_property
    def side(self) -> float:
        x0, y0, x1, y1 = self.box_floats
        return float(max(1.0, min(x1 - x0, y1 - y0)))

    @cached_property
    def box_center(self) -> np.ndarray:
        x0, y0, x1, y1 = self.box_floats
        c = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
        c.flags.writeable = False
        return c

    def _blur(self, img: np.ndarray) -> np.ndarray:
        return self._blur_sigma(img, self.params.blur_sigma)

    def _blur_sigma(self, img: np.ndarray, s: float) -> np.ndarray:
        """Gaussian blur of sigma s; the kernel is `blur_ksize` wide at the default sigma (scaled with s).

        cv2.sepFilter2D with the Gaussian kernel, not cv2.GaussianBlur: on 8-bit crops GaussianBlur
        takes its bit-exact fixed-point path, 2.5-3x slower here; the two differ by at most one grey
        level (on ~2 % of the pixels of a work crop)."""
        if s <= 0:
            return img
        k = self.params.blur_ksize
        if k > 0 and s != self.params.blur_sigma:
            k = 2 * int(round(k * s / self.params.blur_sigma / 2 - 0.5)) + 1 if self.params.blur_sigma > 0 else 0
        g = _gauss_kernel(k, s)
        return cv2.sepFilter2D(img, -1, g, g)

    @cached_property
    def blurred(self) -> np.ndarray:
        if self.color is not None:  # blur and gray conversion commute: reuse the blurred colour crop
            return cv2.cvtColor(self.blurred_color, cv2.COLOR_BGR2GRAY)
        return self._blur(self.gray)

    @cached_property
    def blurred_color(self) -> np.ndarray | None:
        return None if self.color is None else self._blur(self.color)

    @property
    def edge_source(self) -> np.ndarray:
        """What Canny runs on: the blurred colour crop, or the blurred gray."""
        return self.blurred_color if (self.params.color_edges and self.color is not None) else self.blurred

    @cached_property
    def box_mask(self) -> np.ndarray:
        """255 inside the box (grown by 1 px), 0 outside."""
        m = np.zeros(self.hw, np.uint8)
        b = self.box_floats
        x0, y0 = max(0, math.floor(b[0] - 1)), max(0, math.floor(b[1] - 1))
        x1, y1 = math.ceil(b[2] + 1) + 1, math.ceil(b[3] + 1) + 1
        m[y0:y1, x0:x1] = 255
        return m

    @cached_property
    def otsu_split(self) -> tuple[float, float]:
        """Otsu's threshold of the blurred gray levels and the contrast of its two classes."""
        return kernels.otsu_contrast(self.blurred)

    @cached_property
    def otsu(self) -> tuple[float, np.ndarray]:
        """Otsu threshold and the foreground mask (255 = dish) inside the box.

        Polarity: the class that covers less of the crop's margin outside the
        box is the dish. The mask is cut to the box (the dish lies inside it).
        """
        t = self.otsu_split[0]  # OpenCV's Otsu threshold (kernels.otsu_contrast), not computed again
        bm = self.box_mask
        ok, m = kernels.otsu_mask(self.blurred, t, bm)  # threshold, polarity from the margin, cut to the box
        if not ok:  # the box covers the whole crop: the polarity from the crop's outermost pixels
            m = cv2.threshold(self.blurred, t, 255, cv2.THRESH_BINARY)[1]
            ring = np.concatenate([m[0], m[-1], m[:, 0], m[:, -1]])
            if ring.size and np.mean(ring > 0) > 0.5:
                m = cv2.bitwise_not(m)
            m = cv2.bitwise_and(m, bm)
        p = self.params.polygon_open_px
        if p > 1:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _ellipse_kernel(p))
        return float(t), m

    @cached_property
    def color_mask(self) -> np.ndarray:
        """255 where a pixel's colour is much more common inside the box than in the margin around it.

        Colour histograms (8 levels per channel of the blurred crop) of the box and of the crop margin
        outside it; a colour is the dish's when its share inside exceeds `color_ratio` times its share
        outside. Robust to textured tables (their colours fill the margin too); blind to dish colours
        that the table shares.
        """
        bm = self.box_mask
        n_in = cv2.countNonZero(bm)
        n_out = bm.size - n_in
        if n_in == 0 or n_out < 8:
            return np.zeros(self.hw, np.uint8)
        if self.color is not None:  # 8 levels per channel: 512 colours
            m = kernels.colour_mask(self.blurred_color, bm, float(self.params.color_ratio))
        else:
            imgs, ch, bins, rng = [self.blurred], [0], [8], [0, 256]
            h_all = cv2.calcHist(imgs, ch, None, bins, rng)
            h_in = cv2.calcHist(imgs, ch, bm, bins, rng)
            fg = ((h_in / n_in) > self.params.color_ratio * ((h_all - h_in) / n_out) + 0.002).astype(np.float32) * 255
            m = cv2.bitwise_and(cv2.calcBackProject(imgs, ch, fg, rng, 1), bm)
        p = self.params.polygon_open_px
        if p > 1:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _ellipse_kernel(p))
        return m

    @cached_property
    def canny_thresholds(self) -> tuple[float, float]:
        p = self.params
        if not p.canny_auto:
            return p.canny_low, p.canny_high
        # The two Otsu classes' contrast sets the scale of the dish's outline gradient.
        contrast = self.otsu_split[1]
        # A step of height C gives a Sobel-3 gradient of about 4 C: keep edges above a fraction of it.
        high = float(min(max(p.canny_auto_high * 4.0 * contrast, p.canny_min_high), p.canny_max_high))  # np.clip: 4 us
        return high * p.canny_low_ratio, high

    @cached_property
    def sobel(self) -> tuple[np.ndarray, np.ndarray]:
        """Sobel-3 gradients (int16 dx, dy) of the edge source; on colour, at each pixel the strongest
        channel's (largest magnitude), as OpenCV's Canny takes them on a colour image: a red bowl on
        brown wood has colour contrast that its gray levels lack. Computed once, shared by both Canny
        maps and the support's orientation check."""
        src = self.edge_source
        if src.ndim == 2:
            return cv2.Sobel(src, cv2.CV_16S, 1, 0, ksize=3), cv2.Sobel(src, cv2.CV_16S, 0, 1, ksize=3)
        # One Sobel per direction on all three channels; the kernel reads them interleaved (a split
        # and six one-plane Sobels cost 1.4x as much on a work crop).
        return kernels.strongest_channel(cv2.Sobel(src, cv2.CV_16S, 1, 0, ksize=3), cv2.Sobel(src, cv2.CV_16S, 0, 1, ksize=3))

    @cached_property
    def _canny_pair(self) -> "tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None":
        """Every fitter scores on the support map as well as the edges: both Canny maps, the edge
        points and the support map's 3 x 3 dilation from one kernel call (kernels.canny_pair); None
        when the two maps are one (`support_canny_scale` 1)."""
        k = self.params.support_canny_scale
        if k == 1.0:
            return None
        lo, hi = self.canny_thresholds
        return kernels.canny_pair(*self.sobel, lo, hi, lo * k, hi * k)

    @cached_property
    def edges(self) -> np.ndarray:
        """Canny (L2 gradient) at `canny_thresholds` on the `sobel` gradients."""
        if self._canny_pair is not None:
            return self._canny_pair[0]
        lo, hi = self.canny_thresholds
        return cv2.Canny(*self.sobel, lo, hi, L2gradient=True)

    @cached_property
    def edge_points(self) -> np.ndarray:
        """(N, 2) float64 x, y of the `edges` pixels, row by row."""
        if self._canny_pair is not None:
            return self._canny_pair[2]
        return kernels.nonzero_points(self.edges)

    @cached_property
    def edge_points_in_box(self) -> np.ndarray:
        """`edge_points` inside the box grown by 2 px."""
        return kernels.points_in_box(self.edge_points, self.box, 2.0)

    @cached_property
    def support_edge_points(self) -> np.ndarray:
        """(N, 2) float pixel coordinates of `support_edges` over the whole crop."""
        return kernels.nonzero_points(self.support_edges)

    @cached_property
    def support_edges(self) -> np.ndarray:
        """Canny at `support_canny_scale` times the thresholds: the edge map candidates are scored on
        (weak outline edges count; texture edges that do not run along an outline do not, see support)."""
        return self.edges if self._canny_pair is None else self._canny_pair[1]

    @cached_property
    def wall_allow(self) -> np.ndarray:
        """Allowed gap (px) between a rim outline and each box side (left, top, right, bottom)."""
        allow = np.zeros(4)
        if self.pp is None:
            return allow
        k = self.params.wall_allow_frac
        x0, y0, x1, y1 = self.box_floats
        dx, dy = (x0 + x1) / 2.0 - float(self.pp[0]), (y0 + y1) / 2.0 - float(self.pp[1])  # box_center - pp
        # A deep dish's wall shows on the side facing the principal point.
        if dx > 0:
            allow[0] = k * dx
        else:
            allow[2] = -k * dx
        if dy > 0:
            allow[1] = k * dy
        else:
            allow[3] = -k * dy
        return allow

    # ---------------------------------------------------------- scoring

    @cached_property
    def _support_near(self) -> np.ndarray:
        """Non-zero within `support_px` of a support edge (a dilation by the disc of that radius)."""
        r = self.params.support_px
        if self._canny_pair is not None and _disc_is_square3(r):  # the kernel's dilation
            return self._canny_pair[3]
        return cv2.dilate(self.support_edges, _disc_kernel(r))

    @cached_property
    def _cos_support(self) -> float:
        a = self.params.support_angle_deg
        c = _COS_OF_DEG.get(a)
        if c is None:  # once per setting, not per crop
            c = _COS_OF_DEG[a] = float(np.cos(np.radians(a)))
        return c

    @cached_property
    def misfit_weight(self) -> float:
        """What one px of box misfit costs in a score (box_weight / side)."""
        return self.params.box_weight / self.side

    @staticmethod
    def _outline_arrays(pts: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, K, 2) float64 points and (1 or M, K, 2) normals, as the kernels take them."""
        n = pts.shape[-2]
        xy = np.ascontiguousarray(pts, np.float64).reshape(-1, n, 2)
        nrm = np.ascontiguousarray(normals, np.float64).reshape(-1, n, 2)  # (1, K, 2): shared by all outlines
        if nrm.shape[0] not in (1, xy.shape[0]):
            raise ValueError(f"normals of shape {np.shape(normals)} do not match points of shape {pts.shape}")
        return xy, nrm

    @staticmethod
    def _extent_arrays(lo, hi, overhang_ok) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, 2) lo, hi and (1 or M,) overhang, float64, as the kernels take them."""
        return (np.ascontiguousarray(lo, np.float64).reshape(-1, 2), np.ascontiguousarray(hi, np.float64).reshape(-1, 2),
                np.ascontiguousarray(overhang_ok, np.float64).reshape(-1))

    def support(self, pts: np.ndarray, normals: np.ndarray) -> "float | np.ndarray":
        """Share of outline sample points within `support_px` of an edge pixel where the image
        gradient (`sobel`) runs along the outline's normal (within `support_angle_deg`), so texture
        edges that merely cross the outline do not support it.

        pts: (K, 2) -> float, or (M, K, 2) -> (M,) for M outlines at once. normals: the outline's
        unit normals at the points (broadcastable to pts). Points are looked up at their nearest
        pixel; off the crop counts as no support.
        """
        if pts.shape[-2] == 0:
            return 0.0
        out = kernels.outline_support(self._support_near, *self.sobel, *self._outline_arrays(pts, normals), self._cos_support)
        return out if pts.ndim == 3 else float(out[0])

    def misfit(self, lo: np.ndarray, hi: np.ndarray, overhang_ok: "float | np.ndarray" = 0.0) -> "float | np.ndarray":
        """Box misfit (px) of a candidate extent lo = (xmin, ymin), hi = (xmax, ymax) ((2,) or (M, 2)):
        overhanging a box side by more than `overhang_ok` (scalar or per candidate), or falling short of
        it by more than `wall_allow`."""
        out = kernels.box_misfit(*self._extent_arrays(lo, hi, overhang_ok), self.box, self.wall_allow)
        return out if np.ndim(lo) == 2 else float(out[0])

    def score(self, pts: np.ndarray, lo, hi, overhang_ok: "float | np.ndarray" = 0.0, *, normals) -> "float | np.ndarray":
        """support - misfit_weight * misfit, for (K, 2) points or (M, K, 2) batches (one kernel call:
        `support` and `misfit` in one). The definition of a candidate's score: the fitters call the
        kernels that build and score a kind of outline in one go (`kernels.circle_scores`,
        `rect_scores`, `ellipse_scores`, `contour_scores`), and tests hold those to this."""
        if pts.shape[-2] == 0:
            return self.support(pts, normals) - self.misfit_weight * self.misfit(lo, hi, overhang_ok)
        out = kernels.outline_scores(self._support_near, *self.sobel, *self._outline_arrays(pts, normals), self._cos_support,
                                     *self._extent_arrays(lo, hi, overhang_ok), self.box, self.wall_allow, self.misfit_weight)
        return out if pts.ndim == 3 else float(out[0])


# ---------------------------------------------------------------- helpers


def choose_candidate(points: np.ndarray, tie_px: float = 1.0) -> int:
    """CONTRACTS rule: the candidate with the smallest v; ties within `tie_px` go to the smaller u."""
    pts = np.asarray(points, np.float64).reshape(-1, 2).tolist()
    vmin = min(q[1] for q in pts)
    return min((i for i, q in enumerate(pts) if q[1] <= vmin + tie_px), key=lambda i: pts[i][0])


def pick_best(scores, notes, margin: float) -> int:
    """Index of the best candidate; the paper's candidates (note None) win within `margin` of it."""
    sc = np.asarray(scores, np.float64).tolist()
    k = max(range(len(sc)), key=sc.__getitem__)
    paper = [i for i, n in enumerate(notes) if n is None]
    if paper:
        j = max(paper, key=sc.__getitem__)
        if sc[j] >= sc[k] - margin:
            return j
    return k


def direction_deg(vec: np.ndarray) -> float:
    """Direction of a 2-D vector (from +u towards +v), folded to [-90, 90)."""
    return cvc.fold_deg(math.degrees(math.atan2(vec[1], vec[0])))


fit_circle_lsq = kernels.kasa_circle


def _contours(binary: np.ndarray, min_area: float, simple: bool = False) -> list[np.ndarray]:
    """External contours of at least min_area. simple: only the vertices (cv2.CHAIN_APPROX_SIMPLE: the
    same polygon, for outlines that are sampled, hulled or boxed, not fitted point by point)."""
    if simple:
        return [c for c in cvc.find_contours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE) if len(c) >= 3 and cv2.contourArea(c) >= min_area]
    return [c for c in cvc.find_contours(binary) if len(c) >= 5 and cv2.contourArea(c) >= min_area]


def _largest(contours: list[np.ndarray]) -> np.ndarray | None:
    return max(contours, key=cv2.contourArea) if contours else None


def _box_area(crop: Crop) -> float:
    x0, y0, x1, y1 = crop.box_floats
    return float((x1 - x0) * (y1 - y0))


def otsu_contour(crop: Crop, simple: bool = False) -> np.ndarray | None:
    """Largest external contour of the crop's Otsu foreground, (K, 2) float, or None."""
    c = _largest(_contours(crop.otsu[1], crop.params.min_fill_frac * _box_area(crop), simple))
    return None if c is None else c.reshape(-1, 2).astype(np.float64)


def color_contour(crop: Crop, simple: bool = False) -> np.ndarray | None:
    """Largest external contour of the crop's colour mask, (K, 2) float, or None."""
    c = _largest(_contours(crop.color_mask, crop.params.min_fill_frac * _box_area(crop), simple))
    return None if c is None else c.reshape(-1, 2).astype(np.float64)


def mask_contours(crop: Crop, which: "tuple[str, ...]" = ("Otsu", "colour"), simple: bool = False) -> list[tuple[np.ndarray, str]]:
    """The alternative outlines from masks: Otsu and / or colour (`which`)."""
    out = []
    for fn, name in ((otsu_contour, "Otsu"), (color_contour, "colour")):
        if name in which:
            c = fn(crop, simple)
            if c is not None:
                out.append((c, name))
    return out


def closed_edge_contour(crop: Crop, simple: bool = False) -> np.ndarray | None:
    """Largest external contour of the Canny map after a closing (the paper's ellipse path), or None."""
    k = crop.params.ellipse_close_px
    edges = crop.edges
    if k > 1:
        edges = cv2.morphologyEx(edges, cv2.MORPH_CLOSE, _ellipse_kernel(k))
    edges = cv2.bitwise_and(edges, crop.box_mask)
    c = _largest(_contours(edges, crop.params.min_fill_frac * _box_area(crop), simple))
    return None if c is None else c.reshape(-1, 2).astype(np.float64)


def _extents(points: np.ndarray, yaw_deg: float) -> tuple[float, float]:
    t = np.radians(yaw_deg)
    d = np.array([np.cos(t), np.sin(t)])
    n = np.array([-d[1], d[0]])
    a, b = points @ d, points @ n
    return float(a.max() - a.min()), float(b.max() - b.min())


_FRAC: dict = {}
def _frac(n: int) -> np.ndarray:
    if n not in _FRAC:
        _FRAC[n] = np.arange(n) / n
    return _FRAC[n]


def _contour_fits(crop: Crop, polys: list[np.ndarray], n: int = 96) -> tuple[np.ndarray, np.ndarray]:
    """Scores of closed outlines (each (K, 2); the box misfit uses their vertices' extent) and their
    areas in box areas."""
    if not polys:
        return np.zeros(0), np.zeros(0)
    flat = [p.reshape(-1, 2) for p in polys]  # (K, 2) or (K, 1, 2) each
    P = np.ascontiguousarray(flat[0] if len(flat) == 1 else np.concatenate(flat), np.float64)
    bounds, at = [], 0  # each polygon's start and end in P
    for f in flat:
        bounds.append((at, at + len(f)))
        at += len(f)
    se = np.array(bounds, np.int64).T
    fit, area = kernels.contour_scores(P, se[0], se[1], _frac(n), 2, crop._support_near, *crop.sobel, crop._cos_support,
                                       crop.box, crop.wall_allow, crop.misfit_weight)
    return fit, area / _box_area(crop)


def _contour_scores(crop: Crop, polys: list[np.ndarray], n: int = 96, area_weight: float = 0.0) -> np.ndarray:
    """`_contour_fits`' scores, with `area_weight` minus that times the outline's area in box areas."""
    fit, area = _contour_fits(crop, polys, n)
    return fit - area_weight * area if area_weight else fit


# ---------------------------------------------------------------- circle


_UNIT72 = np.stack([np.cos(np.linspace(0, 2 * np.pi, 72, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 72, endpoint=False))], 1)


def _circle_scores(crop: Crop, circles: np.ndarray) -> np.ndarray:
    """Scores of (M, 3) circles xc, yc, r: `Crop.score` of their 72 outline points, in one kernel."""
    c = np.ascontiguousarray(circles, np.float64).reshape(-1, 3)
    return kernels.circle_scores(c, _UNIT72, crop._support_near, *crop.sobel, crop._cos_support, crop.box,
                                 crop.wall_allow, crop.misfit_weight)


def _circle_score(crop: Crop, c: tuple[float, float, float]) -> float:
    return float(_circle_scores(crop, np.array([c]))[0])


def _refine_circle(crop: Crop, circ: tuple[float, float, float]) -> tuple[float, float, float]:
    p = crop.params
    xc, yc, r = kernels.circle_refine(crop.edge_points_in_box, *map(float, circ), float(p.circle_refine_band_px), int(p.circle_refine_iters))
    return float(xc), float(yc), float(r)


def _hough_circles(crop: Crop, rmin: float, rmax: float) -> np.ndarray:
    """The paper's circles: Canny -> Gaussian -> HoughCircles, strongest first, (N, 3) xc, yc, r in crop
    pixels. On crops larger than `circle_hough_px` the blurred edge map is downscaled to it first
    (HoughCircles' cost grows with the edge count and the radius range; the candidates are refined
    on the full-size edges afterwards)."""
    p = crop.params
    edges = crop.edges
    h, w = edges.shape
    k = 1.0
    if p.circle_hough_px > 0 and max(h, w) > p.circle_hough_px:
        k = p.circle_hough_px / max(h, w)
        edges = kernels.resize_area(edges, (max(1, round(w * k)), max(1, round(h * k))))
        kx, ky = edges.shape[1] / w, edges.shape[0] / h
    sigma = max(p.blur_sigma * k, 0.6)
    eb = crop._blur_sigma(edges, sigma)  # the paper's Gaussian after Canny
    side = crop.side * k
    c = cvc.hough_circles(
        eb, cv2.HOUGH_GRADIENT, p.circle_dp, max(2.0, 0.1 * side), p.circle_param1, p.circle_param2,
        math.floor(rmin * k), math.ceil(rmax * k),
    )[: p.circle_max_candidates].astype(np.float64)  # fmt: skip
    if k != 1.0:  # back to crop pixels, by pixel centres
        c[:, :2] = (c[:, :2] + 0.5) / np.array([kx, ky]) - 0.5
        c[:, 2] /= k
    return c


def fit_circle(crop: Crop) -> ShapeFit:
    p = crop.params
    b = crop.box
    x0, y0, x1, y1 = crop.box_floats
    bw, bh = x1 - x0, y1 - y0
    side, big = crop.side, max(bw, bh)
    rmin, rmax = p.circle_r_min_frac * side, p.circle_r_max_frac * big
    circles = _hough_circles(crop, rmin, rmax)
    # The Hough circles in the box, the concentric radii of the best-scoring centres' radial edge
    # profiles (a rim around a well), and the circle inscribed in the box (it costs nothing to build:
    # scored with them), in one kernel call.
    cands, scores, n_paper = kernels.circle_candidates(
        circles, b, float(rmin), float(rmax), int(p.circle_peak_centres), float(p.circle_peak_support), bool(p.use_fallbacks),
        crop.edge_points_in_box, _UNIT72, crop._support_near, *crop.sobel, crop._cos_support, crop.wall_allow, crop.misfit_weight,
    )  # fmt: skip
    notes: list[str | None] = [None] * n_paper
    if p.use_fallbacks:
        notes.append("circle inscribed in the box")
    early = n_paper > 0 and float(scores[:n_paper].max()) >= p.early_accept_score  # the paper's come first
    if p.use_fallbacks and p.circle_mask_outlines and not early:
        extra, names = [], []
        for c, name in mask_contours(crop, p.circle_mask_outlines):
            if (fit := fit_circle_lsq(c)) is not None:
                extra.append(fit)
                names.append(f"circle fitted to the {name} outline")
        if extra:
            extra = np.array(extra, np.float64)
            cands = np.concatenate([cands, extra])
            scores = np.concatenate([scores, _circle_scores(crop, extra)])
            notes += names
    if not len(cands):
        raise NoGrasp("no circle found")
    k = pick_best(scores, notes, p.prefer_paper_margin)
    best, note, s_best = tuple(cands[k]), notes[k], float(scores[k])
    ref = _refine_circle(crop, best)
    if ref != best:
        s_ref = _circle_score(crop, ref)
        if s_ref >= s_best - 0.05:
            best, s_best = ref, s_ref
    xc, yc, r = best
    if s_best < p.min_score or not (rmin * 0.8 <= r <= rmax * 1.1):
        raise NoGrasp("no plausible circle in the box")
    return ShapeFit(
        point=np.array([xc, yc - r]), yaw_deg=-90.0, center=np.array([xc, yc]),
        extent_closing=2 * r, extent_across=2 * r, rim=True, note=note, score=s_best,
    )  # fmt: skip


# ---------------------------------------------------------------- square




def _segment_intersections(lines: np.ndarray, angle_tol_deg: float, reach: float) -> np.ndarray:
    """Intersections of segment pairs that cross at 90 +- tol degrees and lie within `reach` of both."""
    return kernels.segment_intersections(np.ascontiguousarray(lines, np.float64).reshape(-1, 4), float(angle_tol_deg), float(reach))


def _snap_sides(crop: Crop, rect: cvc.Rect) -> cvc.Rect:
    return _snap_sides_many(crop, [rect])[0]


def _snap_sides_many(crop: Crop, rects: list[cvc.Rect]) -> list[cvc.Rect]:
    """Move each side to the outermost straight edge parallel to it (inside the box), refit by line fits
    (least squares, then again without the points more than 1 px off the first fit). All sides of all
    rectangles at once; a rectangle that cannot be snapped is returned as it is."""
    p = crop.params
    pts = crop.edge_points_in_box
    if not rects or len(pts) < 8:
        return list(rects)
    c = np.ascontiguousarray(np.stack([r.corners for r in rects]), np.float64)  # (M, 4, 2)
    corners, moved = kernels.snap_sides(
        pts, c, float(p.square_snap_frac), float(p.square_snap_support), float(p.square_refine_band_px)
    )  # fmt: skip
    out = []
    for k, rect in enumerate(rects):
        if not moved[k]:
            out.append(rect)
            continue
        new = cvc.Rect(center=corners[k].mean(axis=0), corners=corners[k])
        out.append(rect if min(new.side_lengths) < 0.3 * crop.side else new)
    return out


def _square_lines(crop: Crop) -> np.ndarray:
    p = crop.params
    lines = cvc.hough_lines_p(
        crop.edges, p.hough_rho, np.radians(p.hough_theta_deg), p.hough_threshold,
        max(4.0, p.hough_min_line_frac * crop.side), p.hough_max_gap_px,
    )  # fmt: skip
    if len(lines) > 80:  # keep the longest: O(n^2) pairs
        lens = np.hypot(lines[:, 2] - lines[:, 0], lines[:, 3] - lines[:, 1])
        lines = lines[np.argsort(-lens)[:80]]
    return lines


def _hough_rect(crop: Crop, lines: np.ndarray) -> cvc.Rect | None:
    """The paper's square: minAreaRect of the intersections of line pairs crossing at 90 +- tol."""
    p = crop.params
    side = crop.side
    if len(lines) < 2:
        return None
    pts = _segment_intersections(lines, p.square_angle_tol_deg, p.square_corner_reach_frac * side)
    b = crop.box
    tol = 0.1 * side + 2
    inside = (pts[:, 0] >= b[0] - tol) & (pts[:, 0] <= b[2] + tol) & (pts[:, 1] >= b[1] - tol) & (pts[:, 1] <= b[3] + tol)
    pts = pts[inside]
    if len(pts) < 3:
        return None
    r = cvc.min_area_rect(pts)
    return r if min(r.side_lengths) >= 0.3 * side else None


def _dominant_orientations(lines: np.ndarray, k: int = 2) -> list[float]:
    """Up to k dominant line directions modulo 90 deg (length-weighted histogram peaks), degrees."""
    if len(lines) == 0:
        return []
    d = lines[:, 2:] - lines[:, :2]
    L = np.hypot(d[:, 0], d[:, 1])
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 90.0
    hist = np.bincount(np.floor(ang).astype(np.int64) % 90, weights=L * L, minlength=90)
    sm = hist + 0.5 * (np.roll(hist, 1) + np.roll(hist, -1))
    out = []
    for _ in range(k):
        i = int(np.argmax(sm))
        if sm[i] <= 0:
            break
        sel = np.abs(((ang - (i + 0.5) + 45) % 90) - 45) <= 2.0
        if np.any(sel):  # length-weighted mean of the nearby directions (circular mod 90)
            z = np.sum(L[sel] ** 2 * np.exp(1j * np.radians(ang[sel] * 4)))
            out.append(float(np.degrees(np.angle(z)) / 4) % 90.0)
        for j in range(-4, 5):
            sm[(i + j) % 90] = 0
    return out


def _offset_peaks(t: np.ndarray, min_count: float, n_each: int = 2) -> tuple[list[float], list[float]]:
    """Lowest and highest peaks (up to n_each each) of a 1-px histogram of offsets."""
    if t.size == 0:
        return [], []
    lo = np.floor(t.min())
    hist = np.bincount((t - lo).astype(np.int64)).astype(np.float64)
    sm = np.convolve(hist, [1, 1, 1], mode="same")
    need = max(min_count, 0.3 * float(sm.max()))
    sm = sm.tolist()  # the scan below on Python floats: indexing numpy arrays one by one costs several times as much
    n = len(sm)
    peaks = [i for i in range(n) if sm[i] >= need and (i == 0 or sm[i] >= sm[i - 1]) and (i == n - 1 or sm[i] > sm[i + 1])]
    lo = float(lo)
    vals = [lo + i + 0.5 for i in peaks]
    return vals[:n_each], vals[::-1][:n_each]


def _oriented_rects(crop: Crop, theta_deg: float) -> list[cvc.Rect]:
    """Rectangles at orientation theta whose sides lie on the outer straight edges of that orientation."""
    pts = crop.edge_points_in_box
    if len(pts) < 8:
        return []
    gx, gy = crop.sobel
    ix, iy = pts[:, 0].astype(np.intp), pts[:, 1].astype(np.intp)
    gang = np.degrees(np.arctan2(gy[iy, ix], gx[iy, ix]))
    t = np.radians(theta_deg)
    n1 = np.array([np.cos(t), np.sin(t)])
    n2 = np.array([-np.sin(t), np.cos(t)])
    fam = []
    for k, n in enumerate((n1, n2)):
        a = theta_deg + 90.0 * k
        sel = np.abs(((gang - a + 90.0) % 180.0) - 90.0) <= 12.0
        fam.append(_offset_peaks(pts[sel] @ n, max(6.0, 0.15 * crop.side)))
    rects = []
    spans = [[(lo, hi) for lo in f[0] for hi in f[1] if hi - lo >= 0.3 * crop.side] for f in fam]
    for lo1, hi1 in spans[0]:
        for lo2, hi2 in spans[1]:
            rects.append(_rect_from_offsets(lo1, hi1, lo2, hi2, n1, n2))
    if crop.params.square_box_side:
        for k in (0, 1):
            if spans[k] and not spans[1 - k]:  # both sides of one pair, one end of the other: close it at the box
                for lo, hi in spans[k]:
                    for t0 in dict.fromkeys(fam[1 - k][0] + fam[1 - k][1]):
                        for far in _box_reach(crop, (n1, n2)[k], lo, hi, (n1, n2)[1 - k], t0):
                            if abs(far - t0) < SQUARE_BOX_SIDE_ASPECT * (hi - lo):
                                continue  # a near-square: the rectangle inscribed in the box covers it
                            a, b = sorted((t0, far))
                            rects.append(_rect_from_offsets(lo, hi, a, b, n1, n2) if k == 0
                                         else _rect_from_offsets(a, b, lo, hi, n1, n2))
    return rects


#: The box-closed rectangle (GraspParams.square_box_side) is a candidate only when this much longer than wide.
SQUARE_BOX_SIDE_ASPECT = 1.25


def _rect_from_offsets(lo1: float, hi1: float, lo2: float, hi2: float, n1: np.ndarray, n2: np.ndarray) -> cvc.Rect:
    corners = np.array([lo1 * n1 + lo2 * n2, hi1 * n1 + lo2 * n2, hi1 * n1 + hi2 * n2, lo1 * n1 + hi2 * n2])
    return cvc.Rect(center=corners.mean(axis=0), corners=corners)


def _box_reach(crop: Crop, n_pair: np.ndarray, lo: float, hi: float, n_end: np.ndarray, t0: float) -> list[float]:
    """Offsets (along n_end) of the far end of a rectangle between offsets lo and hi along n_pair with one end
    at t0: in each direction, as far as its two far corners stay in the box; those at least 0.3 of the box's
    shorter side from t0."""
    b = crop.box
    out = []
    for sgn in (-1.0, 1.0):
        reach = np.inf
        for a in (lo, hi):
            base = a * n_pair + t0 * n_end
            for axis, (bmin, bmax) in enumerate(((b[0], b[2]), (b[1], b[3]))):
                d = sgn * n_end[axis]
                if d > 1e-9:
                    reach = min(reach, (bmax - base[axis]) / d)
                elif d < -1e-9:
                    reach = min(reach, (bmin - base[axis]) / d)
        if np.isfinite(reach) and reach >= 0.3 * crop.side:
            out.append(t0 + sgn * reach)
    return out


_RECT_T = np.linspace(0.15, 0.85, 20)


def _rect_scores(crop: Crop, rects: list[cvc.Rect]) -> np.ndarray:
    """Scores of rectangles: 20 points along each side (`kernels.rect_scores`)."""
    if not rects:
        return np.zeros(0)
    return kernels.rect_scores(np.stack([r.corners for r in rects]), _RECT_T, crop._support_near, *crop.sobel, crop._cos_support,
                               crop.box, crop.wall_allow, crop.misfit_weight)


def _inscribed_rect(crop: Crop, theta_deg: float) -> cvc.Rect | None:
    """The rectangle at orientation theta, centred in the box, whose corners touch the box sides.

    With W = a|cos| + b|sin|, H = a|sin| + b|cos| (a, b: side lengths); near 45 deg, where that is
    singular, a square (a = b) is assumed.
    """
    b = crop.box
    W, H = b[2] - b[0], b[3] - b[1]
    c, s_ = abs(np.cos(np.radians(theta_deg))), abs(np.sin(np.radians(theta_deg)))
    det = c * c - s_ * s_
    if abs(det) > 0.35:
        a_, b_ = (c * W - s_ * H) / det, (c * H - s_ * W) / det
    else:
        a_ = b_ = (W + H) / (2 * (c + s_))
    if a_ < 0.3 * crop.side or b_ < 0.3 * crop.side:
        return None
    t = np.radians(theta_deg)
    e1, e2 = np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])
    ctr = crop.box_center
    corners = np.array([ctr + sx * a_ / 2 * e1 + sy * b_ / 2 * e2 for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    return cvc.Rect(center=ctr.copy(), corners=corners)


def fit_square(crop: Crop) -> ShapeFit:
    p = crop.params
    cands: list[cvc.Rect] = []
    notes: list[str | None] = []
    snapped: dict[int, tuple[cvc.Rect, float]] = {}
    lines = _square_lines(crop)
    r = _hough_rect(crop, lines)
    scores = np.zeros(0)
    early = False
    if r is not None:
        cands.append(r)
        notes.append(None)
        if p.square_refine:
            sn = _snap_sides(crop, r)
            s2 = _rect_scores(crop, [r, sn])
            scores, snapped[0] = s2[:1], (sn, float(s2[1]))
            early = float(s2.max()) >= p.early_accept_score
        else:
            scores = _rect_scores(crop, cands)
            early = float(scores[0]) >= p.early_accept_score
    if p.use_fallbacks and not early:
        extra: list[cvc.Rect] = []
        for c, name in mask_contours(crop, p.square_mask_outlines, simple=True):
            extra.append(cvc.min_area_rect(c))
            notes.append(f"rectangle of the {name} outline")
        for th in _dominant_orientations(lines):
            for rr in _oriented_rects(crop, th):
                extra.append(rr)
                notes.append("rectangle on the outer straight edges")
            ri = _inscribed_rect(crop, th)
            if ri is not None:
                extra.append(ri)
                notes.append("rectangle inscribed in the box")
        cands += extra
        scores = np.concatenate([scores, _rect_scores(crop, extra)])
    if not cands:
        raise NoGrasp("no square outline found in the box")
    order = list(np.argsort(-scores, kind="stable")[:3])
    if notes[0] is None and 0 not in order:
        order.append(0)  # the paper's candidate is always refined and compared
    if p.square_refine:
        todo = [i for i in order if i not in snapped]
        sns = _snap_sides_many(crop, [cands[i] for i in todo])
        for i, sn, sc in zip(todo, sns, _rect_scores(crop, sns)):
            snapped[i] = (sn, float(sc))
    tried: list[tuple[cvc.Rect, float, str | None]] = []
    for i in order:
        tried.append((cands[i], float(scores[i]), notes[i]))
        if p.square_refine:
            tried.append((*snapped[i], notes[i]))
    k = pick_best([t[1] for t in tried], [t[2] for t in tried], p.prefer_paper_margin)
    best, best_s, note = tried[k]
    if best_s < p.min_score:
        raise NoGrasp("no square outline found in the box")
    rect = best
    mids = rect.edge_midpoints()
    k = choose_candidate(mids)
    yaw = direction_deg(mids[k] - rect.center)
    l0, l1 = rect.side_lengths
    # Edge k has length l_{k%2}; the closing axis is its normal, across which the dish spans the other side.
    ext_closing, ext_across = (l1, l0) if k % 2 == 0 else (l0, l1)
    return ShapeFit(mids[k], yaw, rect.center, ext_closing, ext_across, rim=True, note=note, score=float(best_s))


# ---------------------------------------------------------------- polygon


def fit_polygon(crop: Crop) -> ShapeFit:
    p = crop.params
    cands: list[np.ndarray] = []
    notes: list[str | None] = []
    c = otsu_contour(crop, simple=True)
    scores = np.zeros(0)
    if c is not None:
        cands.append(c)
        notes.append(None)
        scores = _contour_scores(crop, cands)
    if p.use_fallbacks and not (c is not None and scores[0] >= p.early_accept_score):
        extra = []
        for cc, name in ((closed_edge_contour(crop, True), "closed Canny outline"), (color_contour(crop, True), "colour outline")):
            if cc is not None:
                extra.append(cc)
                notes.append(name)
        cands += extra
        scores = np.concatenate([scores, _contour_scores(crop, extra)])
    if not cands:
        raise NoGrasp("no dish outline found in the box")
    k = pick_best(scores, notes, p.prefer_paper_margin)
    if scores[k] < p.min_score:
        raise NoGrasp("polygon outline does not match the box")
    c, note = cands[k], notes[k]
    rect = cvc.min_area_rect(c)
    yaw = rect.short_side_direction_deg()
    l0, l1 = rect.side_lengths
    return ShapeFit(
        rect.center.copy(), yaw, rect.center.copy(), min(l0, l1), max(l0, l1), rim=False, note=note, outline=c,
        score=float(scores[k]),
    )  # fmt: skip


# ---------------------------------------------------------------- ellipse


def _ellipse_band(pts: np.ndarray, e: cvc.Ellipse, band: float) -> np.ndarray:
    """The points within `band` px (along the ray from the centre) of the ellipse."""
    return kernels.ellipse_band(pts, float(e.center[0]), float(e.center[1]), float(e.a), float(e.b), float(e.major_deg), float(band))


_COS72, _SIN72 = np.ascontiguousarray(_UNIT72[:, 0]), np.ascontiguousarray(_UNIT72[:, 1])


def _ellipse_scores(crop: Crop, es: list[cvc.Ellipse]) -> np.ndarray:
    """Scores of ellipses (72 outline points each; misfit of their exact extent)."""
    if not es:
        return np.zeros(0)
    E = np.array([(e.center[0], e.center[1], e.a, e.b, e.major_deg) for e in es], np.float64)
    return kernels.ellipse_scores(E, _COS72, _SIN72, crop._support_near, *crop.sobel, crop._cos_support,
                                  float(crop.params.ellipse_overhang_frac * crop.side), crop.box, crop.wall_allow, crop.misfit_weight)


def _ellipse_ok(crop: Crop, e: cvc.Ellipse) -> bool:
    b = crop.box_floats
    big = max(b[2] - b[0], b[3] - b[1])
    cx, cy = e.center.tolist()
    return math.isfinite(e.a) and math.isfinite(e.b) and math.isfinite(cx) and math.isfinite(cy) and 0.1 * crop.side < e.b <= e.a < 0.75 * big


def _ellipse_score(crop: Crop, e: cvc.Ellipse) -> float:
    return float(_ellipse_scores(crop, [e])[0])


def _ellipse_scaled(crop: Crop, e: cvc.Ellipse) -> list[cvc.Ellipse]:
    """Scaled copies of e (same centre, axes ratio, orientation) through concentric edge peaks.

    The peaks are looked for among the weak edges (`support_edges`) of the whole crop: the rim
    outside a well is often the faint outline, and a detector's box may end inside it."""
    pts = crop.support_edge_points
    if len(pts) == 0:
        return []
    step = 1.0 / e.a  # about 1 px at the major axis
    kmin, kmax = 0.7, 1.4
    nbins = int((kmax - kmin) / step) + 1
    hist = kernels.ellipse_scale_hist(pts, float(e.center[0]), float(e.center[1]), float(e.a), float(e.b), float(e.major_deg), kmin, kmax, step, nbins)
    # peaks of the histogram that cover enough of the circumference at their scale (pi (a + b), about)
    ks = kernels.scale_peaks(hist, kmin, step, float(np.pi * (e.a + e.b)), float(crop.params.circle_peak_support))
    return [cvc.Ellipse(center=e.center.copy(), a=e.a * k, b=e.b * k, major_deg=e.major_deg) for k in ks.tolist()]


def _inscribed_ellipse(crop: Crop, major_deg: float) -> cvc.Ellipse | None:
    """The ellipse with the given orientation, centred in the box and tangent to its four sides."""
    b = crop.box_floats
    hw, hh = (b[2] - b[0]) / 2.0, (b[3] - b[1]) / 2.0
    c2, s2 = np.cos(np.radians(major_deg)) ** 2, np.sin(np.radians(major_deg)) ** 2
    det = c2 - s2
    if abs(det) < 0.2:
        return None
    a2, b2 = (c2 * hw * hw - s2 * hh * hh) / det, (c2 * hh * hh - s2 * hw * hw) / det
    if a2 <= 0 or b2 <= 0:
        return None
    a_, b_ = np.sqrt(a2), np.sqrt(b2)
    if b_ > a_:
        a_, b_, major_deg = b_, a_, major_deg + 90.0
    return cvc.Ellipse(center=crop.box_center.copy(), a=float(a_), b=float(b_), major_deg=cvc.fold_deg(major_deg))


def _edge_chains(crop: Crop, min_len: int, keep: int) -> list[np.ndarray]:
    """The `keep` longest chains of Canny edges in the box that are at least `min_len` long, longest first,
    as (K, 2) float32 points (what cvcompat.fit_ellipse takes; pixel coordinates, so exact)."""
    chains = cvc.find_contours(cv2.bitwise_and(crop.edges, crop.box_mask), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    # A 1-px chain's contour runs along both sides: halve the point count for its length.
    long = sorted((c for c in chains if len(c) >= 2 * min_len), key=len, reverse=True)[:keep]
    return [c.reshape(-1, 2).astype(np.float32) for c in long]


def fit_ellipse(crop: Crop) -> ShapeFit:
    p = crop.params
    cands: list[tuple[cvc.Ellipse, str | None]] = []
    c = closed_edge_contour(crop)
    early = False
    s_paper = None
    if c is not None:
        e_paper = cvc.fit_ellipse(c)
        cands.append((e_paper, None))
        if _ellipse_ok(crop, e_paper):
            s_paper = _ellipse_score(crop, e_paper)
            early = s_paper >= p.early_accept_score
    if p.use_fallbacks and not early:
        x0, y0, x1, y1 = crop.box_floats
        per = math.pi * (x1 - x0 + y1 - y0) / 2
        chains = _edge_chains(crop, int(0.2 * per), p.ellipse_max_chains)
        for ch in chains:
            cands.append((cvc.fit_ellipse(ch), "ellipse fitted to an edge chain"))
        for oc, name in mask_contours(crop, p.ellipse_mask_outlines):
            cands.append((cvc.fit_ellipse(oc), f"ellipse fitted to the {name} outline"))
    cands = [(e, n) for e, n in cands if _ellipse_ok(crop, e)]
    if not cands:
        raise NoGrasp("no plausible ellipse in the box")
    if s_paper is not None:  # cands[0] is the paper's ellipse, already scored
        scores = [s_paper] + list(_ellipse_scores(crop, [e for e, _ in cands[1:]]))
    else:
        scores = list(_ellipse_scores(crop, [e for e, _ in cands]))
    if p.use_fallbacks and not early:
        # Concentric copies of the best candidate at the outer edges (a rim outside a well / sauce),
        # and the ellipse of its orientation inscribed in the box.
        e0 = cands[int(np.argmax(scores))][0]
        extra = [(e, "outer concentric ellipse") for e in _ellipse_scaled(crop, e0)]
        ei = _inscribed_ellipse(crop, e0.major_deg)
        if ei is not None:
            extra.append((ei, "ellipse inscribed in the box"))
        extra = [(e, n) for e, n in extra if _ellipse_ok(crop, e)]
        cands += extra
        scores += list(_ellipse_scores(crop, [e for e, _ in extra]))
    k = pick_best(scores, [n for _, n in cands], p.prefer_paper_margin)
    e, note = cands[k]
    s = scores[k]
    # Refine: refit to the raw Canny pixels near the fit (a closed contour sits ~1 px outside the edge),
    # twice with a narrower band; both refits are built first and scored in one batch.
    steps, cur = [], e
    for band in (p.ellipse_refine_band_px, max(1.5, 0.6 * p.ellipse_refine_band_px)):
        sel = _ellipse_band(crop.edge_points, cur, band)
        if len(sel) < max(20, 0.5 * (cur.a + cur.b)):
            break
        cur = cvc.fit_ellipse(sel)
        if not _ellipse_ok(crop, cur):
            break
        steps.append(cur)
    for e2, s2 in zip(steps, _ellipse_scores(crop, steps).tolist()):
        if s2 < s - 0.05:
            break
        e, s = e2, s2
    if s < p.min_score:
        raise NoGrasp("no plausible ellipse in the box")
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
    return ShapeFit(pt, yaw, e.center.copy(), ext[0], ext[1], rim=True, note=note, score=float(s))


# ---------------------------------------------------------------- irregular


def _hull_centroid_axes(hull: np.ndarray) -> tuple[np.ndarray, float]:
    """Area centroid and minor principal axis direction (deg) of a convex polygon."""
    m = cv2.moments(hull.astype(np.float32).reshape(-1, 1, 2))
    if m["m00"] <= 1e-6:
        raise NoGrasp("degenerate outline")
    cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
    major = 0.5 * np.degrees(np.arctan2(2 * m["mu11"], m["mu20"] - m["mu02"]))
    return np.array([cx, cy]), cvc.fold_deg(major + 90.0)


def _hull(pts: np.ndarray) -> np.ndarray | None:
    """Convex hull of (K, 2) points (int32 pixel points are hulled as they are: no float copy)."""
    if len(pts) < 3:
        return None
    h = cv2.convexHull(pts if pts.dtype == np.int32 else pts.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    return h if len(h) >= 3 else None


def _mask_hull(crop: Crop, mask: np.ndarray) -> np.ndarray | None:
    """Hull of all sizeable components of a mask (several parts, e.g. a pair of chopsticks)."""
    cs = _contours(mask, 0.02 * _box_area(crop), simple=True)
    return _hull(np.concatenate([c.reshape(-1, 2) for c in cs])) if cs else None


def _long_line_hull(crop: Crop, longest: float | None = None) -> np.ndarray | None:
    """Hull of the long straight edges that run along the box's diagonal extent (sticks, handles).

    Segments at least `irregular_long_frac` of the box diagonal, parallel (10 deg) to the longest one.
    Given the length of the longest edge chain (or short Hough segment), the long-edge Hough only runs
    when that is at least `irregular_long_precheck` of the required length (long edges always showed so).
    """
    p = crop.params
    b = crop.box
    diag = float(np.hypot(b[2] - b[0], b[3] - b[1]))
    L = p.irregular_long_frac * diag
    if longest is not None and p.irregular_long_precheck > 0 and longest < p.irregular_long_precheck * L:
        return None
    lines = cvc.hough_lines_p(crop.edges, 1.0, np.radians(p.irregular_long_theta_deg), max(8, int(0.5 * L)), L, max(3.0, 0.05 * diag))
    if len(lines) < 2:
        return None
    d = lines[:, 2:] - lines[:, :2]
    lens = np.hypot(d[:, 0], d[:, 1])
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180.0
    a0 = ang[int(np.argmax(lens))]
    sel = np.abs(((ang - a0 + 90.0) % 180.0) - 90.0) <= 10.0
    if np.count_nonzero(sel) < 2:
        return None
    return _hull(lines[sel].reshape(-1, 2).astype(np.float64))


def _diagonal_bands(crop: Crop) -> list[np.ndarray]:
    """Straight sticks lying along a box diagonal: the box cut to a band about each diagonal, for the
    widths `irregular_stick_widths` (fractions of the diagonal). A band's centroid is the box centre."""
    b = crop.box
    W, H = b[2] - b[0], b[3] - b[1]
    D = math.hypot(W, H)
    c = crop.box_center
    box = np.array([[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]], np.float32)
    out = []
    for d in (np.array([W, H]) / D, np.array([W, -H]) / D):
        n = np.array([-d[1], d[0]])
        for f in crop.params.irregular_stick_widths:
            hw = 0.5 * f * D
            band = np.array([c - D * d - hw * n, c + D * d - hw * n, c + D * d + hw * n, c - D * d + hw * n], np.float32)
            area, poly = cv2.intersectConvexConvex(box, band)
            if poly is not None and area > 0 and len(poly) >= 3:
                out.append(poly.reshape(-1, 2).astype(np.float64))
    return out


def fit_irregular(crop: Crop) -> ShapeFit:
    p = crop.params
    longest = None
    if p.irregular_hull_source == "hough":  # the paper: end points of short HoughLinesP segments
        lines = cvc.hough_lines_p(
            crop.edges, p.hough_rho, np.radians(p.irregular_theta_deg), p.irregular_threshold,
            p.irregular_min_line_px, p.hough_max_gap_px,
        )  # fmt: skip
        pts = lines.reshape(-1, 2).astype(np.float64)
        if len(lines):
            d = lines[:, 2:] - lines[:, :2]
            longest = float(np.sqrt(np.max(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])))
    else:  # the pixels of the Canny edge chains at least irregular_min_line_px long
        chains = [c for c in cvc.find_contours(crop.edges, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE) if len(c) >= 2 * p.irregular_min_line_px]
        pts = np.concatenate(chains).reshape(-1, 2) if chains else np.zeros((0, 2), np.int32)
        longest = max((len(c) for c in chains), default=0) / 2.0  # a 1-px chain's contour runs along both sides
    b = crop.box
    if len(pts):  # end points inside the detection box (plus a little): the crop margin is background
        tol = 1.5
        pts = pts[(pts[:, 0] >= b[0] - tol) & (pts[:, 0] <= b[2] + tol) & (pts[:, 1] >= b[1] - tol) & (pts[:, 1] <= b[3] + tol)]
    cands: list[tuple[np.ndarray, str | None]] = []
    min_area = p.min_fill_frac * 0.25 * _box_area(crop)
    h = _hull(pts)
    if h is not None and cv2.contourArea(h.astype(np.float32)) >= min_area:
        cands.append((h, None))
    if p.use_fallbacks:
        h4 = _long_line_hull(crop, longest)
        if h4 is not None:
            cands.append((h4, "hull of the long parallel edges"))
        for mask, note in ((crop.otsu[1], "hull of the Otsu mask"), (crop.color_mask, "hull of the colour mask")):
            h2 = _mask_hull(crop, mask)
            if h2 is not None and cv2.contourArea(h2.astype(np.float32)) >= min_area:
                cands.append((h2, note))
        c = closed_edge_contour(crop, simple=True)
        if c is not None:
            h3 = _hull(c)
            if h3 is not None:
                cands.append((h3, "hull of the closed Canny outline"))
    if not cands:
        raise NoGrasp("no outline found in the box")
    # Background edges or pixels only ever add area to a hull: among equally supported hulls
    # that fit the box, prefer the smaller.
    fits, areas = _contour_fits(crop, [h for h, _ in cands])
    scores = fits - p.irregular_area_weight * areas if p.irregular_area_weight else fits
    k = pick_best(scores, [n for _, n in cands], p.prefer_paper_margin)
    hull, note = cands[k]
    fit_score = float(scores[k])
    quality = float(fits[k])  # the outline's fit, without the area term that ranked the hulls
    if p.use_fallbacks and float(scores[k]) < p.irregular_stick_score:
        # Nothing fits the box: the best straight band along a box diagonal (centroid: the box centre),
        # when it scores better.
        bands = _diagonal_bands(crop)
        if bands:
            sb = _contour_scores(crop, bands, area_weight=p.irregular_area_weight)
            if float(sb.max()) > float(scores[k]):
                hull, note = bands[int(np.argmax(sb))], "band along the box diagonal (no outline fits)"
                fit_score = quality = -np.inf  # a band is a guess at the extent, never an outline
    center, yaw = _hull_centroid_axes(hull)
    ec, ea = _extents(hull, yaw)
    if p.use_fallbacks and p.irregular_centroid_model:
        net = centroid_net.load(p.irregular_centroid_model)  # a bad model file fails on every dish, not on some
        if fit_score < p.irregular_centroid_below and not quality < crop.caller_point_below:
            # A doubtful outline (or only a band: thin sticks, scale patterns) still gives the yaw and
            # the extents, but its centroid is biased: the network's estimate replaces it unless the two
            # agree (then the outline is right after all, and it is the answer that needs no training).
            pixels = crop.color if crop.color is not None else crop.gray
            est = np.clip(net.point(pixels, b), b[:2], b[2:])  # a centroid lies inside its dish's box
            if math.hypot(*(est - center)) > p.irregular_centroid_agree * math.hypot(b[2] - b[0], b[3] - b[1]):
                center = est
                note = "centroid network" + (f" (yaw from the {note})" if note else "")
    return ShapeFit(center, yaw, center.copy(), ec, ea, rim=False, note=note, outline=hull, score=quality)


def fit_round(crop: Crop) -> ShapeFit:
    """The circle class: `fit_circle`, or for a box too flat for a circle seen from above, when no circle
    fits, `fit_ellipse` (the round rim seen at an angle; `GraspParams.circle_tilted_aspect`)."""
    try:
        return fit_circle(crop)
    except NoGrasp:
        p, b = crop.params, crop.box_floats
        w, h = b[2] - b[0], b[3] - b[1]
        if not (p.use_fallbacks and min(w, h) < p.circle_tilted_aspect * max(w, h)):
            raise
    try:
        fit = fit_ellipse(crop)
    except NoGrasp:
        raise NoGrasp("no plausible circle in the box, nor an ellipse of its rim seen at an angle") from None
    fit.note = "round rim seen at an angle: fitted as an ellipse" + (f" ({fit.note})" if fit.note else "")
    return fit


FITTERS = {
    "circle": fit_round,
    "square": fit_square,
    "polygon": fit_polygon,
    "ellipse": fit_ellipse,
    "irregular": fit_irregular,
}
