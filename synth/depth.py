"""A stereo depth-camera model (Intel RealSense D435-like) applied to exact depth.

Documented choices (metres unless stated):
    * Axial noise: the D435's RMS depth error is Z^2 * subpixel / (f * B) with
      baseline B = 50 mm, f ~ 430 px (848x480 IR) and a subpixel accuracy of
      ~0.08: sigma(Z) = SIGMA_COEF * Z^2, SIGMA_COEF = 0.0037 /m -> 1.3 mm at
      0.6 m, 2.4 mm at 0.8 m. Two thirds of the variance is per-pixel, one
      third a smooth low-frequency "waviness" (the D435's typical ripple).
    * Quantised to whole millimetres (uint16, depth_scale 0.001).
    * Occlusion holes: the left imager is the reference, so a band left of
      every raised edge is seen by one imager only: a pixel x is invalid when
      some pixel x + k (k = 1..K) has a disparity larger by >= k
      (disparity = f_rgb * B / Z in colour-image pixels; 3..5 px for a bowl).
    * Edge holes: pixels at depth steps > 6 mm/px drop out with probability 0.4
      (flying pixels are removed by the camera's own filters: they read 0).
    * Specular spots (the renderer's highlight map > 0.35) read 0; glass reads
      0 where the renderer flags it.
    * Sparse random dropouts (0.05..0.4 %) and a few small blobs.
"""

from __future__ import annotations

import cv2
import numpy as np

from edgegrasp.synth.textures import smooth_noise

BASELINE_M = 0.050
SIGMA_COEF = 0.0037
EDGE_STEP_M = 0.006
MAX_SHIFT_PX = 12


def depth_sigma_m(z_m: np.ndarray | float) -> np.ndarray | float:
    """The modelled 1-sigma axial noise at distance Z (metres)."""
    return SIGMA_COEF * np.asarray(z_m) ** 2


def stereo_depth(z_true: np.ndarray, fx: float, rng: np.random.Generator, *, specular: np.ndarray | None = None,
                 holes: np.ndarray | None = None, clean: bool = False) -> np.ndarray:
    """Exact Z (metres, float) -> uint16 millimetres with D435-like noise and holes."""
    h, w = z_true.shape
    if clean:
        return np.clip(np.round(z_true * 1000.0), 0, 65535).astype(np.uint16)
    sigma = depth_sigma_m(z_true).astype(np.float32)
    noise = (0.82 * rng.standard_normal((h, w), dtype=np.float32) + 0.57 * smooth_noise(rng, h, w, 10)) * sigma
    z = z_true.astype(np.float32) + noise
    invalid = np.zeros((h, w), bool)
    # occlusion band left of raised edges
    disp = (fx * BASELINE_M / np.maximum(z_true, 1e-3)).astype(np.float32)
    kmax = int(min(MAX_SHIFT_PX, np.floor(float(disp.max() - disp.min()))))
    for k in range(1, kmax + 1):
        invalid[:, :-k] |= (disp[:, k:] - disp[:, :-k]) >= k
    # depth-edge dropouts
    gy = np.abs(np.diff(z_true, axis=0, prepend=z_true[:1]))
    gx = np.abs(np.diff(z_true, axis=1, prepend=z_true[:, :1]))
    edges = np.maximum(gx, gy) > EDGE_STEP_M
    edges = cv2.dilate(edges.astype(np.uint8), np.ones((2, 2), np.uint8)).astype(bool)
    invalid |= edges & (rng.random((h, w), dtype=np.float32) < 0.4)
    if specular is not None:
        invalid |= specular > 0.35
    if holes is not None:
        invalid |= holes
    # sparse dropouts and a few blobs
    invalid |= rng.random((h, w), dtype=np.float32) < rng.uniform(0.0005, 0.004)
    blob = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(0, 5))):
        cv2.circle(blob, (int(rng.integers(w)), int(rng.integers(h))), int(rng.integers(1, 4)), 1, -1)
    invalid |= blob.astype(bool)
    mm = np.clip(np.round(z * 1000.0), 1, 65535).astype(np.uint16)
    mm[invalid] = 0
    return mm
