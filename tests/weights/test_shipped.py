"""Every shipped model file: loads in onnxruntime, carries the contract, runs, and its export record
agrees with what the model card promises (INT8 within 1 point of FP32, FP16 within 0.2)."""

from __future__ import annotations

import json
import re

import numpy as np
import onnxruntime as ort
import pytest

from edgegrasp.export.metadata import read_metadata
from edgegrasp.weights import DEFAULT_MODEL, DEFAULT_VARIANT, PRECISIONS, WEIGHTS_DIR

NAMES = sorted(p.name[: -len("_export.json")] for p in WEIGHTS_DIR.glob("*_export.json"))


def test_default_model_is_shipped():
    """The embedded default is shipped in every precision, and DEFAULT_VARIANT names the network it is."""
    assert DEFAULT_MODEL in NAMES
    for precision in PRECISIONS:
        assert read_metadata(WEIGHTS_DIR / f"{DEFAULT_MODEL}_{precision}.onnx")["model"] == DEFAULT_VARIANT


@pytest.mark.parametrize("name", NAMES)
def test_every_precision_loads_and_runs(name):
    card = (WEIGHTS_DIR / "MODEL_CARD.md").read_text()
    assert f"## {name} " in card, f"{name} has no section in weights/MODEL_CARD.md"
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    for precision in PRECISIONS:
        path = WEIGHTS_DIR / f"{name}_{precision}.onnx"
        meta = read_metadata(path)
        assert meta["precision"] == precision
        names, (h, w) = json.loads(meta["names"]), json.loads(meta["imgsz"])
        assert len(json.loads(meta["shapes"])) == len(names)
        s = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        out = s.run(None, {s.get_inputs()[0].name: np.full((1, 3, h, w), 0.5, np.float32)})[0]
        anchors = sum((h // st) * (w // st) for st in json.loads(meta["strides"]))
        assert out.shape == (1, anchors, 5 + len(names)) and np.isfinite(out).all()


@pytest.mark.parametrize("name", NAMES)
def test_export_record_meets_the_precision_budgets(name):
    rec = json.loads((WEIGHTS_DIR / f"{name}_export.json").read_text())
    acc = {k: v["map50_95"] for k, v in rec["accuracy"].items()}
    assert acc["fp32"] > 0
    assert acc["fp32"] - acc["int8"] <= 0.01
    assert abs(acc["fp32"] - acc["fp16"]) <= 0.002
    assert rec["verify"]["fp32_vs_torch"]["ok"]
    # the files the record names are the shipped ones (same size to 10 kB)
    for f in rec["files"]:
        shipped = WEIGHTS_DIR / re.sub(r"^.*/", "", f["path"])
        assert shipped.is_file() and abs(shipped.stat().st_size / 1e6 - f["size_mb"]) < 0.01
