"""Synthetic top-down dish scenes with exact grasp ground truth (the embedded default dataset).

API: `render_scene(seed, imgsz=416, ...) -> Scene`, `generate_dataset(out, n_train, n_val, seed, ...)`,
`load_truth(path)`; the 20 classes are in `edgegrasp.synth.catalogue`.
"""

from edgegrasp.synth.camera import Camera
from edgegrasp.synth.catalogue import BY_NAME, CATALOGUE, NAMES, SHAPES, DishSpec
from edgegrasp.synth.render import ObjectTruth, Scene, render_scene

__all__ = ["Camera", "CATALOGUE", "NAMES", "SHAPES", "BY_NAME", "DishSpec", "ObjectTruth", "Scene", "render_scene"]
from edgegrasp.synth.dataset import generate_dataset, load_truth  # noqa: E402

__all__ += ["generate_dataset", "load_truth"]
