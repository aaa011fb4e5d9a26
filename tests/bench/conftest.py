"""Tiny models and a tiny dataset for the bench / report tests (no downloads, seconds to build).

- `toy_model(...)`: an onnx.helper graph in the edgegrasp contract whose output
  is a known constant (predictions = P + 0 * mean(images), the approach of
  tests/runtime/conftest.py), with any metadata (e.g. "model": "yolo-gs-ghost");
- `peer_model(...)`: the same trick with a peer's raw output layout;
- `tiny_data`: a 3-image synthetic val split (96x96) with the 20 catalogue classes;
- `exported_model`: a real untrained yolo-gs checkpoint exported through
  edgegrasp.export at 64x64 (skipped where torch / the export package is missing).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

IMGSZ = (64, 64)


def _names() -> list[str]:
    from edgegrasp.synth import NAMES

    return list(NAMES)


def _shapes() -> list[str]:
    from edgegrasp.synth import SHAPES

    return [s.value for s in SHAPES]


def contract_metadata(names, shapes, imgsz=IMGSZ, model="toy", precision="fp32") -> dict[str, str]:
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
        "dynamic_batch": "false",
    }


def constant_onnx(path: Path, out: np.ndarray, imgsz=IMGSZ, metadata: dict[str, str] | None = None,
                  output_name: str = "predictions") -> Path:
    """A model whose single output is `out` (shape [1, ...]) whatever the image."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    out = np.asarray(out, np.float32)
    h, w = imgsz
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
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, list(out.shape))],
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


def contract_preds(rows, num_classes: int, anchors: int = 16) -> np.ndarray:
    """rows: (cx, cy, w, h, obj, class_id, prob) in input px -> [1, A, 5 + C]."""
    p = np.zeros((anchors, 5 + num_classes), np.float32)
    p[:, :4] = [10, 10, 4, 4]
    for i, (cx, cy, w, h, obj, cid, cp) in enumerate(rows):
        p[i, :5] = [cx, cy, w, h, obj]
        p[i, 5 + cid] = cp
    return p[None]


@pytest.fixture(scope="session")
def names() -> list[str]:
    return _names()


@pytest.fixture(scope="session")
def bench_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bench")


@pytest.fixture(scope="session")
def tiny_data(bench_dir) -> Path:
    from edgegrasp.synth import generate_dataset

    return generate_dataset(bench_dir / "data", 1, 3, seed=5, imgsz=96, workers=1)


@pytest.fixture(scope="session")
def truth_preds(tiny_data, names) -> np.ndarray:
    """Constant predictions that hit the first val image's boxes (mapped 96 -> 64 input px): nonzero mAP."""
    from edgegrasp.datasets import load_dataset

    ds = load_dataset(tiny_data, "val")
    s = ds.samples[0]
    r = IMGSZ[0] / 96.0
    rows = []
    for b, c in zip(s.boxes, s.class_ids):
        x1, y1, x2, y2 = (float(v) * r for v in b)
        rows.append(((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1, 0.95, int(c), 0.9))
    return contract_preds(rows, len(names))


@pytest.fixture(scope="session")
def make_toy(bench_dir, names, truth_preds) -> Callable[..., Path]:
    counter = iter(range(10_000))

    def factory(model: str = "toy", precision: str = "fp32", preds: np.ndarray | None = None,
                name: str | None = None, folder: Path | None = None) -> Path:
        meta = contract_metadata(names, _shapes(), IMGSZ, model, precision)
        path = (folder or bench_dir / "models") / (name or f"{model}-{next(counter)}-{precision}.onnx")
        return constant_onnx(path, truth_preds if preds is None else preds, IMGSZ, meta)

    return factory


@pytest.fixture(scope="session")
def exported_model(bench_dir, names) -> Path:
    """A real yolo-gs (untrained, 20 classes) exported at 64x64 by edgegrasp.export."""
    torch = pytest.importorskip("torch")
    try:
        from edgegrasp.export import export_onnx
        from edgegrasp.model_zoo import build_model
        from edgegrasp.model_zoo.checkpoint import Checkpoint, save_checkpoint
    except ImportError as e:  # pragma: no cover - the export package is written in parallel
        pytest.skip(f"edgegrasp.export not usable: {e}")
    torch.manual_seed(0)
    m = build_model("yolo-gs", len(names))
    ck = Checkpoint(model="yolo-gs", config=m.config, names=names, shapes=_shapes(), imgsz=IMGSZ,
                    state_dict=m.state_dict())
    pt = save_checkpoint(bench_dir / "real" / "tiny-gs.pt", ck) if (bench_dir / "real").mkdir() is None else None
    return Path(export_onnx(pt, bench_dir / "real" / "tiny-gs-fp32.onnx", "fp32"))


@pytest.fixture(scope="session")
def onnx_const() -> Callable[..., Path]:
    """The `constant_onnx` helper (test modules cannot import conftest under --import-mode=importlib)."""
    return constant_onnx


@pytest.fixture(scope="session")
def preds_of() -> Callable[..., np.ndarray]:
    """The `contract_preds` helper."""
    return contract_preds
