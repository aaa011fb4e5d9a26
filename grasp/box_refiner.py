"""Small networks that correct a detector's box of an irregular or a square dish before the grasp fit.

Why: with the detector's boxes, irregular dishes miss the 6 px grasp target
although the fitter meets it with the truth boxes (README, "Box refiners"):
the box of a chopstick pair is off by a tenth of its diagonal, or snaps to
the bowl the sticks lie across, and the fitter builds its hull from the edges
inside the box. Fixes on the grasp side that grew or traced boxes from edges
(`docs/grasp-notes.md`, sessions 15 and 18) could not tell a wrong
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
A model may also take "class" (N, K): the detector's class as a one-hot
vector over the K class names listed in its metadata (`CLASSES_KEY`, a JSON
list), zeros for a class it does not know. Why: a crop of chopsticks across
a fish dish is the same crop for both detections; the class says which of
the two dishes the box is meant to be (README, "Box refiners").
Output "box" (N, 6): the dish's box x0, y0, x1, y1 (pixel edges) and its
grasp centroid x, y (pixel edges), in that grid, -1 .. 1 edge to edge.
"""

from __future__ import annotations

import json

import numpy as np

from edgegrasp.grasp import crop_net

INPUT_PX = 64
MARGIN = 0.35
GRID_CELLS = INPUT_PX // 2
"""The positions per axis over which the network's heads place each side (at 1/2 of the input)."""
CLASSES_KEY = "classes"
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


SYMMETRIES = {1: (0,), 2: (0, 3), 4: (0, 1, 2, 3), 8: tuple(range(8))}
"""The symmetries of the square (elements 0..7: bit 1 mirrors x, bit 2 mirrors y, bit 4 swaps the axes
first, as training applied them) that `BoxRefiner.refine` averages over, by count: 2 is the half turn,
4 the two mirrors and the half turn."""


def transform_maps(maps: np.ndarray, g: int) -> np.ndarray:
    """Element g of the square's symmetries on input maps (..., S, S), last axis x."""
    if g & 4:
        maps = np.swapaxes(maps, -1, -2)
    if g & 1:
        maps = maps[..., ::-1]
    if g & 2:
        maps = maps[..., ::-1, :]
    return maps


def untransform_output(q: np.ndarray, g: int) -> np.ndarray:
    """An output (6,) x0 y0 x1 y1 cx cy in the grid (-1 .. 1) of maps transformed by element g, in the
    grid of the untransformed maps (the box's corners sorted again)."""
    pts = np.asarray(q, np.float64).reshape(3, 2).copy()
    if g & 1:
        pts[:, 0] *= -1.0
    if g & 2:
        pts[:, 1] *= -1.0
    if g & 4:
        pts = pts[:, ::-1]
    lo, hi = np.minimum(pts[0], pts[1]), np.maximum(pts[0], pts[1])
    return np.concatenate([lo, hi, pts[2]])


def symmetry_elements(symmetries: int) -> "tuple[int, ...]":
    """The elements of `SYMMETRIES`[symmetries]; another count is a ValueError."""
    group = SYMMETRIES.get(symmetries)
    if group is None:
        raise ValueError(f"box refiner symmetries must be one of {sorted(SYMMETRIES)}, not {symmetries!r}")
    return group


def to_image(q: np.ndarray, reg: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A grid answer (6,) in the input region `reg` -> the pixel-edge box x0, y0, x1, y1 (sorted) and
    the centroid in pixel centres."""
    o = from_grid(q, reg).tolist()
    x0, x1 = sorted((o[0], o[2]))
    y0, y1 = sorted((o[1], o[3]))
    return np.array([x0, y0, x1, y1]), np.array([o[4] - 0.5, o[5] - 0.5])


def from_grid(q: np.ndarray, reg: tuple[int, int, int, int]) -> np.ndarray:
    """Grid coordinates (..., 2k) as x, y pairs -> image pixel edges."""
    x0, y0, x1, y1 = reg
    a = np.asarray(q, np.float64).reshape(-1, 2).tolist()
    # on Python floats: a detection's few numbers, where numpy's per-call cost was most of the time
    w, h = x1 - x0, y1 - y0
    return np.array([c for u, v in a for c in ((u + 1.0) * 0.5 * w + x0, (v + 1.0) * 0.5 * h + y0)], np.float64)


class BoxRefiner(crop_net.CropNet):
    """An onnxruntime session of a box refiner: input "maps" (N, 3, S, S), optionally "class" (N, K),
    output (N, 6)."""

    what = "box refiner"
    param = "GraspParams.irregular_box_refiner_model"
    input_px = INPUT_PX
    n_out = 6

    def __init__(self, path, param: str | None = None) -> None:
        super().__init__(path, param)
        self.classes: tuple[str, ...] = ()
        self._index: dict[str, int] = {}
        inputs = self.session.get_inputs()
        if len(inputs) == 1:
            return
        meta = self.session.get_modelmeta().custom_metadata_map.get(CLASSES_KEY)
        try:
            classes = json.loads(meta) if meta else None
        except ValueError:
            classes = None
        if not (isinstance(classes, list) and classes and all(isinstance(c, str) for c in classes)):
            raise crop_net.CropModelError(f"{self.what} model {self.path} takes a class input but its metadata "
                                          f"has no {CLASSES_KEY!r} list of class names ({self.param})")
        shape = inputs[1].shape
        if len(inputs) != 2 or inputs[1].name != "class" or len(shape) != 2 or shape[1] != len(classes):
            raise crop_net.CropModelError(f"{self.what} model {self.path} has inputs "
                                          f"{[(i.name, i.shape) for i in inputs]}, expected maps and "
                                          f"class [N, {len(classes)}] ({self.param})")
        self.classes = tuple(classes)
        self._index = {c: i for i, c in enumerate(self.classes)}

    def class_input(self, class_name: str | None) -> np.ndarray:
        """(1, K) one-hot of a class name; zeros for None or a name the model was not trained on."""
        v = np.zeros((1, len(self.classes)), np.float32)
        i = self._index.get(class_name) if class_name is not None else None
        if i is not None:
            v[0, i] = 1.0
        return v

    def answers(self, maps: np.ndarray, class_name: str | None, elements: "tuple[int, ...]") -> np.ndarray:
        """(k, 6) grid answers (-1 .. 1, the box's corners sorted) to `maps` (`network_input`) under
        each of the k symmetry `elements` (0..7, `SYMMETRIES`), each turned back into the frame of
        `maps`; in one run of the network."""
        return self.answers_many([(maps, class_name, elements)])[0]

    def answers_many(self, crops: "list[tuple[np.ndarray, str | None, tuple[int, ...]]]") -> list[np.ndarray]:
        """`answers` for several crops (maps, class name, elements) in one run of the network, whose
        answers for a crop are the same numbers in a batch as alone (onnxruntime's CPU provider;
        checked in the tests)."""
        batch = np.stack([maps if g == 0 else transform_maps(maps, g) for maps, _, elements in crops for g in elements])
        extra = None
        if self.classes:
            extra = {"class": np.concatenate([np.repeat(self.class_input(name), len(elements), 0) for _, name, elements in crops])}
        out = self.run(batch, extra)
        got, k = [], 0
        for _, _, elements in crops:
            got.append(np.stack([untransform_output(o, g) for o, g in zip(out[k:k + len(elements)], elements)]))
            k += len(elements)
        return got

    def refine(self, region: np.ndarray, reg: tuple[int, int, int, int], class_name: str | None = None,
               symmetries: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """The corrected pixel-edge box x0, y0, x1, y1 and the grasp centroid (pixel centres) of the
        dish whose box gave `reg` (`input_region`); `region`: the image's uint8 pixels there;
        `class_name`: the detector's class of the box (used by models with a class input);
        `symmetries` (a key of `SYMMETRIES`): the answer is the mean of the model's answers to the
        input turned and mirrored so many ways, each turned back (the refiners were trained on all
        eight, and the mean of eight errs less than one answer: README, "Box refiners")."""
        q = self.answers(network_input(region, reg), class_name, symmetry_elements(symmetries)).mean(0)
        return to_image(q, reg)

    def refine_box(self, pixels: np.ndarray, box: np.ndarray, class_name: str | None = None,
                   symmetries: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """`refine` for a pixel-edge box in a whole uint8 image."""
        reg = input_region(np.asarray(box, np.float64), pixels.shape[:2])
        return self.refine(pixels[reg[1]:reg[3], reg[0]:reg[2]], reg, class_name, symmetries)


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
