"""Small networks that correct a detector's box of an irregular or a square dish before the grasp fit.

Why: with the detector's boxes, irregular dishes miss the 6 px grasp target
although the fitter meets it with the truth boxes (README, "Grasp points"):
the box of a chopstick pair is off by a tenth of its diagonal, or snaps to
the bowl the sticks lie across, and the fitter builds its hull from the edges
inside the box. Fixes on the grasp side that grew or traced boxes from edges
(`edgegrasp.grasp.extract` notes, sessions 15 and 18) could not tell a wrong
box from table grain. This network looks at the box with `MARGIN` of context
on each side at `INPUT_PX`, finer than the detector's stride-8 features, and
was trained on the shipped detector's own boxes of scenes neither saw
(`scripts/train_box_refiner.py`). Squares have the same trouble in a smaller
share (a towel dish's box 10-45 px off on one side, and the fit snaps to the
box), so they have a model of their own, trained the same way on square
dishes only (`SHIPPED`): one model for both would have to guess from the
crop alone whether a box over a towel dish with sticks across it means the
dish or the sticks.

Input: the same three channel-order-free maps as the centroid network
(`kernels.centroid_maps`) over the box plus `MARGIN` of its width and height
on each side (clipped to the image), area-resized to `INPUT_PX` square.
Output "box" (N, 6): the dish's box x0, y0, x1, y1 (pixel edges) and its
grasp centroid x, y (pixel edges), in that grid, -1 .. 1 edge to edge.
"""

from __future__ import annotations

import numpy as np

from edgegrasp.grasp import crop_net

INPUT_PX = 64
MARGIN = 0.35
SHIPPED = {"irregular": "grasp-box-refiner.onnx", "square": "grasp-box-refiner-square.onnx"}
"""The shipped model of each shape type that has one; its setting is GraspParams.<shape>_box_refiner_model."""


def input_region(box: np.ndarray, hw: tuple[int, int]) -> tuple[int, int, int, int]:
    """Integer pixel region x0, y0, x1, y1 (end exclusive) of a pixel-edge box plus `MARGIN` of its
    width and height on each side, clipped to hw."""
    return crop_net.region(box, hw, MARGIN)


def network_input(region: np.ndarray, reg: tuple[int, int, int, int]) -> np.ndarray:
    """(3, INPUT_PX, INPUT_PX) float32 maps of `region` (HxW or HxWx3 uint8: the image's pixels in
    `reg`, from `input_region`)."""
    if reg[2] - reg[0] < 2 or reg[3] - reg[1] < 2:
        raise ValueError("box region too small for the box refiner")
    return crop_net.maps(region, INPUT_PX, MARGIN)


def from_grid(q: np.ndarray, reg: tuple[int, int, int, int]) -> np.ndarray:
    """Grid coordinates (..., 2k) as x, y pairs -> image pixel edges."""
    x0, y0, x1, y1 = reg
    q = np.asarray(q, np.float64).reshape(-1, 2)
    out = np.stack([(q[:, 0] + 1.0) * 0.5 * (x1 - x0) + x0, (q[:, 1] + 1.0) * 0.5 * (y1 - y0) + y0], -1)
    return out.reshape(-1)


class BoxRefiner(crop_net.CropNet):
    """An onnxruntime session of a box refiner: input "maps" (N, 3, S, S), output (N, 6)."""

    what = "box refiner"
    param = "GraspParams.irregular_box_refiner_model"
    input_px = INPUT_PX
    n_out = 6

    def refine(self, region: np.ndarray, reg: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """The corrected pixel-edge box x0, y0, x1, y1 and the grasp centroid (pixel centres) of the
        dish whose box gave `reg` (`input_region`); `region`: the image's uint8 pixels there."""
        out = from_grid(self.run(network_input(region, reg)), reg)
        x0, x1 = sorted(out[[0, 2]])
        y0, y1 = sorted(out[[1, 3]])
        return np.array([x0, y0, x1, y1]), out[4:6] - 0.5

    def refine_box(self, pixels: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`refine` for a pixel-edge box in a whole uint8 image."""
        reg = input_region(np.asarray(box, np.float64), pixels.shape[:2])
        return self.refine(pixels[reg[1]:reg[3], reg[0]:reg[2]], reg)


def setting(params, shape: str) -> str:
    """The refiner setting of `shape` in `params` (a GraspParams): "shipped", a path, or "" (none:
    also for shape types without a refiner, and without use_fallbacks)."""
    if shape not in SHIPPED or not params.use_fallbacks:
        return ""
    return getattr(params, f"{shape}_box_refiner_model")


def load(model: str, shape: str = "irregular") -> BoxRefiner:
    """The refiner of `shape` for its setting ("shipped" or a path), opened once per setting and
    process."""
    return crop_net.load(BoxRefiner, model, SHIPPED[shape], f"GraspParams.{shape}_box_refiner_model")
