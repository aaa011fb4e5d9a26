"""Tiny untrained checkpoints (imgsz 64) and calibration images for the export tests.

Untrained PyTorch init shrinks activations layer by layer (every output would
be the head's bias); `realistic_stats` re-estimates the BatchNorm statistics
on a few scenes (gamma 0.8: at 1.0 a random net is chaotic, torch float32
itself then drifts 6e-4 from float64) and scales the prediction convs to
logits of std 1 (boxes 0.5), so outputs vary like a trained net's and the
FP32 / FP16 / INT8 comparisons mean something.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from edgegrasp.export.calibration import preprocess_image, synthetic_images
from edgegrasp.model_zoo import build_model
from edgegrasp.model_zoo.checkpoint import Checkpoint, save_checkpoint

# One torch thread: with the 2 cores shared, torch's OpenMP threads spin against the other
# processes and the same tiny forward passes took 10-50x longer.
torch.set_num_threads(1)

IMGSZ = (64, 64)
NAMES = ["plate", "bowl", "cup"]
SHAPES = ["circle", "circle", "irregular"]


def one_thread():
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return so


def scenes(n: int, imgsz=IMGSZ, seed: int = 0) -> np.ndarray:
    return np.stack([preprocess_image(img, imgsz) for img in synthetic_images(n, imgsz, seed)])


def realistic_stats(model: nn.Module, imgsz=IMGSZ) -> nn.Module:
    bns = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    saved = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    x = torch.from_numpy(scenes(4, imgsz, seed=1))
    model.train()
    with torch.no_grad():
        model(x)
        for m, mom in zip(bns, saved):
            m.momentum = mom
            m.weight.mul_(0.8)
    head = model.head
    preds = [(c, 0.5) for c in head.reg_preds] + [(c, 1.0) for c in list(head.obj_preds) + list(head.cls_preds)]
    outs = {}
    hooks = [c.register_forward_hook(lambda mod, i, o: outs.__setitem__(id(mod), o)) for c, _ in preds]
    model.eval()
    with torch.no_grad():
        model(x)
        for h in hooks:
            h.remove()
        for c, target in preds:
            o = outs[id(c)]
            c.weight.mul_(target / max(float((o - o.mean((0, 2, 3), keepdim=True)).std()), 1e-12))
    return model


def make_checkpoint(path: Path, name: str = "yolo-gs", imgsz=IMGSZ, extra: dict | None = None) -> Path:
    torch.manual_seed(0)
    model = realistic_stats(build_model(name, len(NAMES)), imgsz)
    ck = Checkpoint(model=name, config=model.config, names=NAMES, shapes=SHAPES, imgsz=tuple(imgsz),
                    state_dict=model.state_dict(), extra=extra or {})
    return save_checkpoint(path, ck)


@pytest.fixture(scope="session")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("export")


@pytest.fixture(scope="session")
def ckpt_path(workdir) -> Path:
    return make_checkpoint(workdir / "tiny.pt")


@pytest.fixture(scope="session")
def calib_dir(workdir) -> Path:
    d = workdir / "calib"
    d.mkdir()
    for i, img in enumerate(synthetic_images(6, (80, 96), seed=3)):
        cv2.imwrite(str(d / f"{i:02d}.png"), img)
    return d


@pytest.fixture(scope="session")
def data_yaml(workdir) -> Path:
    """A tiny YOLO dataset (4 train, 3 val scenes, one labelled box each)."""
    root = workdir / "ds"
    rng = np.random.default_rng(5)
    for split, n, seed in (("train", 4, 7), ("val", 3, 8)):
        (root / "images" / split).mkdir(parents=True)
        (root / "labels" / split).mkdir(parents=True)
        for i, img in enumerate(synthetic_images(n, (72, 88), seed=seed)):
            cv2.imwrite(str(root / "images" / split / f"{i}.png"), img)
            cx, cy, w, h = rng.uniform(0.3, 0.7, 2).tolist() + rng.uniform(0.2, 0.4, 2).tolist()
            (root / "labels" / split / f"{i}.txt").write_text(f"{i % 3} {cx:.4f} {cy:.4f} {w:.4f} {h:.4f}\n")
    yaml = root / "data.yaml"
    yaml.write_text("path: .\ntrain: images/train\nval: images/val\nnames: [plate, bowl, cup]\n")
    return yaml


@pytest.fixture(scope="session")
def exported(workdir, ckpt_path, calib_dir, data_yaml):
    """One full `edgegrasp export` run (fp32, fp16, int8 + TensorRT int8, verify, mAP, short benchmark):
    (output folder, the --json report). Most tests read its files."""
    from typer.testing import CliRunner

    from edgegrasp.cli import app

    out = workdir / "out"
    r = CliRunner().invoke(app, ["export", str(ckpt_path), "--out", str(out), "--precision", "fp32,fp16,int8",
                                 "--calib", str(calib_dir), "--val", str(data_yaml), "--max-map-drop", "100",
                                 "--bench-seconds", "0.2", "--json"])
    assert r.exit_code == 0, r.output
    return out, json.loads(r.stdout)


@pytest.fixture(scope="session")
def fp32_path(exported) -> Path:
    return exported[0] / "tiny_fp32.onnx"


@pytest.fixture(scope="session")
def fp16_path(exported) -> Path:
    return exported[0] / "tiny_fp16.onnx"


@pytest.fixture(scope="session")
def int8_path(exported) -> Path:
    return exported[0] / "tiny_int8.onnx"
