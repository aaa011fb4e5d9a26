"""The exported model's `metadata_props`, as docs/CONTRACTS.md lists them (all values strings)."""

from __future__ import annotations

import json
import os
from typing import Any, Mapping, Sequence

import onnx

from edgegrasp import __version__
from edgegrasp.results import ShapeType

#: Contract preprocessing: letterbox pad 114, RGB, pixel / 255, centred.
PREPROCESS = {"letterbox_pad": 114, "channel_order": "RGB", "scale": 1.0 / 255.0, "center": True}
PRECISIONS = ("fp32", "fp16", "int8")


def contract_metadata(
    *,
    names: Sequence[str],
    shapes: Sequence[str] | None,
    imgsz: tuple[int, int],
    strides: Sequence[int],
    precision: str,
    model: str,
    source_sha256: str,
    dynamic_batch: bool,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, str]:
    """Every contract key, plus `extra` (values JSON-encoded unless already strings)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    shape_list = [ShapeType.parse(s).value for s in shapes] if shapes else []
    if len(shape_list) != len(names):
        shape_list = [_infer(n) for n in names]
    meta = {
        "names": json.dumps(list(names)),
        "imgsz": json.dumps([int(imgsz[0]), int(imgsz[1])]),
        "strides": json.dumps([int(s) for s in strides]),
        "preprocess": json.dumps(PREPROCESS),
        "shapes": json.dumps(shape_list),
        "precision": precision,
        "model": str(model),
        "source_sha256": str(source_sha256),
        "edgegrasp_version": __version__,
        "dynamic_batch": "true" if dynamic_batch else "false",
    }
    for k, v in (extra or {}).items():
        meta[k] = v if isinstance(v, str) else json.dumps(v)
    return meta


def _infer(name: str) -> str:
    try:
        from edgegrasp.datasets.shapes import infer_shape

        return ShapeType.parse(infer_shape(name)).value
    except Exception:
        return ShapeType.IRREGULAR.value


def set_metadata(model: onnx.ModelProto, meta: Mapping[str, str]) -> onnx.ModelProto:
    """Replace the model's metadata_props with `meta` (in place; returns the model)."""
    del model.metadata_props[:]
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = str(k), str(v)
    model.producer_name = "edgegrasp"
    model.producer_version = __version__
    return model


def get_metadata(model: onnx.ModelProto) -> dict[str, str]:
    return {p.key: p.value for p in model.metadata_props}


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    """metadata_props of a model file (weights are not loaded)."""
    return get_metadata(onnx.load(os.fspath(path), load_external_data=False))


def with_precision(meta: Mapping[str, str], precision: str, extra: Mapping[str, Any] | None = None) -> dict[str, str]:
    """A copy of FP32 metadata for another precision, with extra keys."""
    out = dict(meta)
    out["precision"] = precision
    for k, v in (extra or {}).items():
        out[k] = v if isinstance(v, str) else json.dumps(v)
    return out
