"""Inner loops of grasp extraction, compiled with numba when it is installed.

A crop is small (at most `work_px` on a side), so the numpy forms of these
steps spend their time in the fixed cost of each array operation, not in
arithmetic: outline sampling and scoring, radial profiles, rim and side
refits, the colour mask are a few dozen numpy / OpenCV calls each, per
candidate batch. Each step is written twice: a loop form that numba
compiles (`edgegrasp[fast]`; its docstring says what the step computes) and
a numpy form (`*_np`, what runs with numpy and OpenCV only). The public name
is the compiled loop when numba imports, else the numpy form; both give the
same numbers (tests/grasp/test_kernels.py compares them, and both against
independent references). EDGEGRASP_NO_NUMBA=1 forces the numpy forms (for
comparing speed: `scripts/bench_grasp.py --compare-numpy`).

Compiled on first use and cached on disk (`cache=True`: a new process loads
the machine code instead of compiling again); `nogil`, so detections may run
in threads.
"""

from __future__ import annotations

import math
import os

import cv2
import numpy as np

try:
    if os.environ.get("EDGEGRASP_NO_NUMBA", "") not in ("", "0"):
        raise ImportError("EDGEGRASP_NO_NUMBA is set")
    from numba import njit as _njit
except ImportError:
    _njit = None

COMPILED = _njit is not None
"""Whether the public kernels are numba-compiled loops (else the numpy forms)."""

_ix = np.uint64
"""An array index known to be >= 0. numba wraps negative signed indices around, a test and a branch on
every access that also keeps loops from vectorising; an unsigned index skips it (canny_pair: 0.86x)."""


def _loop(fn):
    """The loop form: compiled when numba is present; its plain Python form stays as `fn.py_func`."""
    if _njit is None:
        fn.py_func = fn
        return fn
    return _njit(cache=True, nogil=True)(fn)


def _pick(np_form, loop_form):
    """The public form of a kernel."""
    return loop_form if COMPILED else np_form


# ---------------------------------------------------------------- outline support


@_loop
def outline_support_loop(near, dx, dy, pts, normals, cos_min):
    """Share of each outline's sample points that are supported.

    near: HxW uint8, non-zero within `support_px` of a support edge. dx, dy:
    HxW int16 Sobel gradients. pts: (M, K, 2) float64 sample points; normals:
    (M, K, 2) or (1, K, 2) unit normals. A point counts when its nearest
    pixel (rounded half to even, as cv2.remap's INTER_NEAREST; off the crop:
    no) is near an edge and the gradient there runs within acos(cos_min) of
    the normal (either sign). Returns (M,) float64.
    """
    M, K = pts.shape[0], pts.shape[1]
    H, W = near.shape
    shared = normals.shape[0] == 1
    out = np.zeros(M)
    if K == 0:
        return out
    for m in range(M):
        mn = 0 if shared else m
        cnt = 0
        for k in range(K):
            x, y = pts[m, k, 0], pts[m, k, 1]
            if not (x > -1.0 and x < W and y > -1.0 and y < H):  # off the crop (NaN too)
                continue
            ix, iy = int(np.rint(x)), int(np.rint(y))
            if ix < 0 or iy < 0 or ix >= W or iy >= H:
                continue
            c, r = _ix(ix), _ix(iy)
            if near[r, c] == 0:
                continue
            gx = np.float32(dx[r, c])
            gy = np.float32(dy[r, c])
            mag = np.float32(math.sqrt(gx * gx + gy * gy)) + np.float32(1e-6)
            ux, uy = gx / mag, gy / mag
            dot = ux * normals[mn, k, 0] + uy * normals[mn, k, 1]
            if abs(dot) >= cos_min:
                cnt += 1
        out[m] = cnt / K
    return out


def outline_support_np(near, dx, dy, pts, normals, cos_min):
    """numpy form of `outline_support`: cv2.remap of the near map and of the unit gradient."""
    gx, gy = dx.astype(np.float32), dy.astype(np.float32)
    mag = cv2.magnitude(gx, gy)
    mag += 1e-6
    k = (near > 0).astype(np.float32) / mag
    with np.errstate(over="ignore", invalid="ignore"):  # far-off points: inf, still off the crop
        xy = pts.astype(np.float32)
    g = cv2.remap(cv2.merge([gx * k, gy * k]), xy, None, cv2.INTER_NEAREST,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)  # fmt: skip
    dot = (g * normals).sum(axis=-1)
    return np.count_nonzero(np.abs(dot) >= cos_min, axis=-1) / max(pts.shape[1], 1)


outline_support = _pick(outline_support_np, outline_support_loop)


# ---------------------------------------------------------------- outline samples of polygons


@_loop
def polylines_samples_loop(P, starts, ends, frac, smooth):
    """n points evenly spaced (by arc length) along each of M closed polygons, with unit normals.

    P: (N, 2) float64, the polygons' vertices one after another; polygon i is
    P[starts[i]:ends[i]] and closes on itself. frac: (n,) arc-length fractions
    in [0, 1). Normals are (-dy, dx) of the chord between the samples
    `smooth` ahead and behind (pixel contours zig-zag). Also returns each
    polygon's vertex extent lo, hi (M, 2) and its area (M,).
    """
    M = starts.shape[0]
    n = frac.shape[0]
    q = np.zeros((M, n, 2))
    nrm = np.zeros((M, n, 2))
    lo = np.zeros((M, 2))
    hi = np.zeros((M, 2))
    area = np.zeros(M)
    for m in range(M):
        s0, s1 = starts[m], ends[m]
        nv = s1 - s0
        cum = np.zeros(nv + 1)
        xmin, ymin, xmax, ymax = P[s0, 0], P[s0, 1], P[s0, 0], P[s0, 1]
        a2 = 0.0
        for j in range(nv):
            x0, y0 = P[s0 + j, 0], P[s0 + j, 1]
            jn = s0 + j + 1 if j + 1 < nv else s0
            x1, y1 = P[jn, 0], P[jn, 1]
            cum[j + 1] = cum[j] + math.hypot(x1 - x0, y1 - y0)
            a2 += x0 * y1 - x1 * y0
            xmin, xmax = min(xmin, x0), max(xmax, x0)
            ymin, ymax = min(ymin, y0), max(ymax, y0)
        lo[m, 0], lo[m, 1], hi[m, 0], hi[m, 1] = xmin, ymin, xmax, ymax
        area[m] = 0.5 * abs(a2)
        total = cum[nv]
        j = 0
        for t in range(n):
            s = total * frac[t]
            while j + 1 < nv and cum[j + 1] <= s:
                j += 1
            jn = s0 + j + 1 if j + 1 < nv else s0
            L = cum[j + 1] - cum[j]
            f = (s - cum[j]) / max(L, 1e-12)
            x0, y0 = P[s0 + j, 0], P[s0 + j, 1]
            q[m, t, 0] = x0 + (P[jn, 0] - x0) * f
            q[m, t, 1] = y0 + (P[jn, 1] - y0) * f
        if total <= 0 or smooth <= 0:
            continue
        for t in range(n):
            a, b = (t + smooth) % n, (t - smooth) % n
            ddx, ddy = q[m, a, 0] - q[m, b, 0], q[m, a, 1] - q[m, b, 1]
            d = max(math.hypot(ddx, ddy), 1e-9)
            nrm[m, t, 0], nrm[m, t, 1] = -ddy / d, ddx / d
    return q, nrm, lo, hi, area


def polylines_samples_np(P, starts, ends, frac, smooth):
    """numpy form of `polylines_samples`."""
    ends = np.asarray(ends)
    starts = np.asarray(starts)
    n = len(frac)
    nxt = np.arange(1, len(P) + 1)
    nxt[ends - 1] = starts  # each polygon closes on itself
    Pn = P[nxt]
    seg = Pn - P
    L = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(L)])
    c0 = cum[starts]
    total = cum[ends] - c0
    s = c0[:, None] + total[:, None] * frac
    i = np.searchsorted(cum, s, side="right") - 1
    np.clip(i, starts[:, None], (ends - 1)[:, None], out=i)
    t = (s - cum[i]) / np.maximum(L[i], 1e-12)
    q = P[i] + seg[i] * t[..., None]
    if smooth > 0:
        a = np.arange(n)
        d = q[:, (a + smooth) % n] - q[:, (a - smooth) % n]
    else:
        d = np.zeros_like(q)
    nrm = np.stack([-d[..., 1], d[..., 0]], -1)
    nrm /= np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-9)[..., None]
    nrm[total <= 0] = 0.0
    lo, hi = np.minimum.reduceat(P, starts), np.maximum.reduceat(P, starts)
    area = 0.5 * np.abs(np.add.reduceat(P[:, 0] * Pn[:, 1] - Pn[:, 0] * P[:, 1], starts))
    return q, nrm, lo, hi, area


polylines_samples = _pick(polylines_samples_np, polylines_samples_loop)


# ---------------------------------------------------------------- box misfit


@_loop
def box_misfit_loop(lo, hi, overhang, box, allow):
    """How far (px, summed over the four sides) each of M candidate extents lo = (xmin, ymin),
    hi = (xmax, ymax) ((M, 2) each) disagrees with the box (x1, y1, x2, y2): overhanging a side by
    more than overhang ((M,), or (1,) for all), or falling short of it by more than allow (4,:
    left, top, right, bottom)."""
    M = lo.shape[0]
    out = np.zeros(M)
    shared = overhang.shape[0] == 1
    for m in range(M):
        ov = overhang[0] if shared else overhang[m]
        tot = 0.0
        for j in range(4):
            g = lo[m, j] - box[j] if j < 2 else box[j] - hi[m, j - 2]
            tot += max(-g - ov, 0.0) + max(g - allow[j], 0.0)
        out[m] = tot
    return out


def box_misfit_np(lo, hi, overhang, box, allow):
    """numpy form of `box_misfit`."""
    gaps = np.concatenate([lo - box[:2], box[2:] - hi], axis=-1)
    over = np.maximum(-gaps - overhang.reshape(-1, 1), 0.0)
    over += np.maximum(gaps - allow, 0.0)
    return over.sum(axis=-1)


box_misfit = _pick(box_misfit_np, box_misfit_loop)



@_loop
def outline_scores_loop(near, dx, dy, pts, normals, cos_min, lo, hi, overhang, box, allow, weight):
    """`outline_support` of (M, K, 2) points minus `weight` times the `box_misfit` of their (M, 2)
    extents lo, hi: what `Crop.score` computes, in one call. Returns (M,) float64."""
    return (outline_support_loop(near, dx, dy, pts, normals, cos_min)
            - weight * box_misfit_loop(lo, hi, overhang, box, allow))


def outline_scores_np(near, dx, dy, pts, normals, cos_min, lo, hi, overhang, box, allow, weight):
    """numpy form of `outline_scores`."""
    return outline_support_np(near, dx, dy, pts, normals, cos_min) - weight * box_misfit_np(lo, hi, overhang, box, allow)


outline_scores = _pick(outline_scores_np, outline_scores_loop)


@_loop
def contour_scores_loop(P, starts, ends, frac, smooth, near, dx, dy, cos_min, box, allow, weight):
    """Scores of M closed polygons (P, starts, ends as `polylines_samples`): `outline_scores` of their
    `polylines_samples` (len(frac) points, normals over +- `smooth` samples) and their vertex extents,
    no overhang allowed; also their areas. One call for what `shapes._contour_fits` did in numpy glue
    between two kernels. Returns (M,) scores and (M,) areas."""
    q, nrm, lo, hi, area = polylines_samples_loop(P, starts, ends, frac, smooth)
    return outline_scores_loop(near, dx, dy, q, nrm, cos_min, lo, hi, np.zeros(1), box, allow, weight), area


def contour_scores_np(P, starts, ends, frac, smooth, near, dx, dy, cos_min, box, allow, weight):
    """numpy form of `contour_scores`."""
    q, nrm, lo, hi, area = polylines_samples_np(P, starts, ends, frac, smooth)
    return outline_scores_np(near, dx, dy, q, nrm, cos_min, lo, hi, np.zeros(1), box, allow, weight), area


contour_scores = _pick(contour_scores_np, contour_scores_loop)



@_loop
def points_in_box_loop(pts, box, pad):
    """The rows of (N, 2) `pts` inside `box` (x1, y1, x2, y2) grown by `pad` on every side (edges
    included), in their order."""
    N = pts.shape[0]
    keep = np.empty(N, np.bool_)
    n = 0
    x1, y1, x2, y2 = box[0] - pad, box[1] - pad, box[2] + pad, box[3] + pad
    for i in range(N):
        x, y = pts[i, 0], pts[i, 1]
        keep[i] = x >= x1 and x <= x2 and y >= y1 and y <= y2
        n += keep[i]
    out = np.empty((n, 2), pts.dtype)
    j = 0
    for i in range(N):
        if keep[i]:
            out[j, 0], out[j, 1] = pts[i, 0], pts[i, 1]
            j += 1
    return out


def points_in_box_np(pts, box, pad):
    """numpy form of `points_in_box`."""
    return pts[(pts[:, 0] >= box[0] - pad) & (pts[:, 0] <= box[2] + pad) & (pts[:, 1] >= box[1] - pad) & (pts[:, 1] <= box[3] + pad)]


points_in_box = _pick(points_in_box_np, points_in_box_loop)


# ---------------------------------------------------------------- circle scores


@_loop
def circle_scores_loop(circles, unit, near, dx, dy, cos_min, box, allow, weight):
    """Scores of (M, 3) circles xc, yc, r: the `outline_support` of their K outline points
    (centre + r * unit, (K, 2) unit vectors, which are also the normals) minus `weight` times the
    `box_misfit` of their extent (centre -+ r, no overhang allowed). `Crop.score` of the same
    points in one call: the numpy glue of building and checking them cost 4x the arithmetic.
    Returns (M,) float64."""
    M, K = circles.shape[0], unit.shape[0]
    pts = np.empty((M, K, 2))
    lo = np.empty((M, 2))
    hi = np.empty((M, 2))
    for m in range(M):
        xc, yc, r = circles[m, 0], circles[m, 1], circles[m, 2]
        for k in range(K):
            pts[m, k, 0] = xc + r * unit[k, 0]
            pts[m, k, 1] = yc + r * unit[k, 1]
        lo[m, 0], lo[m, 1] = xc - r, yc - r
        hi[m, 0], hi[m, 1] = xc + r, yc + r
    sup = outline_support_loop(near, dx, dy, pts, unit.reshape(1, K, 2), cos_min)
    mis = box_misfit_loop(lo, hi, np.zeros(1), box, allow)
    return sup - weight * mis


def circle_scores_np(circles, unit, near, dx, dy, cos_min, box, allow, weight):
    """numpy form of `circle_scores`."""
    c = circles
    pts = c[:, None, :2] + c[:, None, 2:3] * unit[None]
    sup = outline_support_np(near, dx, dy, pts, unit[None], cos_min)
    mis = box_misfit_np(c[:, :2] - c[:, 2:3], c[:, :2] + c[:, 2:3], np.zeros(1), box, allow)
    return sup - weight * mis


circle_scores = _pick(circle_scores_np, circle_scores_loop)


@_loop
def rect_scores_loop(C, T, near, dx, dy, cos_min, box, allow, weight):
    """Scores of (M, 4, 2) rectangles by their corners: `outline_scores` of the points at fractions
    `T` (K,) along each side (corner i to i + 1) with the side's unit normal, and the box misfit of the
    corners' extent, each rectangle allowed to overhang the box by 0.08 of its longest side (rounded
    corners stop short of the sharp ones). `shapes._rect_scores` in one call. Returns (M,)."""
    M, K = C.shape[0], T.shape[0]
    pts = np.empty((M, 4 * K, 2))
    nrm = np.empty((M, 4 * K, 2))
    lo = np.empty((M, 2))
    hi = np.empty((M, 2))
    over = np.empty(M)
    for m in range(M):
        longest = 0.0
        for i in range(4):
            j = (i + 1) % 4
            ex, ey = C[m, j, 0] - C[m, i, 0], C[m, j, 1] - C[m, i, 1]
            L = math.hypot(ex, ey)
            longest = max(longest, L)
            d = max(L, 1e-9)
            nx, ny = -ey / d, ex / d
            for k in range(K):
                pts[m, i * K + k, 0] = C[m, i, 0] + ex * T[k]
                pts[m, i * K + k, 1] = C[m, i, 1] + ey * T[k]
                nrm[m, i * K + k, 0], nrm[m, i * K + k, 1] = nx, ny
        lo[m, 0] = min(min(C[m, 0, 0], C[m, 1, 0]), min(C[m, 2, 0], C[m, 3, 0]))
        lo[m, 1] = min(min(C[m, 0, 1], C[m, 1, 1]), min(C[m, 2, 1], C[m, 3, 1]))
        hi[m, 0] = max(max(C[m, 0, 0], C[m, 1, 0]), max(C[m, 2, 0], C[m, 3, 0]))
        hi[m, 1] = max(max(C[m, 0, 1], C[m, 1, 1]), max(C[m, 2, 1], C[m, 3, 1]))
        over[m] = 0.08 * longest
    return outline_scores_loop(near, dx, dy, pts, nrm, cos_min, lo, hi, over, box, allow, weight)


def rect_scores_np(C, T, near, dx, dy, cos_min, box, allow, weight):
    """numpy form of `rect_scores`."""
    M = len(C)
    e = np.concatenate([C[:, 1:], C[:, :1]], axis=1) - C
    samples = (C[:, :, None, :] + e[:, :, None, :] * T[:, None]).reshape(M, -1, 2)
    lens = np.hypot(e[..., 0], e[..., 1])  # (M, 4)
    nrm = np.stack([-e[..., 1], e[..., 0]], axis=-1) / np.maximum(lens, 1e-9)[..., None]
    nrm = np.repeat(nrm, len(T), axis=1)  # (M, 4 * K, 2)
    return outline_scores_np(near, dx, dy, samples, nrm, cos_min, C.min(axis=1), C.max(axis=1), 0.08 * lens.max(axis=1),
                             box, allow, weight)


rect_scores = _pick(rect_scores_np, rect_scores_loop)


# ---------------------------------------------------------------- radial peaks


@_loop
def radial_peaks_loop(pts, centres, rmin, rmax, support):
    """Concentric circles with strong edge support about each of (C, 2) centres: the peaks of each
    centre's radial profile of the (N, 2) edge points (1-px bins from floor(rmin), distances in
    [rmin, rmax), smoothed over 3 bins) that cover at least `support` of their circumference.
    Returns the centre index and the radius (edge-weighted mean over the 3 bins) of each peak."""
    C = centres.shape[0]
    r0 = int(math.floor(rmin))
    nb = int(math.ceil(rmax)) - r0 + 1
    hist = np.zeros((C, nb))
    N = pts.shape[0]
    d = np.empty(N)
    for c in range(C):
        cx, cy = centres[c, 0], centres[c, 1]
        # The distances first, in a loop of their own that the compiler vectorises; sqrt(x^2 + y^2),
        # not hypot (4x the cost per point): the two differ in the last bit, which moves a point to
        # another 1-px bin only within 1e-14 px of a bin edge.
        for i in range(N):
            ex, ey = pts[i, 0] - cx, pts[i, 1] - cy
            d[i] = math.sqrt(ex * ex + ey * ey)
        for i in range(N):
            if d[i] >= rmin and d[i] < rmax:
                hist[c, int(d[i] - r0)] += 1.0
    ci = np.zeros(C * nb, np.int64)
    rr = np.zeros(C * nb)
    n = 0
    for c in range(C):
        for i in range(1, nb - 1):
            s0 = hist[c, i - 1] + hist[c, i]
            s1 = s0 + hist[c, i + 1]
            sl = s0 + (hist[c, i - 2] if i >= 2 else 0.0)  # the smoothed bins either side
            sr = hist[c, i] + hist[c, i + 1] + (hist[c, i + 2] if i + 2 < nb else 0.0)
            r = r0 + i + 0.5
            if s1 / (2 * np.pi * max(r, 1.0)) >= support and s1 >= sl and s1 > sr:
                w = hist[c, i - 1] * (r - 1.0) + hist[c, i] * r + hist[c, i + 1] * (r + 1.0)
                ci[n] = c
                rr[n] = w / max(s1, 1e-9)
                n += 1
    return ci[:n], rr[:n]


def radial_peaks_np(pts, centres, rmin, rmax, support):
    """numpy form of `radial_peaks`."""
    C = len(centres)
    r0 = int(np.floor(rmin))
    nb = int(np.ceil(rmax)) - r0 + 1
    d = np.hypot(pts[:, 0] - centres[:, :1], pts[:, 1] - centres[:, 1:])  # (C, N)
    ok = (d >= rmin) & (d < rmax)
    idx = (d - r0).astype(np.intp) + np.arange(C)[:, None] * nb
    hist = np.bincount(idx[ok], minlength=C * nb).reshape(C, nb).astype(np.float64)
    radii = r0 + np.arange(nb) + 0.5
    sm = hist.copy()  # hist convolved with [1, 1, 1] ("same")
    sm[:, 1:] += hist[:, :-1]
    sm[:, :-1] += hist[:, 1:]
    hr = hist * radii
    wr = hr.copy()
    wr[:, 1:] += hr[:, :-1]
    wr[:, :-1] += hr[:, 1:]
    frac = sm / (2 * np.pi * np.maximum(radii, 1.0))
    mid = sm[:, 1:-1]
    peak = (frac[:, 1:-1] >= support) & (mid >= sm[:, :-2]) & (mid > sm[:, 2:])
    ci, i = np.nonzero(peak)
    i = i + 1
    return ci.astype(np.int64), wr[ci, i] / np.maximum(sm[ci, i], 1e-9)


radial_peaks = _pick(radial_peaks_np, radial_peaks_loop)


# ---------------------------------------------------------------- circle candidates


@_loop
def circle_candidates_loop(circles, box, rmin, rmax, peak_centres, peak_support, inscribed, pts, unit, near, dx, dy,
                           cos_min, allow, weight):
    """`shapes.fit_circle`'s candidates and their scores in one call (its numpy glue over a handful of
    circles cost more than the kernels it called).

    circles: (N, 3) Hough circles xc, yc, r, strongest first; those whose centre lies within 2 px of
    `box` are the paper's candidates. With `peak_centres` > 0 the `peak_centres` best-scoring of them
    (< 0: all) get the concentric radii of their radial edge profile (`radial_peaks` on the (P, 2) edge
    points `pts`, radii differing from the centre's circle by more than 1 px), also paper candidates;
    with `inscribed` the circle inscribed in the box follows. Scores as `circle_scores` (the remaining
    arguments). Returns (M, 3) candidates, (M,) scores and the number of paper candidates (the first)."""
    N = circles.shape[0]
    inb = np.zeros(N, np.bool_)
    for i in range(N):
        x, y = circles[i, 0], circles[i, 1]
        inb[i] = x >= box[0] - 2 and x <= box[2] + 2 and y >= box[1] - 2 and y <= box[3] + 2
    cands = circles[inb]
    nh = cands.shape[0]
    scores = np.zeros(0)
    if nh > 0 and peak_centres > 0:
        scores = circle_scores_loop(cands, unit, near, dx, dy, cos_min, box, allow, weight)
        top = np.argsort(-scores, kind="mergesort")[:peak_centres]
    else:
        top = np.arange(nh)
    extra = np.zeros((0, 3))
    if nh > 0 and peak_centres != 0:
        C = top.shape[0]
        if pts.shape[0] > 0 and rmax > rmin and C > 0:
            centres = np.empty((C, 2))
            for c in range(C):
                centres[c, 0], centres[c, 1] = cands[top[c], 0], cands[top[c], 1]
            ci, rr = radial_peaks_loop(pts, centres, rmin, rmax, peak_support)
            n = 0
            extra = np.empty((ci.shape[0], 3))
            for i in range(ci.shape[0]):
                src = top[ci[i]]
                if abs(rr[i] - cands[src, 2]) > 1.0:
                    extra[n, 0], extra[n, 1], extra[n, 2] = cands[src, 0], cands[src, 1], rr[i]
                    n += 1
            extra = extra[:n]
    n_paper = nh + extra.shape[0]
    M = n_paper + (1 if inscribed else 0)
    out = np.empty((M, 3))
    out[:nh] = cands
    out[nh:n_paper] = extra
    if inscribed:
        bw, bh = box[2] - box[0], box[3] - box[1]
        out[n_paper, 0], out[n_paper, 1], out[n_paper, 2] = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0, (bw + bh) / 4.0
    s = np.empty(M)
    k = scores.shape[0]
    s[:k] = scores
    if k < M:
        s[k:] = circle_scores_loop(out[k:], unit, near, dx, dy, cos_min, box, allow, weight)
    return out, s, n_paper


def circle_candidates_np(circles, box, rmin, rmax, peak_centres, peak_support, inscribed, pts, unit, near, dx, dy,
                         cos_min, allow, weight):
    """numpy form of `circle_candidates`."""
    b = box
    inb = (circles[:, 0] >= b[0] - 2) & (circles[:, 0] <= b[2] + 2) & (circles[:, 1] >= b[1] - 2) & (circles[:, 1] <= b[3] + 2)
    cands = circles[inb]
    nh = len(cands)
    scores = np.zeros(0)
    if nh > 0 and peak_centres > 0:
        scores = circle_scores_np(cands, unit, near, dx, dy, cos_min, box, allow, weight)
        top = np.argsort(-scores, kind="stable")[:peak_centres]
    else:
        top = np.arange(nh)
    extra = np.zeros((0, 3))
    if nh > 0 and peak_centres != 0 and len(pts) and rmax > rmin and len(top):
        ci, rr = radial_peaks_np(pts, np.ascontiguousarray(cands[top, :2]), rmin, rmax, peak_support)
        keep = np.abs(rr - cands[top[ci], 2]) > 1.0
        extra = np.column_stack([cands[top[ci[keep]], :2], rr[keep]])
    n_paper = nh + len(extra)
    out = np.concatenate([cands, extra])
    if inscribed:
        bw, bh = b[2] - b[0], b[3] - b[1]
        out = np.concatenate([out, [[(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0, (bw + bh) / 4.0]]])
    if len(scores) < len(out):
        scores = np.concatenate([scores, circle_scores_np(out[len(scores):], unit, near, dx, dy, cos_min, box, allow, weight)])
    return out, scores, n_paper


circle_candidates = _pick(circle_candidates_np, circle_candidates_loop)


# ---------------------------------------------------------------- circle refinement


@_loop
def circle_refine_loop(pts, xc, yc, r, band, iters):
    """Refine a circle on the (N, 2) edge points near it: up to `iters` Kasa fits to the points within
    `band` px of the current circle (then within max(1.5, 0.6 band)); stops when fewer than
    max(12, r / 2) points are near (too little of the rim to trust a fit), the fit fails, or it moves
    the centre or radius by more than 2 band. Returns (xc, yc, r)."""
    N = pts.shape[0]
    dist = np.empty(N)
    near = np.empty(N, np.bool_)  # the band's points, found once per iteration for both sums
    for it in range(max(0, iters)):
        bw = band if it == 0 else max(1.5, band * 0.6)
        for i in range(N):  # vectorised; sqrt, not hypot, as in radial_peaks_loop
            ex, ey = pts[i, 0] - xc, pts[i, 1] - yc
            dist[i] = math.sqrt(ex * ex + ey * ey)
        n = 0
        mx = 0.0
        my = 0.0
        for i in range(N):
            near[i] = abs(dist[i] - r) <= bw
            if near[i]:
                n += 1
                mx += pts[i, 0]
                my += pts[i, 1]
        if n < max(12, 0.5 * r) or n < 3:
            break
        mx /= n
        my /= n
        sxx = sxy = syy = sxz = syz = sz = 0.0
        for i in range(N):
            if near[i]:
                qx, qy = pts[i, 0] - mx, pts[i, 1] - my
                z = qx * qx + qy * qy
                sxx += qx * qx
                sxy += qx * qy
                syy += qy * qy
                sxz += qx * z
                syz += qy * z
                sz += z
        det = sxx * syy - sxy * sxy
        if not det > 1e-9 * max(sxx * syy, 1e-300):
            break
        cx, cy = (syy * sxz - sxy * syz) / (2 * det), (sxx * syz - sxy * sxz) / (2 * det)
        r2 = sz / n + cx * cx + cy * cy
        if not np.isfinite(r2) or r2 <= 0:
            break
        fx, fy, fr = cx + mx, cy + my, math.sqrt(r2)
        if math.hypot(fx - xc, fy - yc) > 2 * band or abs(fr - r) > 2 * band:
            break
        xc, yc, r = fx, fy, fr
    return xc, yc, r


def kasa_circle(points):
    """Algebraic (Kasa) least-squares circle through (K, 2) points, closed form of its normal
    equations on the centred points: (xc, yc, r), or None (fewer than 3 points, collinear)."""
    if len(points) < 3:
        return None
    m = points.sum(axis=0) / len(points)
    q = points - m
    z = np.einsum("ij,ij->i", q, q)
    (sxx, sxy), (_, syy) = q.T @ q
    sxz, syz = q.T @ z
    det = sxx * syy - sxy * sxy
    if not det > 1e-9 * max(sxx * syy, 1e-300):
        return None
    xc, yc = (syy * sxz - sxy * syz) / (2 * det), (sxx * syz - sxy * sxz) / (2 * det)
    r2 = z.sum() / len(z) + xc * xc + yc * yc
    if not np.isfinite(r2) or r2 <= 0:
        return None
    return float(xc + m[0]), float(yc + m[1]), float(np.sqrt(r2))


def circle_refine_np(pts, xc, yc, r, band, iters):
    """numpy form of `circle_refine`."""
    for it in range(max(0, iters)):
        d = np.abs(np.hypot(pts[:, 0] - xc, pts[:, 1] - yc) - r)
        sel = pts[d <= (band if it == 0 else max(1.5, band * 0.6))]
        if len(sel) < max(12, 0.5 * r):  # too little of the rim to trust a fit
            break
        fit = kasa_circle(sel)
        if fit is None or np.hypot(fit[0] - xc, fit[1] - yc) > 2 * band or abs(fit[2] - r) > 2 * band:
            break
        xc, yc, r = fit
    return xc, yc, r


circle_refine = _pick(circle_refine_np, circle_refine_loop)


# ---------------------------------------------------------------- ellipse samples


@_loop
def ellipse_samples_loop(E, cos_t, sin_t):
    """Points at the parameter angles (cos_t, sin_t) (K,) on each of M ellipses E = (xc, yc, a, b,
    major axis direction in degrees) (M, 5), the outline's unit normals there, and each ellipse's
    exact extent lo, hi: (M, K, 2), (M, K, 2), (M, 2), (M, 2)."""
    M, K = E.shape[0], cos_t.shape[0]
    pts = np.empty((M, K, 2))
    nrm = np.empty((M, K, 2))
    lo = np.empty((M, 2))
    hi = np.empty((M, 2))
    for m in range(M):
        xc, yc, a, b = E[m, 0], E[m, 1], E[m, 2], E[m, 3]
        th = math.radians(E[m, 4])
        c, s_ = math.cos(th), math.sin(th)
        ia, ib = 1.0 / max(a, 1e-9), 1.0 / max(b, 1e-9)
        for k in range(K):
            x, y = a * cos_t[k], b * sin_t[k]
            pts[m, k, 0] = xc + x * c - y * s_
            pts[m, k, 1] = yc + x * s_ + y * c
            nx, ny = cos_t[k] * ia, sin_t[k] * ib
            nn = math.hypot(nx, ny)
            nrm[m, k, 0] = (nx * c - ny * s_) / nn
            nrm[m, k, 1] = (nx * s_ + ny * c) / nn
        hx = math.sqrt((a * c) ** 2 + (b * s_) ** 2)
        hy = math.sqrt((a * s_) ** 2 + (b * c) ** 2)
        lo[m, 0], lo[m, 1], hi[m, 0], hi[m, 1] = xc - hx, yc - hy, xc + hx, yc + hy
    return pts, nrm, lo, hi


def ellipse_samples_np(E, cos_t, sin_t):
    """numpy form of `ellipse_samples`."""
    th = np.radians(E[:, 4])
    c, s_ = np.cos(th)[:, None], np.sin(th)[:, None]
    a, b = E[:, 2:3], E[:, 3:4]
    x, y = a * cos_t, b * sin_t
    pts = np.stack([E[:, 0:1] + x * c - y * s_, E[:, 1:2] + x * s_ + y * c], -1)
    nx, ny = cos_t / np.maximum(a, 1e-9), sin_t / np.maximum(b, 1e-9)
    nn = np.hypot(nx, ny)
    nrm = np.stack([(nx * c - ny * s_) / nn, (nx * s_ + ny * c) / nn], -1)
    hx = np.sqrt((a * c) ** 2 + (b * s_) ** 2)[:, 0]
    hy = np.sqrt((a * s_) ** 2 + (b * c) ** 2)[:, 0]
    half = np.stack([hx, hy], -1)
    return pts, nrm, E[:, :2] - half, E[:, :2] + half


ellipse_samples = _pick(ellipse_samples_np, ellipse_samples_loop)


@_loop
def ellipse_scores_loop(E, cos_t, sin_t, near, dx, dy, cos_min, overhang, box, allow, weight):
    """Scores of M ellipses E (M, 5) as `ellipse_samples` gives them: `outline_scores` of their
    outline points and normals, with the box misfit of their exact extents (each may overhang the
    box by `overhang` px). One call for what `shapes._ellipse_scores` did in numpy glue between two
    kernels. Returns (M,) float64."""
    pts, nrm, lo, hi = ellipse_samples_loop(E, cos_t, sin_t)
    ov = np.empty(1)
    ov[0] = overhang
    return outline_scores_loop(near, dx, dy, pts, nrm, cos_min, lo, hi, ov, box, allow, weight)


def ellipse_scores_np(E, cos_t, sin_t, near, dx, dy, cos_min, overhang, box, allow, weight):
    """numpy form of `ellipse_scores`."""
    pts, nrm, lo, hi = ellipse_samples_np(E, cos_t, sin_t)
    return outline_scores_np(near, dx, dy, pts, nrm, cos_min, lo, hi, np.array([overhang], np.float64), box, allow, weight)


ellipse_scores = _pick(ellipse_scores_np, ellipse_scores_loop)


# ---------------------------------------------------------------- points against an ellipse


@_loop
def ellipse_band_loop(pts, xc, yc, a, b, major_deg, band):
    """The points of (K, 2) `pts` within `band` px of the ellipse (xc, yc, semi-axes a, b, major axis
    direction in degrees), measured along the ray from its centre: (n, 2), in their order."""
    th = math.radians(major_deg)
    c, s_ = math.cos(th), math.sin(th)
    keep = np.empty(pts.shape[0], np.bool_)
    n = 0
    for i in range(pts.shape[0]):
        rx, ry = pts[i, 0] - xc, pts[i, 1] - yc
        x, y = rx * c + ry * s_, ry * c - rx * s_
        xa, yb = x / a, y / b
        r = math.sqrt(x * x + y * y)  # not hypot: vectorised (see radial_peaks_loop)
        k = max(math.sqrt(xa * xa + yb * yb), 1e-9)
        keep[i] = abs(r - r / k) <= band
        n += keep[i]
    out = np.empty((n, 2), pts.dtype)
    j = 0
    for i in range(pts.shape[0]):
        if keep[i]:
            out[j, 0], out[j, 1] = pts[i, 0], pts[i, 1]
            j += 1
    return out


def ellipse_band_np(pts, xc, yc, a, b, major_deg, band):
    """numpy form of `ellipse_band`."""
    th = math.radians(major_deg)
    c, s_ = math.cos(th), math.sin(th)
    rx, ry = pts[:, 0] - xc, pts[:, 1] - yc
    x, y = rx * c + ry * s_, ry * c - rx * s_
    r = np.hypot(x, y)
    k = np.maximum(np.hypot(x / a, y / b), 1e-9)
    return pts[np.abs(r - r / k) <= band]


ellipse_band = _pick(ellipse_band_np, ellipse_band_loop)


@_loop
def ellipse_scale_hist_loop(pts, xc, yc, a, b, major_deg, kmin, kmax, step, nbins):
    """Histogram of the points' scale k (the factor by which the ellipse must be scaled, about its
    centre, to pass through the point; 1 on the outline) in `nbins` bins of width `step` from
    `kmin`; points with k outside [kmin, kmax) or past the last bin are not counted: (nbins,) float64."""
    th = math.radians(major_deg)
    c, s_ = math.cos(th), math.sin(th)
    hist = np.zeros(nbins)
    for i in range(pts.shape[0]):
        rx, ry = pts[i, 0] - xc, pts[i, 1] - yc
        x, y = (rx * c + ry * s_) / a, (ry * c - rx * s_) / b
        k = math.sqrt(x * x + y * y)
        if kmin <= k < kmax:
            j = int((k - kmin) / step)
            if j < nbins:
                hist[j] += 1.0
    return hist


def ellipse_scale_hist_np(pts, xc, yc, a, b, major_deg, kmin, kmax, step, nbins):
    """numpy form of `ellipse_scale_hist`."""
    th = math.radians(major_deg)
    c, s_ = math.cos(th), math.sin(th)
    rx, ry = pts[:, 0] - xc, pts[:, 1] - yc
    x, y = (rx * c + ry * s_) / a, (ry * c - rx * s_) / b
    k = np.sqrt(x * x + y * y)
    j = ((k[(k >= kmin) & (k < kmax)] - kmin) / step).astype(np.int64)
    return np.bincount(j[j < nbins], minlength=nbins).astype(np.float64)


ellipse_scale_hist = _pick(ellipse_scale_hist_np, ellipse_scale_hist_loop)


@_loop
def scale_peaks_loop(hist, kmin, step, circ, support):
    """The scales of the peaks of a scale histogram (`ellipse_scale_hist`): bins whose count, summed
    with their neighbours' (zero past the ends), is a local maximum (at least the one before, more
    than the one after) and covers at least `support` of the circumference there, `circ` times the
    bin's scale kmin + (i + 0.5) step (circ: the ellipse's circumference at scale 1, at least 1 px);
    not the ends, nor within 0.02 of scale 1. Returns (P,) scales."""
    n = hist.shape[0]
    sm = np.empty(n)
    for i in range(n):
        sm[i] = (hist[i - 1] if i > 0 else 0.0) + hist[i] + (hist[i + 1] if i + 1 < n else 0.0)
    out = np.empty(max(n, 0))
    m = 0
    for i in range(1, n - 1):
        k = kmin + (i + 0.5) * step
        if sm[i] / max(circ * k, 1.0) >= support and sm[i] >= sm[i - 1] and sm[i] > sm[i + 1] and abs(k - 1) > 0.02:
            out[m] = k
            m += 1
    return out[:m]


def scale_peaks_np(hist, kmin, step, circ, support):
    """numpy form of `scale_peaks`."""
    sm = np.convolve(hist, [1, 1, 1], mode="same")
    ks = kmin + (np.arange(len(hist)) + 0.5) * step
    frac = sm / np.maximum(circ * ks, 1.0)
    i = np.arange(1, len(hist) - 1)
    ok = (frac[i] >= support) & (sm[i] >= sm[i - 1]) & (sm[i] > sm[i + 1]) & (np.abs(ks[i] - 1) > 0.02)
    return ks[i[ok]]


scale_peaks = _pick(scale_peaks_np, scale_peaks_loop)


@_loop
def second_moments_loop(pts, cx, cy):
    """Second moments about (cx, cy) of (K, 2) points, summed (not divided by K): sxx, sxy, syy."""
    sxx = sxy = syy = 0.0
    for i in range(pts.shape[0]):
        x, y = float(pts[i, 0]) - cx, float(pts[i, 1]) - cy  # float64 in plain Python too (NumPy 2 keeps float32 - float in float32)
        sxx += x * x
        sxy += x * y
        syy += y * y
    return sxx, sxy, syy


def second_moments_np(pts, cx, cy):
    """numpy form of `second_moments`."""
    rel = pts.astype(np.float64) - np.array([cx, cy])
    (sxx, sxy), (_, syy) = (rel.T @ rel).tolist()
    return sxx, sxy, syy


second_moments = _pick(second_moments_np, second_moments_loop)


# ---------------------------------------------------------------- direct ellipse fit


@_loop
def _eigvec3(M, lam):
    """A unit eigenvector of the 3x3 M for the real eigenvalue lam: the largest cross product of two rows of M - lam I."""
    a = M.copy()
    for i in range(3):
        a[i, i] -= lam
    best = -1.0
    v = np.zeros(3)
    for (r, s) in ((0, 1), (0, 2), (1, 2)):
        c0 = a[r, 1] * a[s, 2] - a[r, 2] * a[s, 1]
        c1 = a[r, 2] * a[s, 0] - a[r, 0] * a[s, 2]
        c2 = a[r, 0] * a[s, 1] - a[r, 1] * a[s, 0]
        nn = c0 * c0 + c1 * c1 + c2 * c2
        if nn > best:
            best = nn
            v[0], v[1], v[2] = c0, c1, c2
    nrm = math.sqrt(best)
    if nrm > 0:
        v /= nrm
    return v


@_loop
def ellipse_direct_loop(pts):
    """cv2.fitEllipseDirect of (K >= 5, 2) float32 points, as (ok, cx, cy, w, h, angle): OpenCV 5's
    arithmetic (centred and scaled points, the 6 x 6 scatter matrix, the reduced 3 x 3 problem, its
    eigenvector with 4ac - b^2 > 0, the same conic-to-box formulas and float32 results). The 3 x 3
    eigenproblem is solved from its characteristic cubic, not by OpenCV's QR iterations, so a result
    can differ in the last float32 digit (2 of 3,000 random point sets; none of the 823 fits of seed
    5000's extractions). ok is False where OpenCV would shift the points by random offsets and try
    again, fall back to cv2.fitEllipse, or divide by zero: the caller then asks OpenCV itself."""
    n = pts.shape[0]
    if n < 5:  # OpenCV raises its error
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    cx = 0.0
    cy = 0.0
    for i in range(n):
        cx += float(pts[i, 0])  # float64 in plain Python too (NumPy 2 keeps float32 + float in float32)
        cy += float(pts[i, 1])
    cx /= n
    cy /= n
    s = 0.0
    sxx = sxy = syy = 0.0
    lo_x = hi_x = float(pts[0, 0])
    lo_y = hi_y = float(pts[0, 1])
    for i in range(n):
        x, y = float(pts[i, 0]), float(pts[i, 1])
        dx, dy = x - cx, y - cy
        s += abs(dx) + abs(dy)
        sxx += dx * dx
        sxy += dx * dy
        syy += dy * dy
        lo_x, hi_x = min(lo_x, x), max(hi_x, x)
        lo_y, hi_y = min(lo_y, y), max(hi_y, y)
    # Nearly collinear points make the conic degenerate: OpenCV's eigen solver and this one then
    # return different nonsense, so leave those (rare in a crop) to OpenCV.
    half, dif = 0.5 * (sxx + syy), 0.5 * (sxx - syy)
    rad = math.sqrt(dif * dif + sxy * sxy)
    if not half - rad > 1e-4 * (half + rad):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    feps = 1.1920928955078125e-07
    scale = 100.0 / (s if s > feps else feps)
    D = np.zeros((6, 6))
    r = np.empty(6)
    for i in range(n):
        px = (float(pts[i, 0]) - cx) * scale
        py = (float(pts[i, 1]) - cy) * scale
        r[0], r[1], r[2], r[3], r[4], r[5] = px * px, px * py, py * py, px, py, 1.0
        for a in range(6):
            ra = r[a]
            for b in range(a, 6):
                D[a, b] += ra * r[b]
    for a in range(6):
        for b in range(a):
            D[a, b] = D[b, a]
    TM = np.empty((3, 3))
    for k in range(3):
        TM[0, k] = D[k,5]*D[3,5]*D[4,4] - D[k,5]*D[3,4]*D[4,5] - D[k,4]*D[3,5]*D[5,4] + D[k,3]*D[4,5]*D[5,4] + D[k,4]*D[3,4]*D[5,5] - D[k,3]*D[4,4]*D[5,5]
        TM[1, k] = D[k,5]*D[3,3]*D[4,5] - D[k,5]*D[3,5]*D[4,3] + D[k,4]*D[3,5]*D[5,3] - D[k,3]*D[4,5]*D[5,3] - D[k,4]*D[3,3]*D[5,5] + D[k,3]*D[4,3]*D[5,5]
        TM[2, k] = D[k,5]*D[3,4]*D[4,3] - D[k,5]*D[3,3]*D[4,4] - D[k,4]*D[3,4]*D[5,3] + D[k,3]*D[4,4]*D[5,3] + D[k,4]*D[3,3]*D[5,4] - D[k,3]*D[4,3]*D[5,4]
    Ts = -(D[3,5]*D[4,4]*D[5,3]) + D[3,4]*D[4,5]*D[5,3] + D[3,5]*D[4,3]*D[5,4] - D[3,3]*D[4,5]*D[5,4] - D[3,4]*D[4,3]*D[5,5] + D[3,3]*D[4,4]*D[5,5]
    if Ts == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    M = np.empty((3, 3))
    for k in range(3):
        M[0, k] = (D[2, k] + (D[2,3]*TM[0,k] + D[2,4]*TM[1,k] + D[2,5]*TM[2,k]) / Ts) / 2.0
        M[1, k] = -D[1, k] - (D[1,3]*TM[0,k] + D[1,4]*TM[1,k] + D[1,5]*TM[2,k]) / Ts
        M[2, k] = (D[0, k] + (D[0,3]*TM[0,k] + D[0,4]*TM[1,k] + D[0,5]*TM[2,k]) / Ts) / 2.0
    det = (M[0,0]*(M[1,1]*M[2,2] - M[1,2]*M[2,1]) - M[0,1]*(M[1,0]*M[2,2] - M[1,2]*M[2,0]) + M[0,2]*(M[1,0]*M[2,1] - M[1,1]*M[2,0]))
    if not abs(det) > 1.0e-10:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    # real eigenvalues of M: roots of l^3 - t l^2 + q l - det
    t = M[0,0] + M[1,1] + M[2,2]
    q = (M[0,0]*M[1,1] - M[0,1]*M[1,0]) + (M[0,0]*M[2,2] - M[0,2]*M[2,0]) + (M[1,1]*M[2,2] - M[1,2]*M[2,1])
    # depressed cubic x^3 + P x + Q with l = x + t/3
    P = q - t * t / 3.0
    Q = -2.0 * t * t * t / 27.0 + t * q / 3.0 - det
    lams = np.empty(3)
    nl = 0
    disc = (Q / 2.0) ** 2 + (P / 3.0) ** 3
    if disc < 0:  # three real roots (then P < 0)
        rr = 2.0 * math.sqrt(-P / 3.0)
        phi = math.acos(max(-1.0, min(1.0, 3.0 * Q / (P * rr))))
        for k in range(3):
            lams[k] = rr * math.cos((phi - 2.0 * math.pi * k) / 3.0) + t / 3.0
        nl = 3
    else:
        sq = math.sqrt(disc)
        u = -Q / 2.0 + sq
        w = -Q / 2.0 - sq
        lams[0] = math.copysign(abs(u) ** (1.0 / 3.0), u) + math.copysign(abs(w) ** (1.0 / 3.0), w) + t / 3.0
        nl = 1
    bestc = -math.inf
    pv = np.zeros(3)
    for k in range(nl):
        lam = lams[k]
        # polish the root (Newton on the characteristic polynomial)
        for it in range(3):
            f = ((lam - t) * lam + q) * lam - det
            fp = (3.0 * lam - 2.0 * t) * lam + q
            if fp == 0.0:
                break
            lam -= f / fp
        v = _eigvec3(M, lam)
        c = 4.0 * v[0] * v[2] - v[1] * v[1]
        if c > bestc:
            bestc = c
            pv[:] = v
    if not bestc > 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    nrm = math.sqrt(pv[0] * pv[0] + pv[1] * pv[1] + pv[2] * pv[2])
    sg = (-1.0 if pv[0] < 0.0 else 1.0) * (-1.0 if pv[1] < 0.0 else 1.0) * (-1.0 if pv[2] < 0.0 else 1.0)
    if sg <= 0.0:
        nrm = -nrm
    p0, p1, p2 = pv[0] / nrm, pv[1] / nrm, pv[2] / nrm
    Q0 = (TM[0,0]*p0 + TM[0,1]*p1 + TM[0,2]*p2) / Ts
    Q1 = (TM[1,0]*p0 + TM[1,1]*p1 + TM[1,2]*p2) / Ts
    Q2 = (TM[2,0]*p0 + TM[2,1]*p1 + TM[2,2]*p2) / Ts
    u1 = p2*Q0*Q0 - p1*Q0*Q1 + p0*Q1*Q1 + p1*p1*Q2
    u2 = p0*p2*Q2
    l1 = math.sqrt(p1*p1 + (p0 - p2)*(p0 - p2))
    l2 = p0 + p2
    l3 = p1*p1 - 4*p0*p2
    q1 = 2*p2*Q0 - p1*Q1
    q2 = 2*p0*Q1 - p1*Q0
    da, db = (l1 - l2) * l3, (l1 + l2) * l3
    if l3 == 0.0 or da == 0.0 or db == 0.0 or not ((u1 - 4.0 * u2) / da >= 0.0 and -((u1 - 4.0 * u2) / db) >= 0.0):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0  # OpenCV divides by zero or takes a root of a negative here
    x0 = (q1/l3/scale) + cx
    y0 = (q2/l3/scale) + cy
    a = math.sqrt(2.0)*math.sqrt((u1 - 4.0*u2)/((l1 - l2)*l3))/scale
    b = math.sqrt(2.0)*math.sqrt(-1.0*((u1 - 4.0*u2)/((l1 + l2)*l3)))/scale
    if p1 == 0:
        theta = 0.0 if p0 < p2 else math.pi / 2.0
    else:
        theta = math.pi / 2.0 + 0.5 * math.atan2(p1, (p0 - p2))
    W = np.float32(2.0 * a)
    H = np.float32(2.0 * b)
    if max(W, H) > 4.0 * max(hi_x - lo_x, hi_y - lo_y) + 10.0:  # ill-conditioned as well: OpenCV's answer
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    if W > H:
        W, H = H, W
        ang = np.float32(np.fmod(90 + theta * 180 / math.pi, 180.0))
    else:
        ang = np.float32(np.fmod(theta * 180 / math.pi, 180.0))
    return True, float(np.float32(x0)), float(np.float32(y0)), float(W), float(H), float(ang)


def ellipse_direct_np(pts):
    """OpenCV form of `ellipse_direct`."""
    (cx, cy), (w, h), ang = cv2.fitEllipseDirect(pts)
    return True, cx, cy, w, h, ang


ellipse_direct = _pick(ellipse_direct_np, ellipse_direct_loop)


# ---------------------------------------------------------------- strongest channel


@_loop
def strongest_channel_loop(gx, gy):
    """Per pixel, the (dx, dy) of the colour channel whose gradient is largest (the first on ties),
    from the HxWx3 int16 Sobel gradients of a 3-channel image (one cv2.Sobel call per direction):
    what OpenCV's Canny takes on a colour image. Squared magnitudes are compared as integers: for
    Sobel-3 on 8-bit images (magnitude < 1443) that orders exactly as cv2.magnitude's float32 values
    do. Branch-free selects over the interleaved channels. Returns HxW int16 dx, dy."""
    H, W = gx.shape[0], gx.shape[1]
    n = H * W
    fx, fy = gx.reshape(n * 3), gy.reshape(n * 3)
    dx = np.empty(n, np.int16)
    dy = np.empty(n, np.int16)
    for i in range(n):
        j = 3 * i
        a0, b0 = np.int32(fx[j]), np.int32(fy[j])
        a1, b1 = np.int32(fx[j + 1]), np.int32(fy[j + 1])
        a2, b2 = np.int32(fx[j + 2]), np.int32(fy[j + 2])
        m0, m1, m2 = a0 * a0 + b0 * b0, a1 * a1 + b1 * b1, a2 * a2 + b2 * b2
        t1 = m1 > m0
        bx, by, bm = (a1 if t1 else a0), (b1 if t1 else b0), (m1 if t1 else m0)
        t2 = m2 > bm
        dx[i] = a2 if t2 else bx
        dy[i] = b2 if t2 else by
    return dx.reshape(H, W), dy.reshape(H, W)


def strongest_channel_np(gx, gy):
    """numpy / OpenCV form of `strongest_channel` (cv2.magnitude per channel, the first on ties)."""
    xs, ys = cv2.split(gx), cv2.split(gy)
    bx, by = xs[0].copy(), ys[0].copy()
    best = cv2.magnitude(bx.astype(np.float32), by.astype(np.float32))
    for x, y in zip(xs[1:], ys[1:]):
        m = cv2.magnitude(x.astype(np.float32), y.astype(np.float32))
        sel = cv2.compare(m, best, cv2.CMP_GT)
        bx, by = cv2.copyTo(x, sel, bx), cv2.copyTo(y, sel, by)
        best = cv2.max(best, m)
    return bx, by


strongest_channel = _pick(strongest_channel_np, strongest_channel_loop)


# ---------------------------------------------------------------- Canny, two threshold pairs


_SQUARE3 = np.ones((3, 3), np.uint8)


@_loop
def _canny_int_thresholds(lo, hi):
    """cv2.Canny's integer thresholds on squared L2 magnitudes (its `L2gradient` path)."""
    if lo > hi:
        lo, hi = hi, lo
    lo, hi = min(32767.0, lo), min(32767.0, hi)
    if lo > 0:
        lo *= lo
    if hi > 0:
        hi *= hi
    return math.floor(lo), math.floor(hi)


@_loop
def _canny_track(mp, stack, n, step):
    """Hysteresis: grow the strong pixels (2) over the 8-connected candidates (0) of a padded map.
    Returns how many pixels it marked."""
    grown = 0
    while n > 0:
        n -= 1
        q = stack[_ix(n)]
        for d in (-step - 1, -step, -step + 1, -1, 1, step - 1, step, step + 1):
            if mp[_ix(q + d)] == 0:
                mp[_ix(q + d)] = 2
                stack[_ix(n)] = q + d
                n += 1
                grown += 1
    return grown


@_loop
def canny_pair_loop(dx, dy, lo1, hi1, lo2, hi2):
    """cv2.Canny(dx, dy, lo, hi, L2gradient=True) for two threshold pairs over the same int16
    gradients, sharing the magnitudes and the non-maximum suppression, which do not depend on the
    thresholds: OpenCV's algorithm (the 22.5 / 67.5 degree sectors in fixed point, the same ties and
    zero magnitude past the border), then hysteresis per pair. Squared magnitudes are int32, as in
    OpenCV: any int16 pair but both components near -32768 (Sobel-3 of 8-bit images reaches 1020
    per axis). Returns the two HxW uint8 maps (255 on edges), the
    first map's edge pixels as (N, 2) float64 x, y in row-major order (cv2.findNonZero's), and the
    second map dilated by the 3 x 3 square (cv2.dilate's, 255 within one pixel of an edge)."""
    H, W = dx.shape
    step = W + 2
    L1, U1 = _canny_int_thresholds(lo1, hi1)
    L2, U2 = _canny_int_thresholds(lo2, hi2)
    low = min(L1, L2)
    mag = np.zeros((H + 2) * step, np.int32)
    for i in range(H):
        o = (i + 1) * step + 1
        for j in range(W):
            a, b = np.int32(dx[i, j]), np.int32(dy[i, j])
            mag[_ix(o + j)] = a * a + b * b
    m1 = np.ones((H + 2) * step, np.uint8)
    m2 = np.ones((H + 2) * step, np.uint8)
    s1 = np.empty(H * W, np.int64)
    s2 = np.empty(H * W, np.int64)
    n1 = n2 = 0
    for i in range(H):
        o = (i + 1) * step + 1
        for j in range(W):
            q = o + j
            m = mag[_ix(q)]
            if m <= low:
                continue
            # Past the one threshold test, arithmetic instead of branches: the sector and the peak
            # test are a coin toss per pixel, and mispredicted branches cost more than the sums.
            xs, ys = np.int64(dx[i, j]), np.int64(dy[i, j])
            x = abs(xs)
            y = abs(ys) << 15
            tg22x = x * 13573  # tan(22.5 deg) << 15, rounded as OpenCV does
            h = np.int64(y < tg22x)  # horizontal neighbours
            v = np.int64(y > tg22x + (x << 16))  # vertical (past 67.5 deg)
            d = 1 - h - v  # diagonal: +1 / -1 column for gradients of equal / opposite signs
            off = h + v * step + d * (step + 1 - 2 * np.int64((xs ^ ys) < 0))
            # before the peak: strictly larger; after it: at least as large, strictly on diagonals
            peak = np.int64((m > mag[_ix(q - off)]) & (m + 1 - d > mag[_ix(q + off)]))
            t1 = peak * np.int64(m > U1)
            t2 = peak * np.int64(m > U2)
            m1[_ix(q)] = np.uint8(1 - peak * np.int64(m > L1) + 2 * t1)  # 2 strong, 0 weak, 1 neither
            m2[_ix(q)] = np.uint8(1 - peak * np.int64(m > L2) + 2 * t2)
            s1[_ix(n1)] = q
            n1 += t1
            s2[_ix(n2)] = q
            n2 += t2
    pts = np.empty((n1 + _canny_track(m1, s1, n1, step) + 1, 2))  # a spare row: see below
    _canny_track(m2, s2, n2, step)
    # The map codes are 0, 1 or 2 (edge): code >> 1 is 1 on edges only, and an OR of codes, shifted,
    # says whether any of them is an edge. Loops without branches, over whole rows.
    e1 = np.empty((H, W), np.uint8)
    e2 = np.empty((H, W), np.uint8)
    for i in range(H):
        o = (i + 1) * step + 1
        for j in range(W):
            e1[i, j] = np.uint8(255) * (m1[_ix(o + j)] >> 1)
            e2[i, j] = np.uint8(255) * (m2[_ix(o + j)] >> 1)
    k = 0
    for i in range(H):
        o = (i + 1) * step + 1
        for j in range(W):  # every pixel writes its point; edges keep it
            pts[k, 0] = j
            pts[k, 1] = i
            k += np.int64(m1[_ix(o + j)] >> 1)
    # map 2 dilated by the 3 x 3 square: along the rows, then down the columns (padding codes are 1)
    rows = np.empty((H + 2) * step, np.uint8)
    for q in range(1, (H + 2) * step - 1):
        rows[_ix(q)] = (m2[_ix(q - 1)] | m2[_ix(q)] | m2[_ix(q + 1)]) >> 1
    near = np.empty((H, W), np.uint8)
    for i in range(H):
        o = (i + 1) * step + 1
        for j in range(W):
            q = o + j
            near[i, j] = np.uint8(255) * (rows[_ix(q - step)] | rows[_ix(q)] | rows[_ix(q + step)])
    return e1, e2, pts[:k], near


@_loop
def nonzero_points_loop(mask):
    """(N, 2) float64 x, y of a uint8 map's non-zero pixels, row by row (cv2.findNonZero's order)."""
    H, W = mask.shape
    n = 0
    for i in range(H):
        for j in range(W):
            n += np.int64(mask[i, j] != 0)
    pts = np.empty((n + 1, 2))  # a spare row: every pixel writes its point, non-zero ones keep it
    k = 0
    for i in range(H):
        for j in range(W):
            pts[k, 0] = j
            pts[k, 1] = i
            k += np.int64(mask[i, j] != 0)
    return pts[:n]


def nonzero_points_np(mask):
    """OpenCV form of `nonzero_points`."""
    nz = cv2.findNonZero(mask)
    return np.zeros((0, 2)) if nz is None else nz.reshape(-1, 2).astype(np.float64)


nonzero_points = _pick(nonzero_points_np, nonzero_points_loop)


def canny_pair_np(dx, dy, lo1, hi1, lo2, hi2):
    """OpenCV form of `canny_pair`: two cv2.Canny calls, cv2.findNonZero and cv2.dilate."""
    e1 = cv2.Canny(dx, dy, lo1, hi1, L2gradient=True)
    e2 = cv2.Canny(dx, dy, lo2, hi2, L2gradient=True)
    return e1, e2, nonzero_points_np(e1), cv2.dilate(e2, _SQUARE3)


canny_pair = _pick(canny_pair_np, canny_pair_loop)


# ---------------------------------------------------------------- colour mask


_LUT_BIN = (np.arange(256) >> 5).astype(np.uint8)  # 8 colour levels per channel
_LUT_HI3 = (_LUT_BIN << 3).astype(np.uint8)


@_loop
def colour_mask_loop(img, box_mask, ratio):
    """255 where a pixel's colour (8 levels per channel of an HxWx3 uint8 image: 512 colours) is more
    common inside the box (box_mask non-zero) than `ratio` times its share outside, plus 0.002;
    0 elsewhere and outside the box. Needs pixels both inside and outside the box."""
    H, W = box_mask.shape
    hist = np.zeros(1024)  # outside the box: colours 0-511; inside: 512-1023
    code = np.empty((H, W), np.uint32)
    for y in range(H):
        for x in range(W):
            k = (np.uint32(img[y, x, 0]) >> 5) * 64 + (np.uint32(img[y, x, 1]) >> 5) * 8 + (np.uint32(img[y, x, 2]) >> 5)
            code[y, x] = k
            hist[_ix(k + 512 * np.uint32(box_mask[y, x] != 0))] += 1.0
    h_out, h_in = hist[:512], hist[512:]
    n_in, n_out = h_in.sum(), h_out.sum()
    fg = np.zeros(512, np.uint8)
    for k in range(512):
        fg[k] = h_in[k] / n_in > ratio * (h_out[k] / n_out) + 0.002
    out = np.empty((H, W), np.uint8)
    for y in range(H):
        for x in range(W):
            out[y, x] = np.uint8(255) * (fg[_ix(code[y, x])] & np.uint8(box_mask[y, x] != 0))
    return out


def colour_mask_np(img, box_mask, ratio):
    """numpy / OpenCV form of `colour_mask`: a 64 x 8 histogram of ((c0, c1) bins, c2 bin) and its
    back projection."""
    c0, c1, c2 = cv2.split(img)
    code = cv2.add(cv2.LUT(c0, _LUT_HI3), cv2.LUT(c1, _LUT_BIN))
    imgs, ch, bins, rng = [code, cv2.LUT(c2, _LUT_BIN)], [0, 1], [64, 8], [0, 64, 0, 8]
    n_in = cv2.countNonZero(box_mask)
    n_out = box_mask.size - n_in
    h_all = cv2.calcHist(imgs, ch, None, bins, rng)
    h_in = cv2.calcHist(imgs, ch, box_mask, bins, rng)
    fg = ((h_in / n_in) > ratio * ((h_all - h_in) / n_out) + 0.002).astype(np.float32) * 255
    return cv2.bitwise_and(cv2.calcBackProject(imgs, ch, fg, rng, 1), box_mask)


colour_mask = _pick(colour_mask_np, colour_mask_loop)


# ---------------------------------------------------------------- Otsu contrast


@_loop
def otsu_contrast_loop(gray):
    """Otsu's threshold t of an HxW uint8 image (as cv2.threshold's THRESH_OTSU: the first level that
    maximises the between-class variance) and the contrast of its two classes: the mean of the
    pixels above t minus the mean of the rest (0 when one class is empty)."""
    H, W = gray.shape
    h = np.zeros(256)
    for y in range(H):
        for x in range(W):
            h[gray[y, x]] += 1.0
    scale = 1.0 / (H * W)
    mu = 0.0
    for i in range(256):
        mu += i * h[i]
    mu *= scale
    mu1 = q1 = 0.0
    max_sigma = max_val = 0.0
    eps = 1.1920928955078125e-07  # FLT_EPSILON
    for i in range(256):
        p_i = h[i] * scale
        mu1 *= q1
        q1 += p_i
        q2 = 1.0 - q1
        if min(q1, q2) < eps or max(q1, q2) > 1.0 - eps:
            continue
        mu1 = (mu1 + i * p_i) / q1
        mu2 = (mu - q1 * mu1) / q2
        sigma = q1 * q2 * (mu1 - mu2) * (mu1 - mu2)
        if sigma > max_sigma:
            max_sigma = sigma
            max_val = float(i)
    t = int(max_val)
    n_lo = s_lo = n_hi = s_hi = 0.0
    for i in range(256):
        if i > t:
            n_hi += h[i]
            s_hi += i * h[i]
        else:
            n_lo += h[i]
            s_lo += i * h[i]
    if n_lo == 0 or n_hi == 0:
        return max_val, 0.0
    return max_val, s_hi / n_hi - s_lo / n_lo


def otsu_contrast_np(gray):
    """numpy / OpenCV form of `otsu_contrast`."""
    t, m = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    n_hi = cv2.countNonZero(m)
    n_lo = m.size - n_hi
    if n_lo == 0 or n_hi == 0:
        return float(t), 0.0
    total = float(cv2.sumElems(gray)[0])
    s_hi = float(cv2.mean(gray, m)[0]) * n_hi
    return float(t), s_hi / n_hi - (total - s_hi) / n_lo


otsu_contrast = _pick(otsu_contrast_np, otsu_contrast_loop)


@_loop
def otsu_mask_loop(gray, t, box_mask):
    """The Otsu foreground of an HxW uint8 image inside the box (`Crop.otsu` before its opening):
    pixels over t (cv2.threshold's THRESH_BINARY, floor(t) on 8-bit), the class flipped when it covers
    more than half of the crop outside the box (box_mask zero), then cut to the box: box_mask's value
    on the foreground, 0 elsewhere (cv2.bitwise_and). Returns (ok, mask); ok is False, with no mask
    computed, when the box covers the whole crop (the caller then decides the polarity otherwise)."""
    H, W = gray.shape
    it = math.floor(t)
    n_box = n_fg = n_fg_box = 0
    for y in range(H):
        for x in range(W):
            fg = np.int64(gray[y, x] > it)
            inb = np.int64(box_mask[y, x] != 0)
            n_box += inb
            n_fg += fg
            n_fg_box += fg & inb
    out = np.zeros((H, W), np.uint8)
    n_out = H * W - n_box
    if n_out <= 0:
        return False, out
    flip = (n_fg - n_fg_box) > 0.5 * n_out
    for y in range(H):
        for x in range(W):
            fg = (gray[y, x] > it) != flip
            out[y, x] = box_mask[y, x] if fg else 0
    return True, out


def otsu_mask_np(gray, t, box_mask):
    """OpenCV form of `otsu_mask`."""
    m = cv2.threshold(gray, t, 255, cv2.THRESH_BINARY)[1]
    n_out = box_mask.size - cv2.countNonZero(box_mask)
    if n_out <= 0:
        return False, np.zeros(gray.shape, np.uint8)
    # share of the margin outside the box that is foreground: (all fg - fg inside the box) / outside
    if cv2.countNonZero(m) - cv2.countNonZero(cv2.bitwise_and(m, box_mask)) > 0.5 * n_out:
        m = cv2.bitwise_not(m)
    return True, cv2.bitwise_and(m, box_mask)


otsu_mask = _pick(otsu_mask_np, otsu_mask_loop)


# ---------------------------------------------------------------- square side snapping


@_loop
def snap_sides_loop(pts, rects, snap_frac, snap_support, band):
    """Move each side of M rectangles ((M, 4, 2) corners, side j from corner j to j+1) to the
    outermost straight edge parallel to it. Per side: the (N, 2) edge points over its middle 70 %
    and within snap_frac of the other side's length of it; their 1-px histogram of outward offsets
    (3-bin smoothing); the outermost peak with at least snap_support of the middle 70 % covered;
    a total least-squares line through the points within `band` px of it, refitted without those
    more than 1 px off (when 8 stay). A side with fewer than 8 points, or whose fit turns more than
    8 deg, stays. Returns the new corners (where two sides meet) and whether each rectangle moved
    (not when a side is shorter than 4 px or two neighbouring sides are parallel)."""
    M = rects.shape[0]
    N = pts.shape[0]
    S4 = 4 * M
    c = rects.reshape(S4, 2)
    e = np.zeros((S4, 2))
    nrm = np.zeros((S4, 2))
    L = np.zeros(S4)
    for j in range(S4):
        jn = j + 1 if (j % 4) != 3 else j - 3
        ex, ey = c[jn, 0] - c[j, 0], c[jn, 1] - c[j, 1]
        L[j] = math.hypot(ex, ey)
        ln = max(L[j], 1e-9)
        e[j, 0], e[j, 1] = ex / ln, ey / ln
    for k in range(M):
        cx = (c[4 * k, 0] + c[4 * k + 1, 0] + c[4 * k + 2, 0] + c[4 * k + 3, 0]) / 4.0
        cy = (c[4 * k, 1] + c[4 * k + 1, 1] + c[4 * k + 2, 1] + c[4 * k + 3, 1]) / 4.0
        for j in range(4 * k, 4 * k + 4):
            nx, ny = -e[j, 1], e[j, 0]
            if nx * (c[j, 0] - cx) + ny * (c[j, 1] - cy) < 0:
                nx, ny = -nx, -ny
            nrm[j, 0], nrm[j, 1] = nx, ny
    off = np.zeros((S4, N))
    sel = np.zeros((S4, N), np.bool_)
    cnt = np.zeros(S4, np.int64)
    gmin, gmax = 1 << 30, -(1 << 30)
    for j in range(S4):
        jn = j + 1 if (j % 4) != 3 else j - 3
        reach = snap_frac * L[jn]
        ce = c[j, 0] * e[j, 0] + c[j, 1] * e[j, 1]
        cn = c[j, 0] * nrm[j, 0] + c[j, 1] * nrm[j, 1]
        for i in range(N):
            a = (pts[i, 0] * e[j, 0] + pts[i, 1] * e[j, 1]) - ce
            o = (pts[i, 0] * nrm[j, 0] + pts[i, 1] * nrm[j, 1]) - cn
            off[j, i] = o
            if a >= 0.15 * L[j] and a <= 0.85 * L[j] and abs(o) <= reach:
                sel[j, i] = True
                cnt[j] += 1
                f = int(math.floor(o))
                gmin, gmax = min(gmin, f), max(gmax, f)
    if cnt.max() < 8:
        return rects.copy(), np.zeros(M, np.bool_)
    nb = gmax - gmin + 1
    P0 = np.zeros((S4, 2))
    D = np.zeros((S4, 2))
    cos8 = math.cos(math.radians(8))
    hist = np.zeros(nb)
    for j in range(S4):
        P0[j, 0], P0[j, 1], D[j, 0], D[j, 1] = c[j, 0], c[j, 1], e[j, 0], e[j, 1]
        if cnt[j] < 8:
            continue
        hist[:] = 0.0
        for i in range(N):
            if sel[j, i]:
                hist[int(math.floor(off[j, i])) - gmin] += 1.0
        need = snap_support * 0.7 * L[j]
        t0 = 0.0
        found = False
        for b in range(nb - 1, -1, -1):  # the outermost strong parallel edge
            sm = hist[b] + (hist[b - 1] if b > 0 else 0.0) + (hist[b + 1] if b + 1 < nb else 0.0)
            if sm < need:
                continue
            if b > 0 and sm < hist[b - 1] + hist[b] + (hist[b - 2] if b > 1 else 0.0):
                continue
            if b + 1 < nb and sm < hist[b] + hist[b + 1] + (hist[b + 2] if b + 2 < nb else 0.0):
                continue
            t0 = gmin + b + 0.5
            found = True
            break
        if not found:
            continue
        mx = my = fmx = fmy = 0.0
        dx_, dy_, fdx, fdy = 1.0, 0.0, 1.0, 0.0
        ok = False
        for it in range(2):  # total least squares, then again without the points more than 1 px off
            n = 0
            sx = sy = sxx = syy = sxy = 0.0
            for i in range(N):
                if not sel[j, i] or abs(off[j, i] - t0) > band:
                    continue
                x, y = pts[i, 0], pts[i, 1]
                if it == 1 and abs((x - mx) * -dy_ + (y - my) * dx_) > 1.0:
                    continue
                n += 1
                sx += x
                sy += y
                sxx += x * x
                syy += y * y
                sxy += x * y
            if it == 0:
                if n < 8:
                    break
                ok = True
            elif n < 8:
                break
            nn = max(n, 1)
            mx, my = sx / nn, sy / nn
            vxx, vyy, vxy = sxx / nn - mx * mx, syy / nn - my * my, sxy / nn - mx * my
            th = 0.5 * math.atan2(2 * vxy, vxx - vyy)
            dx_, dy_ = math.cos(th), math.sin(th)
            fmx, fmy, fdx, fdy = mx, my, dx_, dy_
        if ok and abs(fdx * e[j, 0] + fdy * e[j, 1]) >= cos8:
            P0[j, 0], P0[j, 1], D[j, 0], D[j, 1] = fmx, fmy, fdx, fdy
    out = rects.copy()
    moved = np.zeros(M, np.bool_)
    for k in range(M):
        good = True
        crn = np.zeros((4, 2))
        for q in range(4):
            j = 4 * k + q
            jp = j - 1 if q > 0 else j + 3
            if L[j] < 4:
                good = False
            cross = D[jp, 0] * D[j, 1] - D[jp, 1] * D[j, 0]
            if abs(cross) < 1e-9:
                good = False
                break
            wx, wy = P0[j, 0] - P0[jp, 0], P0[j, 1] - P0[jp, 1]
            s_ = (wx * D[j, 1] - wy * D[j, 0]) / cross
            crn[q, 0], crn[q, 1] = P0[jp, 0] + s_ * D[jp, 0], P0[jp, 1] + s_ * D[jp, 1]
        if good:
            out[k] = crn
            moved[k] = True
    return out, moved


def _fit_lines(feat: np.ndarray, w: np.ndarray):
    """Total least-squares lines through K weighted point sets at once: feat (N, 5) columns x, y,
    x^2, y^2, xy of N points; w (K, N) 0/1 weights -> (K, 2) centroids, (K, 2) unit directions and
    (K,) point counts."""
    S = w @ feat
    n = w.sum(axis=1)
    nn = np.maximum(n, 1)
    mx, my = S[:, 0] / nn, S[:, 1] / nn
    sxx, syy, sxy = S[:, 2] / nn - mx * mx, S[:, 3] / nn - my * my, S[:, 4] / nn - mx * my
    th = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    return np.stack([mx, my], 1), np.stack([np.cos(th), np.sin(th)], 1), n


def snap_sides_np(pts, rects, snap_frac, snap_support, band):
    """numpy form of `snap_sides`."""
    M = len(rects)
    c = rects.reshape(4 * M, 2)  # side j runs from corner j to corner j+1
    nxt = np.arange(4 * M) + 1
    nxt[3::4] -= 4
    e = c[nxt] - c
    L = np.hypot(e[:, 0], e[:, 1])
    e = e / np.maximum(L, 1e-9)[:, None]
    nrm = np.stack([-e[:, 1], e[:, 0]], axis=1)
    ctr = np.repeat(c.reshape(M, 4, 2).mean(axis=1), 4, axis=0)
    flip = np.einsum("ij,ij->i", nrm, c - ctr) < 0
    nrm[flip] = -nrm[flip]
    reach = snap_frac * L[nxt]  # the other side's length
    along = pts @ e.T - np.einsum("ij,ij->i", c, e)  # (N, 4M)
    off = pts @ nrm.T - np.einsum("ij,ij->i", c, nrm)
    sel = (along >= 0.15 * L) & (along <= 0.85 * L) & (np.abs(off) <= reach)
    cnt = np.count_nonzero(sel, axis=0)
    if cnt.max() < 8:
        return rects.copy(), np.zeros(M, np.bool_)
    # 1-px offset histograms of all sides on one integer grid (zero bins outside each side's range)
    fo = np.floor(off)
    fs = fo[sel]
    g0 = int(fs.min())
    nb = int(fs.max()) - g0 + 1
    idx = (fo - g0).astype(np.intp) + np.arange(4 * M) * nb
    hist = np.bincount(idx[sel], minlength=4 * M * nb).reshape(4 * M, nb).astype(np.float64)
    sm = hist.copy()
    sm[:, 1:] += hist[:, :-1]
    sm[:, :-1] += hist[:, 1:]
    pk = sm >= (snap_support * 0.7 * L)[:, None]
    pk[:, 1:] &= sm[:, 1:] >= sm[:, :-1]
    pk[:, :-1] &= sm[:, :-1] >= sm[:, 1:]
    has = pk.any(axis=1) & (cnt >= 8)
    t0 = g0 + (nb - 1 - np.argmax(pk[:, ::-1], axis=1)) + 0.5  # the outermost strong parallel edge
    near = sel & (np.abs(off - t0) <= band) & has
    x, y = pts[:, 0], pts[:, 1]
    feat = np.stack([x, y, x * x, y * y, x * y], axis=1)
    m, d, n = _fit_lines(feat, near.T.astype(np.float64))
    r = np.abs((pts[:, 0:1] - m[:, 0]) * -d[:, 1] + (pts[:, 1:2] - m[:, 1]) * d[:, 0])  # (N, 4M)
    m2, d2, n2 = _fit_lines(feat, (near & (r <= 1.0)).T.astype(np.float64))
    again = n2 >= 8
    m[again], d[again] = m2[again], d2[again]
    ok = (n >= 8) & (np.abs(np.einsum("ij,ij->i", d, e)) >= math.cos(math.radians(8)))
    P0 = np.where(ok[:, None], m, c)
    D = np.where(ok[:, None], d, e)
    # corner j is where side j - 1 meets side j
    prv = np.arange(4 * M) - 1
    prv[0::4] += 4
    P1, D1 = P0[prv], D[prv]
    cross = D1[:, 0] * D[:, 1] - D1[:, 1] * D[:, 0]
    bad = np.abs(cross) < 1e-9
    w = P0 - P1
    s_ = (w[:, 0] * D[:, 1] - w[:, 1] * D[:, 0]) / np.where(bad, 1.0, cross)
    corners = (P1 + s_[:, None] * D1).reshape(M, 4, 2)
    moved = ~((L.reshape(M, 4).min(axis=1) < 4) | bad.reshape(M, 4).any(axis=1))
    return np.where(moved[:, None, None], corners, rects), moved


snap_sides = _pick(snap_sides_np, snap_sides_loop)


# ---------------------------------------------------------------- square corners


@_loop
def segment_intersections_loop(lines, angle_tol_deg, reach):
    """Intersections of the pairs of (N, 4) segments x1, y1, x2, y2 that cross at 90 +- angle_tol_deg
    and lie within `reach` px of both segments (beyond a segment's ends counts): (K, 2), pairs in
    order i < j. Zero-length segments are skipped."""
    N = lines.shape[0]
    px = np.empty(N)
    py = np.empty(N)
    dx = np.empty(N)
    dy = np.empty(N)
    ln = np.empty(N)
    ang = np.empty(N)
    n = 0
    for k in range(N):
        ddx, ddy = lines[k, 2] - lines[k, 0], lines[k, 3] - lines[k, 1]
        L = math.hypot(ddx, ddy)
        if L > 0:
            px[n], py[n], dx[n], dy[n], ln[n] = lines[k, 0], lines[k, 1], ddx, ddy, L
            ang[n] = math.degrees(math.atan2(ddy, ddx)) % 180.0
            n += 1
    out = np.empty((n * (n - 1) // 2 if n > 1 else 0, 2))
    m = 0
    for i in range(n):
        for j in range(i + 1, n):
            if abs(((ang[i] - ang[j]) % 180.0) - 90.0) > angle_tol_deg:
                continue
            cross = dx[i] * dy[j] - dy[i] * dx[j]
            wx, wy = px[j] - px[i], py[j] - py[i]
            s_ = (wx * dy[j] - wy * dx[j]) / cross
            t_ = (wx * dy[i] - wy * dx[i]) / cross
            if max(0.0, max(-s_, s_ - 1)) * ln[i] <= reach and max(0.0, max(-t_, t_ - 1)) * ln[j] <= reach:
                out[m, 0], out[m, 1] = px[i] + s_ * dx[i], py[i] + s_ * dy[i]
                m += 1
    return out[:m]


_PAIRS: dict = {}


def segment_intersections_np(lines, angle_tol_deg, reach):
    """numpy form of `segment_intersections`."""
    if len(lines) < 2:
        return np.zeros((0, 2))
    p = lines[:, :2]
    d = lines[:, 2:] - lines[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 0
    p, d, length = p[keep], d[keep], length[keep]
    ang = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180.0
    if len(p) not in _PAIRS:
        _PAIRS[len(p)] = np.triu_indices(len(p), k=1)
    i, j = _PAIRS[len(p)]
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


segment_intersections = _pick(segment_intersections_np, segment_intersections_loop)


# ---------------------------------------------------------------- centroid network input


@_loop
def centroid_maps_loop(c, k):
    """The centroid network's input maps from an S0 x S1 x C crop (uint8, C = 1 or 3).

    The channel mean; the colour distance (Euclidean over the channels) to the
    per-channel median of the ring `k` pixels wide along the border; the
    chroma (max - min channel). Each map standardised as (map - mean) /
    (std + 4) (population std; + 4: a flat map stays near zero). Returns
    (3, S0, S1) float32.
    """
    S0, S1, C = c.shape
    bg = np.empty(C)
    for ch in range(C):
        # The ring's median from a histogram of its 256 levels (6x faster than a sort); the same
        # number as np.median: the middle value, or the mean of the two middle ones.
        h = np.zeros(256, np.int64)
        n = 0
        for i in range(S0):
            for j in range(S1):
                if i < k or i >= S0 - k or j < k or j >= S1 - k:
                    h[c[i, j, ch]] += 1
                    n += 1
        lo_rank, hi_rank = (n - 1) // 2, n // 2
        acc, lo_v, hi_v = 0, -1, -1
        for v in range(256):
            acc += h[v]
            if lo_v < 0 and acc > lo_rank:
                lo_v = v
            if acc > hi_rank:
                hi_v = v
                break
        bg[ch] = (lo_v + hi_v) / 2.0
    m = np.empty((3, S0, S1))
    for i in range(S0):
        for j in range(S1):
            tot, dist, hi, lo = 0.0, 0.0, -1.0, 1e9
            for ch in range(C):
                v = float(c[i, j, ch])
                tot += v
                e = v - bg[ch]
                dist += e * e
                hi = max(hi, v)
                lo = min(lo, v)
            m[0, i, j] = tot / C
            m[1, i, j] = math.sqrt(dist)
            m[2, i, j] = hi - lo
    out = np.empty((3, S0, S1), np.float32)
    for q in range(3):
        mean = m[q].mean()
        var = 0.0
        for i in range(S0):
            for j in range(S1):
                var += (m[q, i, j] - mean) ** 2
        sd = math.sqrt(var / (S0 * S1)) + 4.0
        for i in range(S0):
            for j in range(S1):
                out[q, i, j] = (m[q, i, j] - mean) / sd
    return out


def centroid_maps_np(c, k):
    c = c.astype(np.float64)
    ring = np.ones(c.shape[:2], bool)
    ring[k : c.shape[0] - k, k : c.shape[1] - k] = False
    bg = np.median(c[ring], axis=0)
    m = np.stack([c.mean(axis=2), np.sqrt(((c - bg) ** 2).sum(axis=2)), c.max(axis=2) - c.min(axis=2)])
    mean = m.mean(axis=(1, 2), keepdims=True)
    return ((m - mean) / (m.std(axis=(1, 2), keepdims=True) + 4.0)).astype(np.float32)


centroid_maps = _pick(centroid_maps_np, centroid_maps_loop)


# ---------------------------------------------------------------- area resize


@_loop
def _area_tab(ssize, dsize):
    """OpenCV's INTER_AREA weights along one axis (computeResizeAreaTab) for dsize <= ssize: per output
    index up to ceil(ssize / dsize) + 1 source indices and their weights (zero-padded, summing to 1)."""
    scale = ssize / dsize
    K = int(math.ceil(scale)) + 1
    idx = np.zeros((dsize, K), np.int64)
    wt = np.zeros((dsize, K), np.float32)
    for d in range(dsize):
        f1 = d * scale
        f2 = f1 + scale
        cell = min(scale, ssize - f1)
        s1 = min(int(math.ceil(f1)), ssize)
        s2 = min(int(math.floor(f2)), ssize)
        k = 0
        if s1 - f1 > 1e-3:
            idx[d, k] = s1 - 1
            wt[d, k] = (s1 - f1) / cell
            k += 1
        for s in range(s1, s2):
            idx[d, k] = s
            wt[d, k] = 1.0 / cell
            k += 1
        if f2 - s2 > 1e-3 and s2 < ssize:
            idx[d, k] = s2
            wt[d, k] = min(min(f2 - s2, 1.0), cell) / cell
            k += 1
        for j in range(k, K):
            idx[d, j] = idx[d, 0]
    return idx, wt


@_loop
def area_resize_loop(rows, ch, nw, nh):
    """Area downscaling (cv2.INTER_AREA) of an H x W image with `ch` interleaved uint8 channels, given
    as its (H, W * ch) rows, to nw x nh (nw <= W, nh <= H); returns (nh, nw * ch) uint8.

    Separable: each output row is first the weighted sum of its source rows (contiguous, vectorised),
    then each output pixel the weighted sum of that row's source pixels. Within one grey level of
    OpenCV's (float32 sums in another order round differently at .5), 2-4x faster on work crops:
    OpenCV's non-integer area path is a generic loop."""
    h = rows.shape[0]
    w = rows.shape[1] // ch
    yi, yw = _area_tab(h, nh)
    xi, xw = _area_tab(w, nw)
    K = yi.shape[1]
    L = xi.shape[1]
    n = w * ch
    row = np.empty(n, np.float32)
    acc = np.empty(ch, np.float32)
    out = np.empty((nh, nw * ch), np.uint8)
    for r in range(nh):
        src = rows[_ix(yi[r, 0])]
        w0 = yw[r, 0]
        for i in range(n):
            row[i] = w0 * np.float32(src[i])
        for k in range(1, K):
            wk = yw[r, k]
            if wk != 0.0:
                src = rows[_ix(yi[r, k])]
                for i in range(n):
                    row[i] += wk * np.float32(src[i])
        if ch == 3:  # unrolled: independent sums
            for j in range(nw):
                a0 = a1 = a2 = np.float32(0.0)
                for m in range(L):
                    o = xi[j, m] * 3
                    wm = xw[j, m]
                    a0 += wm * row[_ix(o)]
                    a1 += wm * row[_ix(o + 1)]
                    a2 += wm * row[_ix(o + 2)]
                out[r, 3 * j] = np.uint8(min(round(a0), 255.0))
                out[r, 3 * j + 1] = np.uint8(min(round(a1), 255.0))
                out[r, 3 * j + 2] = np.uint8(min(round(a2), 255.0))
        elif ch == 1:
            for j in range(nw):
                a0 = np.float32(0.0)
                for m in range(L):
                    a0 += xw[j, m] * row[_ix(xi[j, m])]
                out[r, j] = np.uint8(min(round(a0), 255.0))
        else:
            for j in range(nw):
                acc[:] = 0.0
                for m in range(L):
                    o = xi[j, m] * ch
                    wm = xw[j, m]
                    for c in range(ch):
                        acc[c] += wm * row[o + c]
                for c in range(ch):
                    out[r, ch * j + c] = np.uint8(min(round(acc[c]), 255.0))
    return out


def area_resize_np(rows, ch, nw, nh):
    """numpy / OpenCV form of `area_resize`."""
    img = rows.reshape(rows.shape[0], -1, ch) if ch > 1 else rows
    return cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA).reshape(nh, nw * ch)


area_resize = _pick(area_resize_np, area_resize_loop)


def resize_area(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """cv2.resize(img, size, interpolation=cv2.INTER_AREA) for HxW or HxWxC uint8 images whose pixels
    are contiguous (rows may keep a larger image's stride), by `area_resize` when both axes shrink;
    anything else (upscaling, other types or layouts) goes to OpenCV."""
    nw, nh = int(size[0]), int(size[1])
    h, w = img.shape[:2]
    ch = img.shape[2] if img.ndim == 3 else 1
    if (img.dtype != np.uint8 or img.ndim not in (2, 3) or not (0 < nw <= w and 0 < nh <= h)
            or img.strides[-1] != 1 or (img.ndim == 3 and img.strides[1] != ch)):  # fmt: skip
        return cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
    out = area_resize(img.reshape(h, w * ch), ch, nw, nh)
    return out.reshape(nh, nw, ch) if img.ndim == 3 else out


# ---------------------------------------------------------------- top-surface depth


@_loop
def near_surface_loop(win, sel, percentile, tol):
    """The top surface's depth in an integer depth window (0 = hole): over the valid pixels (> 0; where
    `sel` is True, or all pixels when `sel` is empty), anchor = the k-th smallest with k =
    round(percentile / 100 * (n - 1)), then the median of the values closer than `tol` to it (the
    anchor when none is). Returns (depth in the window's units, n); NaN when n is 0."""
    H, W = win.shape
    every = sel.shape[0] == 0
    n = 0
    lo, hi = np.int64(0), np.int64(-1)
    for y in range(H):
        for x in range(W):
            if every or sel[y, x]:
                v = np.int64(win[y, x])
                if v > 0:
                    if n == 0 or v < lo:
                        lo = v
                    if n == 0 or v > hi:
                        hi = v
                    n += 1
    if n == 0:
        return np.nan, 0
    k = min(max(int(round(percentile / 100.0 * (n - 1))), 0), n - 1)
    if hi - lo < 4096:
        # A depth window spans a few hundred units: the order statistics from a histogram of its values
        # (the same numbers as the partitions below, at a third of the cost on an outline's window).
        hist = np.zeros(hi - lo + 1, np.int64)
        for y in range(H):
            for x in range(W):
                if every or sel[y, x]:
                    v = np.int64(win[y, x])
                    if v > 0:
                        hist[v - lo] += 1
        acc = 0
        a = 0
        for b in range(hist.shape[0]):
            acc += hist[b]
            if acc > k:
                a = b
                break
        anchor = float(lo + a)
        c = 0
        for b in range(hist.shape[0]):  # the values closer than tol to the anchor: a run of bins
            if abs(float(lo + b) - anchor) < tol:
                c += hist[b]
        if c == 0:
            return anchor, n
        h = c // 2  # the h-th smallest of them (and the (h-1)-th for an even count)
        acc = 0
        q_prev, q_h = -1.0, -1.0
        for b in range(hist.shape[0]):
            if not abs(float(lo + b) - anchor) < tol:
                continue
            cnt = hist[b]
            if cnt == 0:
                continue
            if q_prev < 0 and acc + cnt > h - 1 and h >= 1:
                q_prev = float(lo + b)
            if acc + cnt > h:
                q_h = float(lo + b)
                break
            acc += cnt
        if c % 2:
            return q_h, n
        return (q_h + q_prev) / 2.0, n
    buf = np.empty(n, np.float64)
    n = 0
    for y in range(H):
        for x in range(W):
            if every or sel[y, x]:
                v = win[y, x]
                if v > 0:
                    buf[n] = v
                    n += 1
    m = buf[:n]
    anchor = np.partition(m, k)[k]
    c = 0
    for i in range(n):
        if abs(m[i] - anchor) < tol:
            buf[c] = m[i]  # c <= i: overwrites only values already read
            c += 1
    if c == 0:
        return anchor, n
    near = buf[:c]
    h = c // 2
    if c % 2:
        return np.partition(near, h)[h], n
    q = np.partition(near, h)
    return (q[h] + q[:h].max()) / 2.0, n


def near_surface_np(win, sel, percentile, tol):
    """numpy form of `near_surface`."""
    vals = win.ravel() if sel.shape[0] == 0 else win[sel]
    m = vals[vals > 0]
    n = m.size
    if n == 0:
        return np.nan, 0
    k = min(max(int(round(percentile / 100.0 * (n - 1))), 0), n - 1)
    anchor = float(np.partition(m, k)[k])
    near = m[np.abs(m - anchor) < tol]
    if not near.size:
        return anchor, n
    h = near.size // 2
    if near.size % 2:
        return float(np.partition(near, h)[h]), n
    q = np.partition(near, (h - 1, h))
    return (float(q[h - 1]) + float(q[h])) / 2.0, n


near_surface = _pick(near_surface_np, near_surface_loop)


NAMES = (
    "outline_support", "polylines_samples", "box_misfit", "outline_scores", "contour_scores", "circle_scores", "rect_scores", "points_in_box", "radial_peaks",
    "circle_candidates", "circle_refine",
    "ellipse_samples", "ellipse_scores", "ellipse_band", "ellipse_scale_hist", "scale_peaks", "second_moments", "ellipse_direct", "strongest_channel", "canny_pair", "nonzero_points",
    "colour_mask", "otsu_contrast", "otsu_mask", "snap_sides", "segment_intersections", "centroid_maps",
    "area_resize", "near_surface",
)  # fmt: skip
"""The kernels: each is `<name>_loop` when COMPILED, else `<name>_np` (tests and the bench swap them by name)."""
