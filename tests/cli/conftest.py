"""Fixtures for the eval and demo CLI tests.

Toy ONNX models built with onnx.helper, as tests/runtime/conftest.py does:
predictions = P + 0 * ReduceMean(images), so the output is the constant P
(known boxes and scores) whatever the image. A tiny YOLO dataset whose
labels equal those boxes gives known metrics. A real (untrained) yolo-gs
model exported to ONNX and a tiny checkpoint cover the torch paths.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

NAMES = ["plate", "bowl", "cup"]
SHAPES = ["circle", "ellipse", "irregular"]
IMGSZ = (64, 64)
#: the toy model's boxes (cx, cy, w, h, objectness, class id, class probability), input pixels
TOY_ROWS = [(32, 32, 20, 10, 0.9, 0, 1.0), (16, 20, 8, 8, 0.8, 1, 0.9)]


def contract_metadata(names, shapes, imgsz, model="toy") -> dict[str, str]:
    return {
        "names": json.dumps(list(names)),
        "imgsz": json.dumps(list(imgsz)),
        "strides": json.dumps([8, 16, 32]),
        "preprocess": json.dumps({"letterbox_pad": 114, "channel_order": "RGB", "scale": 1 / 255, "center": True}),
        "shapes": json.dumps(list(shapes)),
        "precision": "fp32",
        "model": model,
        "source_sha256": "0" * 64,
        "edgegrasp_version": "0.1.0",
        "dynamic_batch": "false",
    }


def pred_rows(rows, num_classes: int, anchors: int | None = None) -> np.ndarray:
    """rows of (cx, cy, w, h, obj, class_id, class_prob) -> [A, 5 + C]; padding anchors score 0."""
    p = np.zeros((anchors or max(len(rows), 1), 5 + num_classes), np.float32)
    p[:, :4] = [10, 10, 4, 4]
    for i, (cx, cy, w, h, obj, cid, cp) in enumerate(rows):
        p[i, :5] = [cx, cy, w, h, obj]
        p[i, 5 + cid] = cp
    return p


def build_toy_model(path: Path, preds: np.ndarray, names=NAMES, shapes=SHAPES, imgsz=IMGSZ) -> Path:
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    preds = np.asarray(preds, np.float32)[None]
    h, w = imgsz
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
        nodes, "toy",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, h, w])],
        [helper.make_tensor_value_info("predictions", TensorProto.FLOAT, [1, preds.shape[1], preds.shape[2]])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(model, contract_metadata(names, shapes, imgsz))
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def yolo_row(cid: int, cx: float, cy: float, w: float, h: float, size=IMGSZ) -> str:
    H, W = size
    return f"{cid} {cx / W:.6f} {cy / H:.6f} {w / W:.6f} {h / H:.6f}\n"


@pytest.fixture
def make_toy_model(tmp_path):
    """make_toy_model(rows, names=NAMES, shapes=None, imgsz=IMGSZ, anchors=8, file="toyN.onnx") -> path."""
    counter = iter(range(10_000))

    def make(rows=TOY_ROWS, names=NAMES, shapes=None, imgsz=IMGSZ, anchors=8, file=None) -> Path:
        shapes = list(shapes) if shapes is not None else ["irregular"] * len(names)
        path = tmp_path / (file or f"toy{next(counter)}.onnx")
        return build_toy_model(path, pred_rows(rows, len(names), anchors), names, shapes, imgsz)

    return make


@pytest.fixture
def toy_onnx(tmp_path) -> Path:
    """3-class toy model: a plate at (32, 32, 20, 10) score 0.9 and a bowl at (16, 20, 8, 8) score 0.72."""
    return build_toy_model(tmp_path / "toy.onnx", pred_rows(TOY_ROWS, len(NAMES), anchors=8))


@pytest.fixture
def toy_data(tmp_path) -> Path:
    """data.yaml: val/a.png holds exactly the toy model's two boxes; val/b.png those plus a cup it never finds.

    Expected with the toy model: plate AP 1, bowl AP 1, cup AP 0 -> mAP 2/3 at every IoU;
    plate and bowl P = R = F1 = 1; cup P = R = 0.
    """
    root = tmp_path / "ds"
    rows = "".join(yolo_row(c, cx, cy, w, h) for cx, cy, w, h, _, c, _ in TOY_ROWS)
    labels = {"a.png": rows, "b.png": rows + yolo_row(2, 50, 50, 10, 10)}
    rng = np.random.default_rng(0)
    for name, text in labels.items():
        (root / "val" / "images").mkdir(parents=True, exist_ok=True)
        (root / "val" / "labels").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / "val" / "images" / name), rng.integers(0, 255, (*IMGSZ, 3), dtype=np.uint8))
        (root / "val" / "labels" / (Path(name).stem + ".txt")).write_text(text)
    cfg = {"path": ".", "train": "val/images", "val": "val/images", "names": dict(enumerate(NAMES)),
           "shapes": dict(enumerate(SHAPES))}
    (root / "data.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    return root / "data.yaml"


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """An untrained yolo-gs checkpoint for the 3 toy classes at 64x64 (needs torch)."""
    pytest.importorskip("torch")
    import torch

    from edgegrasp.model_zoo import build_model
    from edgegrasp.model_zoo.checkpoint import Checkpoint, save_checkpoint

    torch.manual_seed(0)
    model = build_model("yolo-gs", len(NAMES)).eval()
    ck = Checkpoint(model="yolo-gs", config=model.config, names=list(NAMES), shapes=list(SHAPES), imgsz=IMGSZ,
                    state_dict=model.state_dict())
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", ck)


@pytest.fixture(scope="session")
def synth_onnx(tmp_path_factory) -> Path:
    """yolo-gs for the 20 synthetic classes, untrained, exported to ONNX at 128x128 (needs torch and onnx).

    Through edgegrasp.export.export_onnx when that is importable, else
    torch.onnx.export (dynamo=False) with the contract metadata set here.
    """
    pytest.importorskip("torch")
    pytest.importorskip("onnx")
    import torch

    from edgegrasp.model_zoo import build_model
    from edgegrasp.model_zoo.checkpoint import Checkpoint, save_checkpoint
    from edgegrasp.synth import NAMES as SYNTH_NAMES, SHAPES as SYNTH_SHAPES

    shapes = [s.value if hasattr(s, "value") else str(s) for s in SYNTH_SHAPES]
    d = tmp_path_factory.mktemp("synth_model")
    torch.manual_seed(0)
    model = build_model("yolo-gs", len(SYNTH_NAMES)).eval()
    size = (128, 128)
    try:
        from edgegrasp.export import export_onnx
    except ImportError:
        export_onnx = None
    if export_onnx is not None:
        ck = Checkpoint(model="yolo-gs", config=model.config, names=list(SYNTH_NAMES), shapes=shapes, imgsz=size,
                        state_dict=model.state_dict())
        ckpt = save_checkpoint(d / "synth.pt", ck)
        return export_onnx(ckpt, d / "synth_fp32.onnx", "fp32", simplify=False)
    import onnx

    path = d / "synth_fp32.onnx"
    torch.onnx.export(model, torch.zeros(1, 3, *size), str(path), input_names=["images"], output_names=["predictions"],
                      opset_version=17, dynamo=False)
    m = onnx.load(str(path))
    meta = contract_metadata(SYNTH_NAMES, shapes, size, model="yolo-gs")
    del m.metadata_props[:]
    for k, v in meta.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(path))
    return path
