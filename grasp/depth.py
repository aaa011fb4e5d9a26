"""Depth at a grasp point: a robust median over a small window.

Depth images are either uint16 (or any integer type) in depth units, scaled
by `camera.depth_scale` metres per unit (0.001 = millimetres; 0 = hole), or
float in metres (0, negative and non-finite = hole).
"""

from __future__ import annotations

import numpy as np

from edgegrasp.grasp import kernels
from edgegrasp.grasp.params import GraspParams

_EVERY = np.zeros((0, 0), bool)  # near_surface's "every pixel of the window"


def _frame(depth: np.ndarray | None) -> tuple[np.ndarray | None, str | None]:
    """The depth frame as HxW, or (None, why not); a missing frame is not an error."""
    if depth is None:
        return None, None
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        return None, f"depth: frame has shape {d.shape}, expected HxW"
    return d, None

def depth_to_metres(values: np.ndarray, depth_scale: float = 0.001) -> np.ndarray:
    """Depth values (integer units or float metres) -> float64 metres with holes as NaN."""
    a = np.asarray(values)
    if np.issubdtype(a.dtype, np.integer):
        m = a.astype(np.float64) * float(depth_scale)
    else:
        m = a.astype(np.float64)
    m[~np.isfinite(m) | (m <= 0)] = np.nan
    return m


def depth_at(
    depth: np.ndarray | None,
    u: float,
    v: float,
    depth_scale: float = 0.001,
    params: GraspParams | None = None,
) -> tuple[float | None, str | None]:
    """Robust depth in metres at pixel (u, v), and a note when there is none.

    Takes the window of side `params.depth_window_px` centred on the pixel
    (clipped to the image), drops holes, takes the median, drops pixels
    farther than k * 1.4826 * MAD (at least `depth_outlier_min_m`) from it
    and returns the median of the rest. Returns (None, note) for a missing
    frame, a point outside the frame, or a window with too few valid pixels.
    """
    p = params or GraspParams()
    d, note = _frame(depth)
    if d is None:
        return None, note
    if not (np.isfinite(u) and np.isfinite(v)):
        return None, "depth: grasp point is not finite"
    h, w = d.shape
    iu, iv = int(round(u)), int(round(v))
    if not (0 <= iu < w and 0 <= iv < h):
        return None, "depth: grasp point outside the depth frame"
    r = max(0, int(p.depth_window_px) // 2)
    win = depth_to_metres(d[max(0, iv - r) : iv + r + 1, max(0, iu - r) : iu + r + 1], depth_scale).ravel()
    win = win[np.isfinite(win)]
    if win.size < max(1, p.depth_min_valid):
        return None, "depth: no valid depth at the grasp point (holes)"
    med = float(np.median(win))
    mad = float(np.median(np.abs(win - med)))
    tol = max(p.depth_outlier_mad_k * 1.4826 * mad, p.depth_outlier_min_m)
    inl = win[np.abs(win - med) <= tol]
    return float(np.median(inl)) if inl.size else med, None


def top_surface_depth(
    depth: np.ndarray | None,
    region: np.ndarray,
    origin: tuple[int, int] = (0, 0),
    depth_scale: float = 0.001,
    params: GraspParams | None = None,
) -> tuple[float | None, str | None]:
    """Depth in metres of the nearest surface (the dish's top) in a region of the depth frame.

    region: a boolean mask whose [0, 0] is depth pixel `origin` (x, y), or an
    int (x0, y0, x1, y1) window. The estimate is robust to holes, to the
    farther surfaces that share the region (the table beside a rim, the well
    floor inside it) and to a few too-near outliers: anchor = the
    `depth_near_percentile` percentile of the valid depths, then the median
    of the depths closer than `depth_near_tol_m` to the anchor.
    """
    p = params or GraspParams()
    d, note = _frame(depth)
    if d is None:
        return None, note
    H, W = d.shape
    reg = np.asarray(region)
    if reg.dtype == bool:
        x0, y0 = int(origin[0]), int(origin[1])
        x1, y1 = x0 + reg.shape[1], y0 + reg.shape[0]
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if cx1 <= cx0 or cy1 <= cy0:
            return None, "depth: grasp region outside the depth frame"
        sel = reg[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
    else:
        x0, y0, x1, y1 = (int(v) for v in reg.reshape(4).tolist())  # Python numbers: int() of numpy scalars is slow
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
        if cx1 <= cx0 or cy1 <= cy0:
            return None, "depth: grasp point outside the depth frame"
        sel = _EVERY
    win = d[cy0:cy1, cx0:cx1]
    if win.dtype.kind in "iu" and depth_scale > 0:
        # integer depth units: order statistics of the valid raw values (no float copy of the frame)
        z, n = kernels.near_surface(win, sel, float(p.depth_near_percentile), p.depth_near_tol_m / float(depth_scale))
        unit = float(depth_scale)
    else:
        # float metres: holes become NaN, which the statistic's "> 0" drops
        z, n = kernels.near_surface_np(depth_to_metres(win, depth_scale), sel, float(p.depth_near_percentile),
                                       p.depth_near_tol_m)
        unit = 1.0
    if n < max(1, p.depth_min_valid):
        return None, "depth: no valid depth at the grasp point (holes)"
    return float(z) * unit, None
