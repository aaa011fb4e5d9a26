"""Tiny real ONNX models built with onnx.helper (no torch): their output is a known constant.

The graph computes predictions = P + 0 * ReduceMean(images) so the output
depends on the input (onnxruntime cannot fold it away) but equals P exactly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

NAMES = ["plate", "bowl", "cup"]
SHAPES = ["circle", "ellipse", "irregular"]


def contract_metadata(names=NAMES, shapes=SHAPES, imgsz=(64, 64), dynamic_batch=False) -> dict[str, str]:
    return {
        "names": json.dumps(list(names)),
        "imgsz": json.dumps(list(imgsz)),
        "strides": json.dumps([8, 16, 32]),
        "preprocess": json.dumps({"letterbox_pad": 114, "channel_order": "RGB", "scale": 1 / 255, "center": True}),
        "shapes": json.dumps(list(shapes)),
        "precision": "fp32",
        "model": "toy",
        "source_sha256": "0" * 64,
        "edgegrasp_version": "0.1.0",
        "dynamic_batch": "true" if dynamic_batch else "false",
    }


def build_model(
    path: Path,
    preds: np.ndarray,
    names=NAMES,
    imgsz=(64, 64),
    dynamic_batch: bool = False,
    metadata: dict[str, str] | None = None,
    drop: tuple[str, ...] = (),
) -> Path:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    preds = np.asarray(preds, np.float32)
    if preds.ndim == 2:
        preds = preds[None]
    h, w = imgsz
    batch = "N" if dynamic_batch else 1
    meta = contract_metadata(names, SHAPES[: len(names)] if len(names) <= 3 else ["irregular"] * len(names), imgsz, dynamic_batch)
    meta.update(metadata or {})
    for k in drop:
        meta.pop(k, None)
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["m", "shape3"], ["m3"]),
        helper.make_node("Mul", ["m3", "zero"], ["z"]),
        helper.make_node("Add", ["P", "z"], ["predictions"]),
    ]
    inits = [
        numpy_helper.from_array(preds, "P"),
        numpy_helper.from_array(np.array([-1, 1, 1], np.int64), "shape3"),
        numpy_helper.from_array(np.zeros(1, np.float32), "zero"),
    ]
    graph = helper.make_graph(
        nodes,
        "toy",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [batch, 3, h, w])],
        [helper.make_tensor_value_info("predictions", TensorProto.FLOAT, [batch, preds.shape[1], preds.shape[2]])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def pred_rows(rows, num_classes=len(NAMES), anchors=None) -> np.ndarray:
    """rows: (cx, cy, w, h, obj, class_id, class_prob) -> [A, 5 + C]; padding anchors score 0."""
    a = anchors or max(len(rows), 1)
    p = np.zeros((a, 5 + num_classes), np.float32)
    p[:, :4] = [10, 10, 4, 4]
    for i, (cx, cy, w, h, obj, cid, cp) in enumerate(rows):
        p[i, :5] = [cx, cy, w, h, obj]
        p[i, 5 + cid] = cp
    return p


@pytest.fixture
def make_model(tmp_path) -> Callable[..., Path]:
    counter = iter(range(10_000))

    def factory(preds=None, name=None, **kw) -> Path:
        if preds is None:
            preds = pred_rows([(32, 32, 20, 10, 0.9, 0, 1.0), (16, 20, 8, 8, 0.8, 1, 0.9)], anchors=8)
        return build_model(tmp_path / (name or f"toy{next(counter)}.onnx"), preds, **kw)

    return factory


@pytest.fixture
def toy_model(make_model) -> Path:
    return make_model()


@pytest.fixture
def rows_to_preds() -> Callable[..., np.ndarray]:
    """The `pred_rows` helper (test modules cannot import conftest under --import-mode=importlib)."""
    return pred_rows


@pytest.fixture(scope="module")
def module_model(tmp_path_factory) -> Path:
    """A toy model shared by a module's tests (e.g. one server for the daemon tests)."""
    preds = pred_rows([(32, 32, 20, 10, 0.9, 0, 1.0), (16, 20, 8, 8, 0.8, 1, 0.9)], anchors=8)
    return build_model(tmp_path_factory.mktemp("models") / "toy.onnx", preds)
