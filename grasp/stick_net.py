"""A network that places a chopstick pair's grasp point from a full-resolution strip along the pair.

Why: a pair's grasp point (its hull centroid) lies up to a twentieth of its
length from the middle toward the thick end, so it depends on 1-3 px of taper
that the box refiner's 64 px crop of the whole box no longer shows, and on both
ends of the pair, which the detector's box often misses. Tracing the sticks
with edges or colour was tried three times (`docs/grasp-notes.md`, "Sticks
traced past the box"): table patterns, wood grain and the dishes the sticks
lie across led every tracer astray. A network trained on generated pairs, with
the generator's exact centroid, reads the same strip without being told which
edges are the sticks.

Input (`strip_maps`): the axis through the current grasp point along the pair
(perpendicular to the fit's yaw, the closing direction), from `T_MARGIN` of
the box's extent along it before the box to as far after it, and `S_HALF` of
that extent to either side, resampled to `STRIP_HW` (rows across the pair,
columns along it; about 1.5 px a column and 1.2 px a row for a 160 px pair) and
turned into the three channel-order-free maps of the other crop networks
(`kernels.centroid_maps`). Output: the centroid in the strip, (-1, -1) .. (1, 1)
corner to corner: along the axis, then across it.

`StickNet.point` averages the answers for the strip and its half turn (mirrored
along and across; `GraspParams.irregular_stick_mirrors`), turned back, in one
batch. `extract_grasp` asks it for irregular dishes of the detector classes in
`GraspParams.irregular_stick_classes` whose fitted outline is at most
`irregular_stick_max_aspect` as wide as long.
"""

from __future__ import annotations

import math
from typing import Callable

import cv2
import numpy as np

from edgegrasp.grasp import crop_net, kernels

STRIP_HW = (32, 160)
T_MARGIN = 0.25
S_HALF = 0.12
RING = 3  # the maps' background ring, in strip samples
SHIPPED_NAME = "grasp-stick.onnx"


def strip_frame(point: np.ndarray, yaw_deg: float, box: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """The strip of a pair through `point` (pixel centres) whose closing direction is `yaw_deg`: the
    unit axis d (along the pair), the unit normal n, the axis range t0 .. t1 (px from the point: the
    projection of `box`'s corners, x1 y1 x2 y2, widened by `T_MARGIN` of its length each way) and the
    half width across (`S_HALF` of that length)."""
    a = math.radians(yaw_deg + 90.0)
    d = np.array([math.cos(a), math.sin(a)])
    n = np.array([-d[1], d[0]])
    b = np.asarray(box, np.float64)
    corners = np.array([[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]])
    proj = (corners - np.asarray(point, np.float64)) @ d
    L = float(proj.max() - proj.min())
    return d, n, float(proj.min() - T_MARGIN * L), float(proj.max() + T_MARGIN * L), S_HALF * L


def strip_maps(image: np.ndarray, point: np.ndarray, frame: tuple, to_u8: "Callable | None" = None) -> np.ndarray:
    """(3, *STRIP_HW) float32 maps of the strip `frame` (`strip_frame`) through `point` in `image`
    (HxW or HxWx3 uint8; beyond the image the border pixels repeat). Only the pixels under the strip
    are read: `to_u8`, when given, turns that region of another kind of frame (BGRA, 16-bit, float)
    into uint8 first, without a copy of the whole frame."""
    d, n, t0, t1, hs = frame
    h, w = STRIP_HW
    ts = t0 + (np.arange(w) + 0.5) * ((t1 - t0) / w)
    ss = -hs + (np.arange(h) + 0.5) * (2.0 * hs / h)
    S, T = np.meshgrid(ss, ts, indexing="ij")
    X = point[0] + T * d[0] + S * n[0]
    Y = point[1] + T * d[1] + S * n[1]
    H, W = image.shape[:2]
    # the strip's bounding region, with the second pixel of the interpolation: every sample inside the
    # image lies in it, and one beyond the image repeats the same border pixel as the whole frame would
    x0, y0 = min(max(math.floor(X.min()), 0), W - 1), min(max(math.floor(Y.min()), 0), H - 1)
    x1, y1 = max(min(math.floor(X.max()) + 2, W), x0 + 1), max(min(math.floor(Y.max()) + 2, H), y0 + 1)
    region = image[y0:y1, x0:x1]
    if to_u8 is not None:
        region = to_u8(region)
    st = cv2.remap(region, (X - x0).astype(np.float32), (Y - y0).astype(np.float32), cv2.INTER_LINEAR,
                   borderMode=cv2.BORDER_REPLICATE)
    if st.ndim == 2:
        st = st[:, :, None]
    return kernels.centroid_maps(np.ascontiguousarray(st), RING)


def to_strip(uv: np.ndarray, point: np.ndarray, frame: tuple) -> np.ndarray:
    """Image pixel-centre coordinates -> strip coordinates (-1 .. 1 along, across)."""
    d, n, t0, t1, hs = frame
    v = np.asarray(uv, np.float64) - np.asarray(point, np.float64)
    return np.array([2.0 * (v @ d - t0) / (t1 - t0) - 1.0, (v @ n) / hs])


def from_strip(q: np.ndarray, point: np.ndarray, frame: tuple) -> np.ndarray:
    """Inverse of `to_strip`."""
    d, n, t0, t1, hs = frame
    t = t0 + (float(q[0]) + 1.0) * 0.5 * (t1 - t0)
    return np.asarray(point, np.float64) + t * d + float(q[1]) * hs * n


MIRRORS = {1: ((1.0, 1.0),), 2: ((1.0, 1.0), (-1.0, -1.0)), 4: ((1.0, 1.0), (-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0))}
"""By count, the strips the answer is averaged over, as the signs of the output (along, across): the
strip as is, turned by half a turn (mirrored along and across), mirrored along only, across only."""


def _mirrored(m: np.ndarray, signs: "tuple[float, float]") -> np.ndarray:
    return m[:, ::-1 if signs[1] < 0 else 1, ::-1 if signs[0] < 0 else 1]


class StickNet(crop_net.CropNet):
    """An onnxruntime session of a stick-strip model: input "maps" (N, 3, 32, 160), output (N, 2)."""

    what = "stick centroid"
    param = "GraspParams.irregular_stick_model"
    input_hw = STRIP_HW
    n_out = 2

    def point(self, image: np.ndarray, point: np.ndarray, yaw_deg: float, box: np.ndarray, mirrors: int = 2,
              to_u8: "Callable | None" = None) -> np.ndarray:
        """The pair's grasp point (pixel centres of `image`) from the strip through `point` along the
        axis perpendicular to `yaw_deg`, as long as `box` (x1 y1 x2 y2) reaches along it: the mean of
        the answers for `mirrors` (1, 2 or 4, `MIRRORS`) mirrored strips, turned back, in one batch.
        `to_u8`: as in `strip_maps`."""
        if mirrors not in MIRRORS:
            raise ValueError(f"mirrors: expected 1, 2 or 4, got {mirrors!r}")
        frame = strip_frame(point, yaw_deg, box)
        if frame[3] - frame[2] < 8:
            raise ValueError("box too short along the sticks for the stick network")
        m = strip_maps(image, point, frame, to_u8)
        signs = np.array(MIRRORS[mirrors])
        out = self.run(np.stack([_mirrored(m, s) for s in signs]))
        return from_strip((out * signs).mean(0), point, frame)


def load(model: str) -> StickNet:
    """The network for `GraspParams.irregular_stick_model` ("shipped" or a path), opened once per
    setting and process."""
    return crop_net.load(StickNet, model, SHIPPED_NAME)
