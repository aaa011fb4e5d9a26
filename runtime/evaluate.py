"""Evaluate an exported ONNX model on a dataset split through the runtime's own `Detector`.

    from edgegrasp.runtime.evaluate import evaluate_onnx
    result, predictions = evaluate_onnx("best_int8.onnx", "data.yaml")   # split "val"
    result.map50_95, result.per_class["bowl"].ap50

Every precision (FP32 / FP16 / INT8) is measured the way the robot runs it
(letterbox, onnxruntime, numpy NMS, boxes mapped back to the original image)
and the way `edgegrasp.model_zoo.validate.predict_dataset` measures a
PyTorch checkpoint: mAP over nearly all detections (MAP_CONF 0.001, NMS
MAP_IOU 0.6, up to MAP_MAX_DET 300 per image, multi-label: one box may count
for several classes, as COCO-style evaluators do; defined once in
`edgegrasp.runtime.nms`), with the runtime's box voting (`BOX_VOTE_IOU`). Precision / recall / F1 are then read at the
paper's operating point (score >= 0.5, matched at IoU >= 0.5) by
`edgegrasp.evaluation.evaluate`. torch-free.

`predict` is the one prediction loop for every such number (`edgegrasp eval`,
`export --val`, `edgegrasp report` and its robustness sweep): it takes any
detector with the runtime Detector's `detect(image, conf=, iou=, max_det=)`
(the bench's peer adapters are Detectors too).
"""

from __future__ import annotations

import os
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from edgegrasp.datasets import DetectionDataset, load_dataset, load_image
from edgegrasp.datasets.dataset import DatasetError
from edgegrasp.evaluation import EvalResult, evaluate
from edgegrasp.runtime.detector import Detector
from edgegrasp.runtime.nms import BOX_VOTE_IOU, MAP_CONF, MAP_IOU, MAP_MAX_DET, MAP_MULTI_LABEL

#: The mAP NMS settings as `predict` keywords: predict(det, data, **MAP_NMS).
MAP_NMS: Mapping[str, Any] = MappingProxyType(
    {"conf": MAP_CONF, "iou": MAP_IOU, "max_det": MAP_MAX_DET, "multi_label": MAP_MULTI_LABEL}
)
#: The P/R/F1 operating point: score >= 0.5, a match at IoU >= 0.5 (the paper's table).
OPERATING_CONF = 0.5
OPERATING_IOU = 0.5

Prediction = tuple[np.ndarray, np.ndarray, np.ndarray]


class NameMismatchError(ValueError):
    """The model's class names do not fit the dataset's."""


def check_names(model_names: Sequence[str], data_names: Sequence[str], allow_mismatch: bool = False,
                model_label: str = "model", data_label: str = "dataset") -> list[str]:
    """Raise NameMismatchError unless the class lists agree; return the names to evaluate with (the dataset's).

    A different number of classes is always an error (class ids could not be
    paired). Same count but different names is an error unless
    allow_mismatch (the ids are then paired by index).
    """
    m, d = [str(n) for n in model_names], [str(n) for n in data_names]
    if len(m) != len(d):
        raise NameMismatchError(
            f"{model_label} has {len(m)} classes {m} but {data_label} has {len(d)} {d}: "
            "evaluate a model trained on this dataset's classes"
        )
    if m != d and not allow_mismatch:
        diff = [f"{i}: {a!r} vs {b!r}" for i, (a, b) in enumerate(zip(m, d)) if a != b]
        raise NameMismatchError(
            f"class names differ between {model_label} {m} and {data_label} {d} ({'; '.join(diff)}); "
            "pass --allow-name-mismatch to pair them by class id"
        )
    return d


def _empty() -> Prediction:
    return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64)


def predict(
    detector: Any,
    data: DetectionDataset | Sequence[np.ndarray | None],
    batch: int = 8,
    progress: Callable[[int], None] | None = None,
    *,
    conf: float | None = None,
    iou: float | None = None,
    max_det: int | None = None,
    multi_label: bool | None = None,
) -> list[Prediction]:
    """Per image (xyxy original px, scores, class ids); an unreadable image (or None) yields none.

    detector: a runtime `Detector`, a bench peer adapter, or anything with
    `detect(image, conf=, iou=, max_det=)` taking a BGR image and returning
    Detections (xyxy / confidence / class_id). conf / iou / max_det /
    multi_label: the NMS settings (None: the detector's own; multi_label is
    passed only when given). data: a dataset (its images are read here) or
    BGR images in memory. A detector with `detect_batch` and a dynamic-batch
    model gets `batch` images per run.
    """
    settings = {k: v for k, v in (("conf", conf), ("iou", iou), ("max_det", max_det), ("multi_label", multi_label))
                if v is not None}
    info = getattr(detector, "info", None)
    batched = bool(getattr(info, "dynamic_batch", False)) and hasattr(detector, "detect_batch")
    step = max(1, int(batch)) if batched else 1
    in_memory = not isinstance(data, DetectionDataset)
    items = list(data) if in_memory else data.samples
    out: list[Prediction] = []
    for start in range(0, len(items), step):
        chunk = items[start : start + step]
        images: list[np.ndarray | None] = []
        for item in chunk:
            if in_memory:
                images.append(item)
                continue
            try:
                images.append(load_image(item.image))
            except DatasetError:
                images.append(None)
        good = [img for img in images if img is not None]
        if step > 1:
            dets = iter(detector.detect_batch(good, **settings) if good else [])
        else:
            dets = (detector.detect(img, **settings) for img in good)
        for img in images:
            if img is None:
                out.append(_empty())
                continue
            d = next(dets)
            out.append((d.xyxy, d.confidence, d.class_id))
        if progress is not None:
            progress(len(chunk))
    return out


#: The name `edgegrasp eval` and older callers use.
predict_onnx = predict


def evaluate_onnx(
    model_path: str | os.PathLike | Detector,
    data: DetectionDataset | str | os.PathLike,
    conf: float = MAP_CONF,
    iou: float = MAP_IOU,
    threads: int | None = None,
    progress: Callable[[int], None] | None = None,
    *,
    split: str = "val",
    multi_label: bool = MAP_MULTI_LABEL,
    max_det: int = MAP_MAX_DET,
    allow_name_mismatch: bool = False,
    operating_conf: float = OPERATING_CONF,
    operating_iou: float = OPERATING_IOU,
    simulate_qdq: bool = False,
    vote_iou: float = BOX_VOTE_IOU,
) -> tuple[EvalResult, list[Prediction]]:
    """mAP etc. of an exported model on `data` (a DetectionDataset, or a data.yaml / COCO / VOC path + split).

    conf / iou / max_det / multi_label: the NMS settings (mAP wants nearly
    every box: the MAP_* defaults). model_path may be an open Detector (or
    peer adapter); it is run with these settings. progress(n) is called after
    every n images. simulate_qdq, vote_iou: see Detector (for a model given by path).
    Raises ModelError (bad model), DatasetError (bad data), NameMismatchError.
    """
    ds = data if isinstance(data, DetectionDataset) else load_dataset(data, split)
    if isinstance(model_path, Detector):
        det = model_path
    else:
        det = Detector(model_path, threads=threads, conf=conf, iou=iou, max_det=max_det, multi_label=multi_label,
                       simulate_qdq=simulate_qdq, vote_iou=vote_iou)
    where = os.fspath(data) if not isinstance(data, DetectionDataset) else (str(ds.root) if ds.root else "the dataset")
    names = check_names(det.names, ds.names, allow_name_mismatch, f"model {det.info.path}", f"dataset {where}")
    preds = predict(det, ds, conf=conf, iou=iou, max_det=max_det, multi_label=multi_label, progress=progress)
    return evaluate(ds, preds, names=names, conf=operating_conf, iou=operating_iou), preds


__all__ = [
    "BOX_VOTE_IOU",
    "MAP_CONF",
    "MAP_IOU",
    "MAP_MAX_DET",
    "MAP_MULTI_LABEL",
    "MAP_NMS",
    "OPERATING_CONF",
    "OPERATING_IOU",
    "NameMismatchError",
    "check_names",
    "evaluate_onnx",
    "predict",
    "predict_onnx",
]
