"""The shipped weights: trained here, committed, described in weights/MODEL_CARD.md.

`yolo-gs-relu-synth`: yolo-gs-relu (ReLU for SiLU) on the built-in synthetic dish
scenes (20 classes), the embedded default of the demo and the tests: INT8
mAP@0.5:0.95 0.790 on the synthetic validation split against yolo-gs-synth's
0.768, and about 1.3x faster in INT8 on a CPU, where a ReLU folds into the INT8
convolution and a SiLU costs two integer ops.
`yolo-gs-synth`: the paper's yolo-gs (SiLU) on the same scenes.
`yolo-gs-tableware`: yolo-gs on the tableware-real photos (8 classes).
Each ships as a checkpoint (`.pt`, needs the training extra) and as exported
ONNX files (`_fp32.onnx`, `_fp16.onnx`, `_int8.onnx`, as `edgegrasp export` names
them) that need only onnxruntime.
"""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent
DEFAULT_MODEL = "yolo-gs-relu-synth"
#: the zoo variant DEFAULT_MODEL is (`edgegrasp models`), for a recipe that rebuilds it
DEFAULT_VARIANT = "yolo-gs-relu"
PRECISIONS = ("fp32", "fp16", "int8")


def model_path(name: str = DEFAULT_MODEL, precision: str = "int8") -> Path:
    """Where a shipped ONNX model (precision fp32|fp16|int8) or checkpoint ("pt") lives, present or not."""
    if precision not in PRECISIONS + ("pt",):
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS + ('pt',))}, got {precision!r}")
    return WEIGHTS_DIR / (f"{name}.pt" if precision == "pt" else f"{name}_{precision}.onnx")


def shipped_model(name: str = DEFAULT_MODEL, precision: str = "int8") -> Path:
    """Path of a shipped model; FileNotFoundError listing what is shipped when it is absent."""
    path = model_path(name, precision)
    if not path.is_file():
        available = sorted(p.name for p in WEIGHTS_DIR.iterdir() if p.suffix in (".onnx", ".pt"))
        raise FileNotFoundError(f"no shipped model {path.name} in {WEIGHTS_DIR} (shipped: {', '.join(available) or 'none'})")
    return path
