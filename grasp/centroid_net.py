"""A small network that estimates an irregular dish's hull centroid from its box crop.

Why: when no outline fits an irregular dish's box (a chopstick pair across a
textured table, a fish dish in its scale pattern), `fit_irregular` falls back
to a band along the box diagonal, whose centroid is the box centre. That is a
biased answer: a chopstick pair's hull centroid lies 0.026-0.050 of the box
diagonal toward the thick end, a fish's toward its tail fan, and the classical
cues for the side (the 1-2 px taper, colour mass) were right only 74-81 % of
the time. The synthetic generator knows the centroid exactly, so a network
trained on generated scenes takes the band's place.

Input (`network_input`): the work crop's box plus `MARGIN` of its size on each
side (clipped to the crop), area-resized to `INPUT_PX` square, as three maps
that do not depend on the channel order (BGR and RGB frames give the same
input): the mean of the channels, the colour distance to the median colour of
the margin ring, and the chroma (max - min channel); each map standardised.
Output: the centroid in that grid, (-1, -1) .. (1, 1) corner to corner.

The shipped model (`weights/grasp-centroid.onnx`, made by
`scripts/train_grasp_centroid.py`, described in weights/MODEL_CARD.md)
averages, inside its graph, its answers for the crop and for the crop turned
by 180 degrees, so that it has no bias toward either end of a dish. It runs
in onnxruntime on one CPU thread; the session is opened on first use
(importing edgegrasp.grasp does not load onnxruntime).

`fit_irregular` asks it only when the fitted hull is doubtful
(`GraspParams.irregular_centroid_below`, `irregular_centroid_agree`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edgegrasp.grasp import crop_net

INPUT_PX = 32
MARGIN = 0.15
SHIPPED_NAME = "grasp-centroid.onnx"


def input_region(box: np.ndarray, hw: tuple[int, int]) -> tuple[int, int, int, int]:
    """Integer pixel region x0, y0, x1, y1 (end exclusive) of a centre-coordinate box plus `MARGIN`
    of its width and height on each side (pixel i covers i - 0.5 .. i + 0.5), clipped to hw."""
    return crop_net.region(np.asarray(box, np.float64) + 0.5, hw, MARGIN)


def network_input(pixels: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """(3, INPUT_PX, INPUT_PX) float32 maps for the box (centre coordinates) in `pixels` (HxW or
    HxWx3 uint8), and the pixel region they cover."""
    reg = input_region(np.asarray(box, np.float64), pixels.shape[:2])
    x0, y0, x1, y1 = reg
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise ValueError("box region too small for the centroid network")
    return crop_net.maps(pixels[y0:y1, x0:x1], INPUT_PX, MARGIN), reg


def to_grid(pt: np.ndarray, reg: tuple[int, int, int, int]) -> np.ndarray:
    """Pixel-centre coordinates (..., 2) -> the network's grid coordinates (-1..1 edge to edge)."""
    x0, y0, x1, y1 = reg
    pt = np.asarray(pt, np.float64)
    return np.stack([2.0 * (pt[..., 0] + 0.5 - x0) / (x1 - x0) - 1.0, 2.0 * (pt[..., 1] + 0.5 - y0) / (y1 - y0) - 1.0], -1)


def from_grid(q: np.ndarray, reg: tuple[int, int, int, int]) -> np.ndarray:
    """Inverse of `to_grid`."""
    x0, y0, x1, y1 = reg
    q = np.asarray(q, np.float64)
    return np.stack([(q[..., 0] + 1.0) * 0.5 * (x1 - x0) + x0 - 0.5, (q[..., 1] + 1.0) * 0.5 * (y1 - y0) + y0 - 0.5], -1)


CentroidModelError = crop_net.CropModelError  # a missing or unusable model (a configuration error)


class CentroidNet(crop_net.CropNet):
    """An onnxruntime session of a centroid model: input "maps" (N, 3, S, S), output "xy" (N, 2)."""

    what = "centroid"
    param = "GraspParams.irregular_centroid_model"
    input_px = INPUT_PX
    n_out = 2

    def grid_point(self, maps: np.ndarray) -> np.ndarray:
        """The centroid in grid coordinates for (3, S, S) maps."""
        return self.run(maps)

    def point(self, pixels: np.ndarray, box: np.ndarray) -> np.ndarray:
        """The estimated centroid (centre coordinates of `pixels`) of the dish in `box`."""
        maps, reg = network_input(pixels, box)
        return from_grid(self.grid_point(maps), reg)


def shipped_path() -> Path:
    from edgegrasp.weights import WEIGHTS_DIR

    return WEIGHTS_DIR / SHIPPED_NAME


def load(model: str) -> CentroidNet:
    """The network for `GraspParams.irregular_centroid_model` ("shipped" or a path), opened once per
    setting and process. A file replaced while the process runs is not reread."""
    return crop_net.load(CentroidNet, model, SHIPPED_NAME)
