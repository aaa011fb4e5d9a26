"""Tiny real ONNX models (tests/conftest.py's `toy_models`, no torch): their output is a known constant.

predictions = P + 0 * ReduceMean(images), so the output depends on the input
(onnxruntime cannot fold it away) but equals P exactly.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import pytest

NAMES = ["plate", "bowl", "cup"]
SHAPES = ["circle", "ellipse", "irregular"]
TOY_ROWS = [(32, 32, 20, 10, 0.9, 0, 1.0), (16, 20, 8, 8, 0.8, 1, 0.9)]


def _build(
    toy,
    path: Path,
    preds: np.ndarray,
    names=NAMES,
    imgsz=(64, 64),
    dynamic_batch: bool = False,
    metadata: dict[str, str] | None = None,
    drop: tuple[str, ...] = (),
) -> Path:
    """A contract model predicting `preds` ([A, 5 + C] or [1, A, 5 + C]); `toy`: the toy_models fixture."""
    preds = np.asarray(preds, np.float32)
    if preds.ndim == 2:
        preds = preds[None]
    shapes = SHAPES[: len(names)] if len(names) <= 3 else ["irregular"] * len(names)
    meta = toy.contract_metadata(names, shapes, imgsz, dynamic_batch=dynamic_batch)
    meta.update(metadata or {})
    for k in drop:
        meta.pop(k, None)
    return toy.constant_onnx(path, preds, imgsz, meta, dynamic_batch=dynamic_batch)


@pytest.fixture
def make_model(tmp_path, toy_models) -> Callable[..., Path]:
    counter = iter(range(10_000))

    def factory(preds=None, name=None, **kw) -> Path:
        if preds is None:
            preds = toy_models.pred_rows(TOY_ROWS, len(NAMES), anchors=8)
        return _build(toy_models, tmp_path / (name or f"toy{next(counter)}.onnx"), preds, **kw)

    return factory


@pytest.fixture
def toy_model(make_model) -> Path:
    return make_model()


@pytest.fixture
def rows_to_preds(toy_models) -> Callable[..., np.ndarray]:
    """rows_to_preds(rows, num_classes=3, anchors=None): (cx, cy, w, h, obj, class_id, class_prob) rows -> [A, 5 + C]."""

    def pred_rows(rows, num_classes=len(NAMES), anchors=None) -> np.ndarray:
        return toy_models.pred_rows(rows, num_classes, anchors)

    return pred_rows


@pytest.fixture(scope="module")
def module_model(tmp_path_factory, toy_models) -> Path:
    """A toy model shared by a module's tests (e.g. one server for the daemon tests)."""
    preds = toy_models.pred_rows(TOY_ROWS, len(NAMES), anchors=8)
    return _build(toy_models, tmp_path_factory.mktemp("models") / "toy.onnx", preds)
