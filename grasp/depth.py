"""Depth at a grasp point: a robust median over a small window.

Depth images are either uint16 (or any integer type) in depth units, scaled
by `camera.depth_scale` metres per unit (0.001 = millimetres; 0 = hole), or
float in metres (0, negative and non-finite = hole).
"""

from __future__ import annotations

import numpy as np

from edgegrasp.grasp.params import GraspParams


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
    if depth is None:
        return None, None
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        return None, f"depth: frame has shape {d.shape}, expected HxW"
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
