"""The onnxruntime sessions of the grasp side's small crop networks (`centroid_net`, `box_refiner`,
`stick_net`).

Each takes "maps" (N, 3, H, W) made from a crop around a detection box (or a strip along it) and
gives (N, K) numbers. Sessions run on one CPU thread and are opened on first
use, once per setting and process (importing edgegrasp.grasp does not load
onnxruntime). A file replaced while the process runs is not reread.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np

from edgegrasp.grasp import kernels


def region(box: np.ndarray, hw: tuple[int, int], margin: float) -> tuple[int, int, int, int]:
    """Integer pixel region x0, y0, x1, y1 (end exclusive) of a pixel-edge box plus `margin` of its
    width and height on each side, clipped to hw."""
    w, h = box[2] - box[0], box[3] - box[1]
    x0, x1 = int(math.floor(box[0] - margin * w)), int(math.ceil(box[2] + margin * w))
    y0, y1 = int(math.floor(box[1] - margin * h)), int(math.ceil(box[3] + margin * h))
    return max(x0, 0), max(y0, 0), min(x1, hw[1]), min(y1, hw[0])


def maps(pixels: np.ndarray, size: int, margin: float) -> np.ndarray:
    """(3, size, size) float32 input maps (`kernels.centroid_maps`) of a region's uint8 pixels (HxW or
    HxWx3) that hold a box plus `margin` on each side: the ring whose median colour is the background
    is that margin's width in the resized grid."""
    c = kernels.resize_area(pixels, (size, size))
    if c.ndim == 2:
        c = c[:, :, None]
    return kernels.centroid_maps(c, max(1, int(round(size * margin / (1 + 2 * margin)))))


class CropModelError(RuntimeError):
    """A crop network's model is missing or unusable: a configuration error, so `extract_grasp` lets it
    through instead of failing every grasp that needs it."""


class CropNet:
    """One session; subclasses set what the model is (`what`, `param`) and its shapes."""

    what = "crop network"
    param = "GraspParams"
    input_px = 0
    input_hw: "tuple[int, int] | None" = None  # (rows, columns) of a non-square input; else input_px square
    n_out = 0

    def __init__(self, path: "str | Path", param: str | None = None) -> None:
        import onnxruntime as ort

        if param:
            self.param = param  # the setting that names this file, for the error messages
        path = Path(path)
        if not path.is_file():
            raise CropModelError(f"{self.what} model {path} not found ({self.param})")
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        so.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types for a bad file
            raise CropModelError(f"{self.what} model {path} cannot be loaded: {str(e).strip()[:160]}") from e
        h, w = self.input_hw or (self.input_px, self.input_px)
        shape = self.session.get_inputs()[0].shape
        if len(shape) != 4 or shape[1:] != [3, h, w]:
            raise CropModelError(f"{self.what} model {path} takes input {shape}, expected [N, 3, {h}, {w}]")
        out = self.session.get_outputs()[0].shape
        if len(out) != 2 or out[1] != self.n_out:
            raise CropModelError(f"{self.what} model {path} gives output {out}, expected [N, {self.n_out}]")
        self.input_name = self.session.get_inputs()[0].name
        self.path = path

    def run(self, maps: np.ndarray, extra: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """The model's numbers (n_out,) for one (3, H, W) input, or (N, n_out) for a batch (N, 3, H, W);
        the model's other inputs, of the same batch, in `extra`."""
        one = maps.ndim == 3
        feed = {self.input_name: maps[None] if one else maps}
        if extra:
            feed.update(extra)
        n = 1 if one else len(maps)
        out = np.asarray(self.session.run(None, feed)[0], np.float64)
        if out.size != n * self.n_out or not np.isfinite(out).all():
            raise ValueError(f"{self.what} model {self.path.name} gave {out.reshape(-1)[:8]} instead of "
                             f"{n} x {self.n_out} numbers")
        return out.reshape(-1) if one else out.reshape(n, self.n_out)


_SESSIONS: dict[tuple, CropNet] = {}
_LOCK = threading.Lock()


def load(cls: type, model: str, shipped_name: str, param: str | None = None) -> CropNet:
    """The `cls` session for a setting ("shipped": weights/`shipped_name`, or a path); `param` names
    the setting in error messages (default: `cls.param`)."""
    key = (cls, model, shipped_name)  # keyed by the setting as given: no path work per detection
    net = _SESSIONS.get(key)
    if net is None:
        with _LOCK:
            net = _SESSIONS.get(key)
            if net is None:
                from edgegrasp.weights import WEIGHTS_DIR

                path = WEIGHTS_DIR / shipped_name if model == "shipped" else Path(model)
                net = _SESSIONS[key] = cls(path, param)
    return net
