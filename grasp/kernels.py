"""Inner loops of grasp extraction, compiled with numba when it is installed.

A crop is small (at most `work_px` on a side), so the numpy forms of these
steps spend their time in the fixed cost of each array operation, not in
arithmetic: outline sampling, support scoring and the radial profiles are a
few dozen numpy calls each, per candidate batch. Each step is written twice:
a numpy form (`*_np`, what runs with numpy and OpenCV only) and a loop form
that numba compiles (`edgegrasp[fast]`). The public names are the compiled
loops when numba imports, else the numpy forms; both give the same numbers
(tests/grasp/test_kernels.py compares them). EDGEGRASP_NO_NUMBA=1 forces the
numpy forms (for comparing speed).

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


def _loop(fn):
    """The loop form: compiled when numba is present; its plain Python form stays as `fn.py_func`."""
    if _njit is None:
        fn.py_func = fn
        return fn
    return _njit(cache=True, nogil=True)(fn)


# ---------------------------------------------------------------- numpy forms


def outline_support_np(near, dx, dy, pts, normals, cos_min):
    """numpy form of `outline_support`: cv2.remap of the near map and of the unit gradient."""
    gx, gy = dx.astype(np.float32), dy.astype(np.float32)
    mag = cv2.magnitude(gx, gy)
    mag += 1e-6
    k = (near > 0).astype(np.float32) / mag
    g = cv2.remap(cv2.merge([gx * k, gy * k]), pts.astype(np.float32), None, cv2.INTER_NEAREST,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)  # fmt: skip
    dot = (g * normals).sum(axis=-1)
    return np.count_nonzero(np.abs(dot) >= cos_min, axis=-1) / max(pts.shape[1], 1)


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


def radial_profiles_np(pts, centres, rmin, rmax, r0, nb):
    """numpy form of `radial_profiles`."""
    C = len(centres)
    d = np.hypot(pts[:, 0] - centres[:, :1], pts[:, 1] - centres[:, 1:])  # (C, N)
    ok = (d >= rmin) & (d < rmax)
    idx = (d - r0).astype(np.intp) + np.arange(C)[:, None] * nb
    return np.bincount(idx[ok], minlength=C * nb).reshape(C, nb).astype(np.float64)


def strongest_channel_np(dx3, dy3):
    """numpy form of `strongest_channel` (cv2.magnitude per channel, the first channel on ties)."""
    bx, by = dx3[..., 0].copy(), dy3[..., 0].copy()
    best = cv2.magnitude(bx.astype(np.float32), by.astype(np.float32))
    for c in range(1, dx3.shape[2]):
        x, y = np.ascontiguousarray(dx3[..., c]), np.ascontiguousarray(dy3[..., c])
        m = cv2.magnitude(x.astype(np.float32), y.astype(np.float32))
        sel = cv2.compare(m, best, cv2.CMP_GT)
        bx, by = cv2.copyTo(x, sel, bx), cv2.copyTo(y, sel, by)
        best = cv2.max(best, m)
    return bx, by


# ---------------------------------------------------------------- loop forms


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
            ix = int(np.rint(pts[m, k, 0]))
            iy = int(np.rint(pts[m, k, 1]))
            if ix < 0 or iy < 0 or ix >= W or iy >= H or near[iy, ix] == 0:
                continue
            gx = np.float32(dx[iy, ix])
            gy = np.float32(dy[iy, ix])
            mag = np.float32(math.sqrt(gx * gx + gy * gy)) + np.float32(1e-6)
            ux, uy = gx / mag, gy / mag
            dot = ux * normals[mn, k, 0] + uy * normals[mn, k, 1]
            if abs(dot) >= cos_min:
                cnt += 1
        out[m] = cnt / K
    return out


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


@_loop
def radial_profiles_loop(pts, centres, rmin, rmax, r0, nb):
    """Histogram of the distances in [rmin, rmax) of (N, 2) edge points from each of (C, 2) centres:
    (C, nb) counts in 1-px bins starting at the integer r0 <= rmin."""
    C = centres.shape[0]
    hist = np.zeros((C, nb))
    for c in range(C):
        cx, cy = centres[c, 0], centres[c, 1]
        for i in range(pts.shape[0]):
            d = math.hypot(pts[i, 0] - cx, pts[i, 1] - cy)
            if d >= rmin and d < rmax:
                hist[c, int(d - r0)] += 1.0
    return hist


@_loop
def strongest_channel_loop(dx3, dy3):
    """Per pixel, the (dx, dy) of the channel whose gradient is largest (the first on ties), from
    HxWxC int16 per-channel gradients: what OpenCV's Canny takes on a colour image. Squared
    magnitudes are compared as integers: for Sobel-3 on 8-bit images (magnitude < 1443) that orders
    exactly as cv2.magnitude's float32 values do."""
    H, W, C = dx3.shape
    dx = np.empty((H, W), np.int16)
    dy = np.empty((H, W), np.int16)
    for y in range(H):
        for x in range(W):
            bx, by = np.int32(dx3[y, x, 0]), np.int32(dy3[y, x, 0])
            best = bx * bx + by * by
            for c in range(1, C):
                gx, gy = np.int32(dx3[y, x, c]), np.int32(dy3[y, x, c])
                m = gx * gx + gy * gy
                if m > best:
                    best, bx, by = m, gx, gy
            dx[y, x] = bx
            dy[y, x] = by
    return dx, dy


if COMPILED:
    outline_support, polylines_samples = outline_support_loop, polylines_samples_loop
    radial_profiles, strongest_channel = radial_profiles_loop, strongest_channel_loop
else:
    outline_support, polylines_samples = outline_support_np, polylines_samples_np
    radial_profiles, strongest_channel = radial_profiles_np, strongest_channel_np
