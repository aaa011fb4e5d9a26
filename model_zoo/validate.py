"""Evaluate a PyTorch model on a dataset split exactly as the runtime would (letterbox, NMS, mapping back)."""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from edgegrasp.datasets import DetectionDataset, load_image
from edgegrasp.datasets.dataset import DatasetError
from edgegrasp.runtime.nms import BOX_VOTE_IOU, MAP_CONF, MAP_IOU, MAP_MAX_DET, MAP_MULTI_LABEL, postprocess
from edgegrasp.runtime.preprocess import letterbox

# mAP is computed over nearly all detections, as COCO does, with the NMS settings
# `edgegrasp eval` uses for exported models (MAP_*, defined in runtime.nms); the
# paper's P/R/F1 operating point is applied by the evaluator.


@torch.no_grad()
def predict_dataset(
    model: torch.nn.Module,
    data: DetectionDataset,
    imgsz: int | tuple[int, int],
    conf: float = MAP_CONF,
    iou: float = MAP_IOU,
    batch: int = 8,
    progress: Callable[[int], None] | None = None,
    vote_iou: float = BOX_VOTE_IOU,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per image (xyxy original px, scores, class ids); an unreadable image yields no detections.
    vote_iou: box voting after NMS, as the runtime's Detector does (0 = off)."""
    was_training = model.training
    model.eval()
    results: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    try:
        for start in range(0, len(data), batch):
            chunk = data.samples[start : start + batch]
            tensors, transforms, ok = [], [], []
            for s in chunk:
                try:
                    img = load_image(s.image, rgb=True)
                except DatasetError:
                    ok.append(False)
                    continue
                chw, t = letterbox(img, imgsz)
                tensors.append(chw)
                transforms.append(t)
                ok.append(True)
            preds = model(torch.from_numpy(np.stack(tensors))).numpy() if tensors else []
            j = 0
            for good in ok:
                if not good:
                    results.append((np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64)))
                    continue
                xyxy, scores, cls = postprocess(preds[j], conf=conf, iou=iou, max_det=MAP_MAX_DET,
                                                multi_label=MAP_MULTI_LABEL, vote_iou=vote_iou)
                results.append((transforms[j].to_original(xyxy), scores, cls))
                j += 1
            if progress:
                progress(len(chunk))
    finally:
        model.train(was_training)
    return results


def evaluate_model(model: torch.nn.Module, data: DetectionDataset, imgsz, **kwargs):
    """mAP etc. of a PyTorch model on `data` (an `edgegrasp.evaluation.EvalResult`)."""
    from edgegrasp.evaluation import evaluate

    preds = predict_dataset(model, data, imgsz, **kwargs)
    return evaluate(data, preds, names=data.names)
