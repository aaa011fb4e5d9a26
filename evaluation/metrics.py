"""Detection metrics through faster-coco-eval's COCO / COCOeval_faster (no AP code of our own).

`evaluate(gt, predictions, names)` returns an `EvalResult` with:

- mAP@0.5:0.95, mAP@0.5, mAP@0.75 and per-class AP: COCO's 101-point
  interpolated AP, area range "all", up to `max_dets` detections per image
  (COCOeval's own numbers). A class without ground truth has AP nan: it is
  left out of the means and reported as null.
- precision, recall, F1 per class and overall at one operating point
  (detections with score >= `conf`, matched at IoU >= `iou`, 0.5 and 0.5 by
  default, the paper's P/R/F1 table). The matching is COCOeval's (a second
  run with that single IoU threshold on the kept detections). Overall P and R
  are means over the classes that have ground truth (as Ultralytics reports
  them) and F1 = 2PR / (P + R); `micro` holds the pooled TP/FP/FN figures.
- a PR curve per class at IoU 0.5 (COCO's interpolated precision at 101
  recall points, with the score reached at each) for plots.

Predictions are expected after NMS (the caller's job). Boxes are xyxy pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from faster_coco_eval import COCO, COCOeval_faster

from edgegrasp.datasets.dataset import DetectionDataset, Sample

COCO_STAT_NAMES = (
    "AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large",
    "AR1", "AR10", "AR100", "AR_small", "AR_medium", "AR_large",
)


def _quiet(*_args: Any, **_kwargs: Any) -> None:
    pass


def _nan_to_none(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass
class ClassMetrics:
    """One class: AP (nan without ground truth) and counts / P / R / F1 at the operating point."""

    name: str
    n_gt: int
    ap50_95: float
    ap50: float
    ap75: float
    n_pred: int  # detections with score >= conf
    tp: int
    fp: int
    fn: int
    precision: float  # nan when the class has neither ground truth nor detections
    recall: float  # nan without ground truth
    f1: float

    def to_dict(self) -> dict:
        return {
            "ap50_95": _nan_to_none(self.ap50_95), "ap50": _nan_to_none(self.ap50), "ap75": _nan_to_none(self.ap75),
            "precision": _nan_to_none(self.precision), "recall": _nan_to_none(self.recall),
            "f1": _nan_to_none(self.f1), "n_gt": self.n_gt, "n_pred": self.n_pred,
            "tp": self.tp, "fp": self.fp, "fn": self.fn,
        }


@dataclass
class PRCurve:
    """Interpolated precision at each recall point (IoU 0.5) and the lowest score reaching it (0 past the end)."""

    recall: np.ndarray
    precision: np.ndarray
    score: np.ndarray

    def to_dict(self) -> dict:
        return {k: [round(float(v), 6) for v in getattr(self, k)] for k in ("recall", "precision", "score")}


@dataclass
class EvalResult:
    names: list[str]
    map50_95: float
    map50: float
    map75: float
    precision: float
    recall: float
    f1: float
    per_class: dict[str, ClassMetrics]
    curves: dict[str, PRCurve]
    conf: float
    iou: float
    n_images: int
    micro: dict[str, float] = field(default_factory=dict)
    coco_stats: dict[str, float] = field(default_factory=dict)

    def to_dict(self, curves: bool = False) -> dict:
        d = {
            "map50_95": _nan_to_none(self.map50_95),
            "map50": _nan_to_none(self.map50),
            "map75": _nan_to_none(self.map75),
            "precision": _nan_to_none(self.precision),
            "recall": _nan_to_none(self.recall),
            "f1": _nan_to_none(self.f1),
            "per_class": {name: m.to_dict() for name, m in self.per_class.items()},
            "conf": self.conf,
            "iou": self.iou,
            "n_images": self.n_images,
            "micro": {k: _nan_to_none(v) if isinstance(v, float) else v for k, v in self.micro.items()},
            "coco_stats": {k: _nan_to_none(v) for k, v in self.coco_stats.items()},
        }
        if curves:
            d["curves"] = {name: c.to_dict() for name, c in self.curves.items()}
        return d


# ---------------------------------------------------------------------------- inputs


def _gt_arrays(item: Any) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(item, Sample):
        return item.boxes.astype(np.float64), item.class_ids
    if isinstance(item, Mapping):
        boxes = item.get("boxes", item.get("xyxy"))
        ids = item.get("class_ids", item.get("class_id"))
    else:
        boxes, ids = item
    return np.asarray(boxes, np.float64).reshape(-1, 4), np.asarray(ids, np.int64).reshape(-1)


def _pred_arrays(item: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if item is None:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64)
    if hasattr(item, "xyxy") and hasattr(item, "confidence"):  # edgegrasp.results.Detections
        boxes, scores, ids = item.xyxy, item.confidence, item.class_id
    elif isinstance(item, Mapping):
        boxes = item.get("xyxy", item.get("boxes"))
        scores = item.get("scores", item.get("confidence"))
        ids = item.get("class_ids", item.get("class_id"))
    else:
        boxes, scores, ids = item
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    scores = np.asarray(scores, np.float64).reshape(-1)
    ids = np.asarray(ids, np.int64).reshape(-1)
    if not len(boxes) == len(scores) == len(ids):
        raise ValueError(f"prediction arrays disagree in length: {len(boxes)} boxes, {len(scores)} scores, "
                         f"{len(ids)} class ids")
    return boxes, scores, ids


def _xywh(b: np.ndarray) -> list[float]:
    return [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]


def _gt_coco(gts: list[tuple[np.ndarray, np.ndarray]], sizes: list[tuple[int, int]], names: Sequence[str]) -> dict:
    images, anns = [], []
    for i, ((boxes, ids), (w, h)) in enumerate(zip(gts, sizes)):
        images.append({"id": i + 1, "width": int(w), "height": int(h), "file_name": str(i + 1)})
        for b, c in zip(boxes, ids):
            if not 0 <= c < len(names):
                raise ValueError(f"ground truth of image {i} has class id {c}, outside 0..{len(names) - 1}")
            bb = _xywh(b)
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": int(c) + 1, "bbox": bb,
                         "area": bb[2] * bb[3], "iscrowd": 0})
    cats = [{"id": k + 1, "name": n} for k, n in enumerate(names)]
    return {"images": images, "annotations": anns, "categories": cats}


def _dets_coco(preds: list[tuple[np.ndarray, np.ndarray, np.ndarray]], n_classes: int, max_dets: int,
               min_score: float = -math.inf) -> list[dict]:
    out = []
    for i, (boxes, scores, ids) in enumerate(preds):
        if len(ids) and (ids.min() < 0 or ids.max() >= n_classes):
            raise ValueError(f"predictions of image {i} hold class ids outside 0..{n_classes - 1}")
        keep = scores >= min_score
        for c in np.unique(ids[keep]):
            idx = np.flatnonzero(keep & (ids == c))
            idx = idx[np.argsort(-scores[idx], kind="stable")][:max_dets]  # COCOeval's per-class cap
            for j in idx:
                out.append({"image_id": i + 1, "category_id": int(c) + 1, "bbox": _xywh(boxes[j]),
                            "score": float(scores[j])})
    return out


def _run(gt: dict, dets: list[dict], *, iou_thrs: Sequence[float] | None, max_dets: int, single_area: bool):
    coco_gt = COCO(gt, print_function=_quiet)
    coco_dt = coco_gt.loadRes(dets)
    ev = COCOeval_faster(coco_gt, coco_dt, "bbox", print_function=_quiet)
    ev.params.maxDets = [1, 10, max_dets] if not single_area else [max_dets]
    if iou_thrs is not None:
        ev.params.iouThrs = np.asarray(iou_thrs, np.float64)
    if single_area:
        ev.params.areaRng = [[0.0, 1e10]]
        ev.params.areaRngLbl = ["all"]
    ev.evaluate()
    ev.accumulate()
    return ev, coco_dt


# ---------------------------------------------------------------------------- evaluate


def evaluate(
    gt: DetectionDataset | Sequence[Any],
    predictions: Sequence[Any],
    names: Sequence[str] | None = None,
    *,
    conf: float = 0.5,
    iou: float = 0.5,
    max_dets: int = 100,
) -> EvalResult:
    """Score predictions against ground truth, one entry per image in the same order.

    gt: a DetectionDataset, or per image a (boxes xyxy [N, 4], class_ids [N])
    pair (or a Sample, or a dict with boxes/class_ids). predictions: per image
    (xyxy [M, 4], scores [M], class_ids [M]), an edgegrasp Detections, a dict
    with xyxy/scores/class_ids, or None for no detections. names: class names
    (default: the dataset's).
    """
    if isinstance(gt, DetectionDataset):
        names = list(gt.names) if names is None else list(names)
        items = list(gt.samples)
    else:
        items = list(gt)
    if names is None:
        raise ValueError("names are required when gt is not a DetectionDataset")
    names = [str(n) for n in names]
    if len(set(names)) != len(names):
        raise ValueError(f"class names must be unique: {names}")
    if len(predictions) != len(items):
        raise ValueError(f"predictions for {len(predictions)} images but ground truth for {len(items)}")
    gts = [_gt_arrays(x) for x in items]
    preds = [_pred_arrays(p) for p in predictions]
    sizes = []
    for x, (boxes, _), (pboxes, _, _) in zip(items, gts, preds):
        if isinstance(x, Sample) and x.width and x.height:
            sizes.append((x.width, x.height))
        else:
            ext = np.concatenate([boxes, pboxes]).max(0) if len(boxes) + len(pboxes) else np.ones(4)
            sizes.append((max(1, int(math.ceil(ext[2]))), max(1, int(math.ceil(ext[3])))))
    k = len(names)
    gt_dict = _gt_coco(gts, sizes, names)

    # 1) COCO AP over IoU 0.50:0.95
    ev, _ = _run(gt_dict, _dets_coco(preds, k, max_dets), iou_thrs=None, max_dets=max_dets, single_area=False)
    ev.summarize()
    stats = [float(v) for v in ev.stats[: len(COCO_STAT_NAMES)]]
    coco_stats = {n: (math.nan if v < 0 else v) for n, v in zip(COCO_STAT_NAMES, stats)}
    prec = ev.eval["precision"][:, :, :, 0, -1]  # [T, R, K], -1 where a class has no ground truth
    score = ev.eval["scores"][:, :, :, 0, -1]
    thrs = np.asarray(ev.params.iouThrs)
    t50, t75 = int(np.argmin(abs(thrs - 0.5))), int(np.argmin(abs(thrs - 0.75)))
    rec_pts = np.asarray(ev.params.recThrs)

    # 2) operating point: detections with score >= conf, matched at one IoU threshold
    ev2, dt2 = _run(gt_dict, _dets_coco(preds, k, max_dets, min_score=conf), iou_thrs=[iou], max_dets=max_dets,
                    single_area=True)
    tp_ids = {int(key.split("_", 1)[0]) for key in ev2.eval.get("matched", {})}
    n_pred = np.zeros(k, np.int64)
    tp = np.zeros(k, np.int64)
    for dt_id, ann in dt2.anns.items():
        c = ann["category_id"] - 1
        n_pred[c] += 1
        tp[c] += dt_id in tp_ids
    n_gt = np.zeros(k, np.int64)
    for _, ids in gts:
        np.add.at(n_gt, ids, 1)

    per_class: dict[str, ClassMetrics] = {}
    curves: dict[str, PRCurve] = {}
    for c, name in enumerate(names):
        p_c = prec[:, :, c]
        has = bool((p_c > -1).all()) and n_gt[c] > 0
        ap_t = p_c.mean(1) if has else np.full(len(thrs), math.nan)
        precision = tp[c] / n_pred[c] if n_pred[c] else (0.0 if n_gt[c] else math.nan)
        recall = tp[c] / n_gt[c] if n_gt[c] else math.nan
        f1 = _f1(precision, recall)
        per_class[name] = ClassMetrics(
            name, int(n_gt[c]), float(ap_t.mean()), float(ap_t[t50]), float(ap_t[t75]),
            int(n_pred[c]), int(tp[c]), int(n_pred[c] - tp[c]), int(n_gt[c] - tp[c]),
            float(precision), float(recall), float(f1),
        )
        if has:
            curves[name] = PRCurve(rec_pts.copy(), p_c[t50].astype(np.float64), score[t50, :, c].astype(np.float64))

    with_gt = [m for m in per_class.values() if m.n_gt > 0]
    mp = float(np.mean([m.precision for m in with_gt])) if with_gt else math.nan
    mr = float(np.mean([m.recall for m in with_gt])) if with_gt else math.nan
    tp_all, pred_all, gt_all = int(tp.sum()), int(n_pred.sum()), int(n_gt.sum())
    micro_p = tp_all / pred_all if pred_all else (0.0 if gt_all else math.nan)
    micro_r = tp_all / gt_all if gt_all else math.nan
    micro = {"precision": float(micro_p), "recall": float(micro_r), "f1": float(_f1(micro_p, micro_r)),
             "tp": tp_all, "fp": pred_all - tp_all, "fn": gt_all - tp_all, "n_gt": gt_all, "n_pred": pred_all}
    return EvalResult(
        names=names,
        map50_95=coco_stats["AP"] if gt_all else math.nan,
        map50=coco_stats["AP50"] if gt_all else math.nan,
        map75=coco_stats["AP75"] if gt_all else math.nan,
        precision=mp, recall=mr, f1=float(_f1(mp, mr)),
        per_class=per_class, curves=curves, conf=float(conf), iou=float(iou), n_images=len(items),
        micro=micro, coco_stats=coco_stats,
    )


def _f1(p: float, r: float) -> float:
    if math.isnan(p) or math.isnan(r):
        return math.nan
    return 2 * p * r / (p + r) if p + r > 0 else 0.0
