"""Fixtures for the eval and demo CLI tests.

Toy ONNX models from tests/conftest.py's `toy_models` (onnx.helper):
predictions = P + 0 * ReduceMean(images), so the output is the constant P
(known boxes and scores) whatever the image. A tiny YOLO dataset whose
labels equal those boxes gives known metrics. A real (untrained) yolo-gs
model exported to ONNX and a tiny checkpoint cover the torch paths.
"""

from __future__ import annotations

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


def _build(toy, path: Path, rows=TOY_ROWS, names=NAMES, shapes=SHAPES, imgsz=IMGSZ, anchors: int | None = 8) -> Path:
    """A contract model predicting `rows` (see TOY_ROWS); `toy`: the toy_models fixture."""
    preds = toy.pred_rows(rows, len(names), anchors)[None]
    return toy.constant_onnx(path, preds, imgsz, toy.contract_metadata(names, shapes, imgsz))


def yolo_row(cid: int, cx: float, cy: float, w: float, h: float, size=IMGSZ) -> str:
    H, W = size
    return f"{cid} {cx / W:.6f} {cy / H:.6f} {w / W:.6f} {h / H:.6f}\n"


@pytest.fixture
def make_toy_model(tmp_path, toy_models):
    """make_toy_model(rows, names=NAMES, shapes=None, imgsz=IMGSZ, anchors=8, file="toyN.onnx") -> path."""
    counter = iter(range(10_000))

    def make(rows=TOY_ROWS, names=NAMES, shapes=None, imgsz=IMGSZ, anchors=8, file=None) -> Path:
        shapes = list(shapes) if shapes is not None else ["irregular"] * len(names)
        path = tmp_path / (file or f"toy{next(counter)}.onnx")
        return _build(toy_models, path, rows, names, shapes, imgsz, anchors)

    return make


@pytest.fixture
def toy_onnx(tmp_path, toy_models) -> Path:
    """3-class toy model: a plate at (32, 32, 20, 10) score 0.9 and a bowl at (16, 20, 8, 8) score 0.72."""
    return _build(toy_models, tmp_path / "toy.onnx")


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
def synth_onnx(tmp_path_factory, toy_models) -> Path:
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
    meta = toy_models.contract_metadata(SYNTH_NAMES, shapes, size, model="yolo-gs")
    del m.metadata_props[:]
    for k, v in meta.items():
        m.metadata_props.add(key=k, value=v)
    onnx.save(m, str(path))
    return path
