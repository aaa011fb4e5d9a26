"""Evaluate an exported ONNX model on a dataset split through the runtime's own `Detector`.

    from edgegrasp.runtime.evaluate import evaluate_onnx
    result, predictions = evaluate_onnx("best_int8.onnx", "data.yaml")   # split "val"
    result.map50_95, result.per_class["bowl"].ap50

Every precision (FP32 / FP16 / INT8) is measured the way the robot runs it
(letterbox, onnxruntime, numpy NMS, boxes mapped back to the original image)
and the way `edgegrasp.model_zoo.validate.predict_dataset` measures a
PyTorch checkpoint: mAP over nearly all detections (conf 0.001, NMS IoU 0.6,
multi-label: one box may count for several classes, as COCO-style
evaluators do). Precision / recall / F1 are then read at the paper's
operating point (score >= 0.5, matched at IoU >= 0.5) by
`edgegrasp.evaluation.evaluate`. torch-free.
"""

from __future__ import annotations

import os
from typing import Callable, Sequence

import numpy as np

from edgegrasp.datasets import DetectionDataset, load_dataset, load_image
from edgegrasp.datasets.dataset import DatasetError
from edgegrasp.evaluation import EvalResult, evaluate
from edgegrasp.runtime.detector import Detector

#: Thresholds for mAP (the same as model_zoo.validate's MAP_CONF / MAP_IOU).
MAP_CONF = 0.001
MAP_IOU = 0.6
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


def predict_onnx(
    detector: Detector,
    data: DetectionDataset,
    batch: int = 8,
    progress: Callable[[int], None] | None = None,
) -> list[Prediction]:
    """Per image (xyxy original px, scores, class ids) with the detector's thresholds; unreadable images yield none."""
    out: list[Prediction] = []
    step = max(1, int(batch)) if detector.info.dynamic_batch else 1
    for start in range(0, len(data), step):
        chunk = data.samples[start : start + step]
        images, ok = [], []
        for s in chunk:
            try:
                images.append(load_image(s.image, rgb=True))
                ok.append(True)
            except DatasetError:
                ok.append(False)
        dets = iter(detector.detect_batch(images, color="rgb") if images else [])
        for good in ok:
            if not good:
                out.append(_empty())
                continue
            d = next(dets)
            out.append((d.xyxy, d.confidence, d.class_id))
        if progress is not None:
            progress(len(chunk))
    return out


def evaluate_onnx(
    model_path: str | os.PathLike | Detector,
    data: DetectionDataset | str | os.PathLike,
    conf: float = MAP_CONF,
    iou: float = MAP_IOU,
    threads: int | None = None,
    progress: Callable[[int], None] | None = None,
    *,
    split: str = "val",
    multi_label: bool = True,
    max_det: int = 300,
    allow_name_mismatch: bool = False,
    operating_conf: float = OPERATING_CONF,
    operating_iou: float = OPERATING_IOU,
) -> tuple[EvalResult, list[Prediction]]:
    """mAP etc. of an exported model on `data` (a DetectionDataset, or a data.yaml / COCO / VOC path + split).

    conf / iou: the detector's score threshold and NMS IoU (mAP wants nearly
    every box: 0.001 / 0.6). progress(n) is called after every n images.
    Raises ModelError (bad model), DatasetError (bad data), NameMismatchError.
    """
    ds = data if isinstance(data, DetectionDataset) else load_dataset(data, split)
    if isinstance(model_path, Detector):
        det = model_path
        det.conf, det.iou, det.max_det, det.multi_label = conf, iou, max_det, multi_label
    else:
        det = Detector(model_path, threads=threads, conf=conf, iou=iou, max_det=max_det, multi_label=multi_label)
    where = os.fspath(data) if not isinstance(data, DetectionDataset) else (str(ds.root) if ds.root else "the dataset")
    names = check_names(det.names, ds.names, allow_name_mismatch, f"model {det.info.path}", f"dataset {where}")
    preds = predict_onnx(det, ds, progress=progress)
    return evaluate(ds, preds, names=names, conf=operating_conf, iou=operating_iou), preds


__all__ = [
    "MAP_CONF",
    "MAP_IOU",
    "OPERATING_CONF",
    "OPERATING_IOU",
    "NameMismatchError",
    "check_names",
    "evaluate_onnx",
    "predict_onnx",
]
