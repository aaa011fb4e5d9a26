"""Tiny models and a tiny dataset for the bench / report tests (no downloads, seconds to build).

- `make_toy(...)`: an onnx.helper graph in the edgegrasp contract whose output
  is a known constant (predictions = P + 0 * mean(images): tests/conftest.py's
  `toy_models`), with any metadata (e.g. "model": "yolo-gs-ghost");
- `onnx_const(...)`: the same trick with any output, e.g. a peer's raw layout;
- `tiny_data`: a 3-image synthetic val split (96x96) with the 20 catalogue classes;
- `exported_model`: a real untrained yolo-gs checkpoint exported through
  edgegrasp.export at 64x64 (skipped where torch / the export package is missing).
"""

from __future__ import annotations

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
def truth_preds(tiny_data, names, preds_of) -> np.ndarray:
    """Constant predictions that hit the first val image's boxes (mapped 96 -> 64 input px): nonzero mAP."""
    from edgegrasp.datasets import load_dataset

    ds = load_dataset(tiny_data, "val")
    s = ds.samples[0]
    r = IMGSZ[0] / 96.0
    rows = []
    for b, c in zip(s.boxes, s.class_ids):
        x1, y1, x2, y2 = (float(v) * r for v in b)
        rows.append(((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1, 0.95, int(c), 0.9))
    return preds_of(rows, len(names))


@pytest.fixture(scope="session")
def make_toy(bench_dir, names, truth_preds, toy_models) -> Callable[..., Path]:
    counter = iter(range(10_000))

    def factory(model: str = "toy", precision: str = "fp32", preds: np.ndarray | None = None,
                name: str | None = None, folder: Path | None = None) -> Path:
        meta = toy_models.contract_metadata(names, _shapes(), IMGSZ, model, precision)
        path = (folder or bench_dir / "models") / (name or f"{model}-{next(counter)}-{precision}.onnx")
        return toy_models.constant_onnx(path, truth_preds if preds is None else preds, IMGSZ, meta)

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
def onnx_const(toy_models) -> Callable[..., Path]:
    """onnx_const(path, out, imgsz=IMGSZ, metadata=None, output_name="predictions"): a model whose output is `out`."""
    return toy_models.constant_onnx


@pytest.fixture(scope="session")
def preds_of(toy_models) -> Callable[..., np.ndarray]:
    """preds_of(rows, num_classes, anchors=16): (cx, cy, w, h, obj, class_id, prob) rows in input px -> [1, A, 5 + C]."""

    def contract_preds(rows, num_classes: int, anchors: int = 16) -> np.ndarray:
        return toy_models.pred_rows(rows, num_classes, anchors)[None]

    return contract_preds
