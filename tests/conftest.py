"""Helpers shared by every test folder: toy ONNX models in the edgegrasp contract, built with onnx.helper (no torch).

A toy model computes OUTPUT = P + 0 * ReduceMean(images): the output depends
on the input (onnxruntime cannot fold it away) but equals the constant P
exactly, so a test knows every box and score whatever the image.

Under --import-mode=importlib a module in tests/ cannot be imported by test
modules or other conftests, so the helpers are handed out by the session
fixture `toy_models` (a namespace):

- `toy_models.constant_onnx(path, out, imgsz=(64, 64), metadata=None,
  output_name="predictions", dynamic_batch=False)`: the model file, `out`
  of shape [1, ...] (a peer's raw layout too); dynamic_batch: batch "N",
  the constant repeated per image;
- `toy_models.contract_metadata(names, shapes, imgsz=(64, 64), model="toy",
  precision="fp32", dynamic_batch=False)`: the contract's metadata_props;
- `toy_models.pred_rows(rows, num_classes, anchors=None)`: rows of
  (cx, cy, w, h, objectness, class id, class probability) in input pixels
  -> predictions [A, 5 + C]; padding anchors score 0.

The fixture `load_script` loads a module of scripts/ by name.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

IMGSZ = (64, 64)


def contract_metadata(names, shapes, imgsz=IMGSZ, model: str = "toy", precision: str = "fp32",
                      dynamic_batch: bool = False) -> dict[str, str]:
    return {
        "names": json.dumps(list(names)),
        "imgsz": json.dumps(list(imgsz)),
        "strides": json.dumps([8, 16, 32]),
        "preprocess": json.dumps({"letterbox_pad": 114, "channel_order": "RGB", "scale": 1 / 255, "center": True}),
        "shapes": json.dumps(list(shapes)),
        "precision": precision,
        "model": model,
        "source_sha256": "0" * 64,
        "edgegrasp_version": "0.1.0",
        "dynamic_batch": "true" if dynamic_batch else "false",
    }


def constant_onnx(path: Path, out: np.ndarray, imgsz=IMGSZ, metadata: dict[str, str] | None = None,
                  output_name: str = "predictions", dynamic_batch: bool = False) -> Path:
    """A model whose single output is `out` (shape [1, ...]) whatever the image."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    out = np.asarray(out, np.float32)
    h, w = imgsz
    batch = "N" if dynamic_batch else 1
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Reshape", ["m", "shape"], ["m2"]),
        helper.make_node("Mul", ["m2", "zero"], ["z"]),
        helper.make_node("Add", ["P", "z"], [output_name]),
    ]
    shape = np.array([-1] + [1] * (out.ndim - 1), np.int64)
    inits = [numpy_helper.from_array(out, "P"), numpy_helper.from_array(shape, "shape"),
             numpy_helper.from_array(np.zeros(1, np.float32), "zero")]
    graph = helper.make_graph(
        nodes, "toy",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [batch, 3, h, w])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, [batch, *out.shape[1:]])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if metadata:
        helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def pred_rows(rows, num_classes: int, anchors: int | None = None) -> np.ndarray:
    """rows of (cx, cy, w, h, obj, class_id, class_prob) -> [A, 5 + C]; padding anchors score 0."""
    p = np.zeros((anchors or max(len(rows), 1), 5 + num_classes), np.float32)
    p[:, :4] = [10, 10, 4, 4]
    for i, (cx, cy, w, h, obj, cid, cp) in enumerate(rows):
        p[i, :5] = [cx, cy, w, h, obj]
        p[i, 5 + cid] = cp
    return p


@pytest.fixture(scope="session")
def toy_models() -> SimpleNamespace:
    """The toy-model helpers above (constant_onnx, contract_metadata, pred_rows)."""
    return SimpleNamespace(constant_onnx=constant_onnx, contract_metadata=contract_metadata, pred_rows=pred_rows)


@pytest.fixture(scope="session")
def load_script():
    """load_script("name") -> the module scripts/name.py (the scripts are not a package)."""
    import importlib.util

    root = Path(__file__).resolve().parents[1] / "scripts"

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, root / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load
