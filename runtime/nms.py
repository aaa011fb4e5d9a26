"""Decoding of the model's predictions and class-aware NMS, in numpy.

Conventions (the brute-force reference in tests/runtime/test_nms.py uses the same):
- score = objectness * class probability; a candidate is kept when score >= conf;
- a box is suppressed by a higher-scoring kept box of the same class when
  their IoU is > iou (strictly); boxes of different classes never suppress
  each other;
- ties in score are broken by the lower candidate index (stable sort);
- IoU uses continuous coordinates (area = (x2 - x1) * (y2 - y1), no +1);
- box voting (`postprocess(vote_iou=...)`, `BOX_VOTE_IOU`): after NMS each kept
  box is replaced by the score-weighted mean of itself and the candidates of its
  class that overlap it by IoU >= vote_iou and overlap no other kept box more
  (a candidate belongs to the kept box it overlaps most; kept boxes never pull
  each other). Scores, classes and the order stay those of NMS.
"""

from __future__ import annotations

import numpy as np

from edgegrasp.datasets.dataset import box_iou

MAX_NMS_CANDIDATES = 30000

#: NMS settings for mAP: the one definition behind `edgegrasp eval`, `edgegrasp export --val`,
#: `edgegrasp report` and model_zoo's validation (runtime.evaluate re-exports them). Nearly every
#: box, as COCO-style evaluators want; multi-label: one box may count for several classes.
MAP_CONF = 0.001
MAP_IOU = 0.6
MAP_MAX_DET = 300
MAP_MULTI_LABEL = True


BOX_VOTE_IOU = 0.65
"""Box voting's IoU (0 = the kept boxes as NMS left them). The network's neighbouring anchors each
regress the same object's box with their own error; their score-weighted mean is the better box.
On the synthetic validation split (300 images), yolo-gs-relu-synth INT8 (run 3's file, the one shipped when
the IoU was chosen; the current file: 0.7712 -> 0.7904), mAP@0.5:0.95 / @0.5 / @0.75:
plain NMS 0.7549 / 0.9694 / 0.8460; voting at 0.65: 0.7752 / 0.9683 / 0.8556 (0.6 / 0.7 / 0.75 / 0.8:
0.7749 / 0.7754 / 0.7749 / 0.7738: flat); yolo-gs-synth INT8 0.7503 -> 0.7682, yolo-gs-tableware INT8
on the real photos 0.2779 -> 0.2882 (`edgegrasp eval --vote-iou 0` gives the plain figures). The grasp
points follow the boxes: see `grasp/extract.py`. Cost at the runtime's conf 0.25: NMS 0.61 -> 0.75 ms
median per frame (8 synthetic scenes, yolo-gs-relu-synth INT8, the two settings alternating)."""

VOTE_CHUNK = 1024
"""Box voting compares the kept boxes with at most this many candidates at a time (memory)."""

MATRIX_NMS_MAX = 1024
"""Up to this many candidates the pairwise IoU matrix is computed at once (fast, O(K^2) memory)."""


def _pairwise_iou(b: np.ndarray) -> np.ndarray:
    x1, y1, x2, y2 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    areas = (x2 - x1) * (y2 - y1)
    iw = np.minimum(x2[:, None], x2[None, :]) - np.maximum(x1[:, None], x1[None, :])
    ih = np.minimum(y2[:, None], y2[None, :]) - np.maximum(y1[:, None], y1[None, :])
    inter = np.maximum(iw, 0) * np.maximum(ih, 0)
    union = areas[:, None] + areas[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def _greedy_matrix(boxes: np.ndarray, order: np.ndarray, iou: float, limit: int, class_ids=None) -> list[int]:
    b = boxes[order]
    over = _pairwise_iou(b) > iou
    if class_ids is not None:
        c = class_ids[order]
        over &= c[:, None] == c[None, :]
    suppressed = np.zeros(len(order), dtype=bool)
    keep: list[int] = []
    for k in range(len(order)):
        if suppressed[k]:
            continue
        keep.append(int(order[k]))
        if len(keep) >= limit:
            break
        suppressed |= over[k]
    return keep


def _greedy_loop(boxes: np.ndarray, order: np.ndarray, iou: float, limit: int) -> list[int]:
    x1, y1, x2, y2 = (np.ascontiguousarray(boxes[:, j]) for j in range(4))
    areas = (x2 - x1) * (y2 - y1)
    keep: list[int] = []
    while order.size and len(keep) < limit:
        i = order[0]
        keep.append(int(i))
        rest = order[1:]
        iw = np.minimum(x2[i], x2[rest]) - np.maximum(x1[i], x1[rest])
        ih = np.minimum(y2[i], y2[rest]) - np.maximum(y1[i], y1[rest])
        inter = np.maximum(iw, 0.0) * np.maximum(ih, 0.0)
        union = areas[i] + areas[rest] - inter
        with np.errstate(divide="ignore", invalid="ignore"):
            ov = np.where(union > 0, inter / union, 0.0)
        order = rest[ov <= iou]
    return keep


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float = 0.45, max_det: int | None = None) -> np.ndarray:
    """Greedy single-class NMS; returns kept indices in descending score order."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    order = np.argsort(-scores, kind="stable")
    limit = len(order) if max_det is None else int(max_det)
    if len(order) <= MATRIX_NMS_MAX:
        keep = _greedy_matrix(boxes, order, iou, limit)
    else:
        keep = _greedy_loop(boxes, order, iou, limit)
    return np.asarray(keep, dtype=np.int64)


def batched_nms(
    boxes: np.ndarray,
    scores: np.ndarray,
    class_ids: np.ndarray,
    iou: float = 0.45,
    max_det: int | None = 300,
) -> np.ndarray:
    """Class-aware NMS: only boxes of the same class suppress each other.

    Returns kept indices in descending score order, at most max_det.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    class_ids = np.asarray(class_ids).reshape(-1)
    limit = len(boxes) if max_det is None else int(max_det)
    order = np.argsort(-scores, kind="stable")
    if len(order) <= MATRIX_NMS_MAX:
        return np.asarray(_greedy_matrix(boxes, order, iou, limit, class_ids), dtype=np.int64)
    # Many candidates: shift each class by an offset larger than the coordinate span so
    # classes cannot overlap, then run the memory-light loop (it stops at max_det kept;
    # per-class NMS measured slower there).
    span = float(np.abs(boxes).max()) * 2.0 + 1.0
    shifted = boxes + (class_ids.astype(np.float64) * span)[:, None]
    return np.asarray(_greedy_loop(shifted, order, iou, limit), dtype=np.int64)


def vote_boxes(boxes: np.ndarray, scores: np.ndarray, class_ids: np.ndarray, keep: np.ndarray,
               vote_iou: float = BOX_VOTE_IOU) -> np.ndarray:
    """The kept boxes (`boxes[keep]`) after box voting (see the module notes); (K, 4) float64."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    keep = np.asarray(keep, dtype=np.int64).reshape(-1)
    out = boxes[keep].copy()
    if vote_iou <= 0 or len(keep) == 0:
        return out
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    class_ids = np.asarray(class_ids).reshape(-1)
    kept = np.zeros(len(boxes), dtype=bool)
    kept[keep] = True
    cand = np.flatnonzero(~kept)
    kb, kc, ks = out, class_ids[keep], scores[keep]
    num, den = ks[:, None] * kb, ks.copy()
    for lo in range(0, len(cand), VOTE_CHUNK):  # bounded memory: (kept x chunk) matrices
        idx = cand[lo : lo + VOTE_CHUNK]
        cb, cs = boxes[idx], scores[idx]
        iou = np.where(kc[:, None] == class_ids[idx][None, :], box_iou(kb, cb), 0.0)
        cols = np.arange(len(idx))
        owner = np.argmax(iou, axis=0)  # the kept box of its class each candidate overlaps most (first on ties)
        W = np.zeros_like(iou)
        W[owner, cols] = np.where(iou[owner, cols] >= vote_iou, cs, 0.0)
        num += W @ cb
        den += W.sum(axis=1)
    return num / den[:, None]


def cxcywh_to_xyxy(b: np.ndarray) -> np.ndarray:
    out = np.empty_like(b)
    half_w, half_h = b[..., 2] / 2, b[..., 3] / 2
    out[..., 0] = b[..., 0] - half_w
    out[..., 1] = b[..., 1] - half_h
    out[..., 2] = b[..., 0] + half_w
    out[..., 3] = b[..., 1] + half_h
    return out


def postprocess(
    pred: np.ndarray,
    conf: float = 0.25,
    iou: float = 0.45,
    max_det: int = 300,
    multi_label: bool = False,
    max_candidates: int = MAX_NMS_CANDIDATES,
    vote_iou: float = BOX_VOTE_IOU,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One image's predictions [A, 5 + C] -> (xyxy [K, 4] in input pixels, scores [K], class ids [K]).

    multi_label=False keeps each anchor's best class only; True keeps every
    class whose score passes conf (as in mAP evaluation). vote_iou: box voting
    among the candidates that passed conf (`vote_boxes`; 0 = off).
    """
    pred = np.asarray(pred)
    if pred.ndim != 2 or pred.shape[1] < 6:
        raise ValueError(f"predictions must be [A, 5 + C] with C >= 1, got shape {pred.shape}")
    pred = pred.astype(np.float32, copy=False)
    obj = pred[:, 4]
    # Cheap prefilter: score <= objectness, so anchors with obj < conf can never pass.
    cand = np.flatnonzero(obj >= conf) if conf > 0 else np.arange(len(pred))
    p = pred[cand]
    cls_scores = p[:, 5:] * p[:, 4:5]
    if multi_label:
        rows, cols = np.nonzero(cls_scores >= conf)
        scores = cls_scores[rows, cols]
        class_ids = cols.astype(np.int64)
        boxes = p[rows, :4]
    else:
        class_ids = cls_scores.argmax(1).astype(np.int64)
        scores = cls_scores[np.arange(len(p)), class_ids]
        ok = scores >= conf
        boxes, scores, class_ids = p[ok, :4], scores[ok], class_ids[ok]
    finite = np.isfinite(boxes).all(1) & np.isfinite(scores) & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
    boxes, scores, class_ids = boxes[finite], scores[finite], class_ids[finite]
    if len(scores) > max_candidates:
        top = np.argsort(-scores, kind="stable")[:max_candidates]
        top.sort()  # keep original order so ties still break by index
        boxes, scores, class_ids = boxes[top], scores[top], class_ids[top]
    xyxy = cxcywh_to_xyxy(boxes.astype(np.float64))
    keep = batched_nms(xyxy, scores, class_ids, iou, max_det)
    out = vote_boxes(xyxy, scores, class_ids, keep, vote_iou)
    return out.astype(np.float32), scores[keep].astype(np.float32), class_ids[keep]


FUSE_IOU = 0.55
"""Test-time augmentation (`Detector(tta=True)`): a box of one pass joins the cluster of another pass's box
of its class that it overlaps by IoU >= this (the weighted-boxes-fusion paper's default, Solovyev et al.
2021)."""


def fuse_passes(passes: "list[tuple[np.ndarray, np.ndarray, np.ndarray]]", match_iou: float = FUSE_IOU,
                conf: float = 0.0, max_det: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted boxes fusion of the kept detections of several passes over one image.

    passes: one (xyxy [K, 4], scores [K], class ids [K]) per pass (each already NMS-ed), in the same
    coordinates. All boxes are visited in descending score order (ties: earlier pass, then earlier box);
    each joins the best-overlapping cluster of its class (IoU with the cluster's fused box >= match_iou)
    that has no box of its pass yet, else starts one. A cluster's box is the score-weighted mean of its
    members, its score the sum of their scores over the number of passes: an object found in one pass
    of two keeps half its score, so a lone box of one pass (a flip's false positive) ranks below
    agreement. Returns clusters with score >= conf, best first, at most max_det.
    """
    n = len(passes)
    if n == 0:
        raise ValueError("fuse_passes needs at least one pass")
    b = np.concatenate([np.asarray(p[0], np.float64).reshape(-1, 4) for p in passes])
    s = np.concatenate([np.asarray(p[1], np.float64).reshape(-1) for p in passes])
    c = np.concatenate([np.asarray(p[2], np.int64).reshape(-1) for p in passes])
    src = np.concatenate([np.full(len(np.asarray(p[1]).reshape(-1)), k) for k, p in enumerate(passes)])
    if not (len(b) == len(s) == len(c)):
        raise ValueError(f"fuse_passes: boxes, scores and class ids disagree in length ({len(b)}, {len(s)}, {len(c)})")
    order = np.lexsort((np.arange(len(s)), -s))  # score descending; ties by pass, then index
    num = np.zeros((len(s), 4))
    den = np.zeros(len(s))
    fused = np.zeros((len(s), 4))
    ccls = np.zeros(len(s), np.int64)
    has = np.zeros((len(s), n), bool)
    m = 0
    for i in order:
        j = -1
        if m:
            iou = box_iou(b[i : i + 1], fused[:m])[0]
            iou[(ccls[:m] != c[i]) | has[:m, src[i]]] = -1.0
            j = int(np.argmax(iou))
            if iou[j] < match_iou:
                j = -1
        if j < 0:
            j, m = m, m + 1
            ccls[j] = c[i]
        num[j] += s[i] * b[i]
        den[j] += s[i]
        has[j, src[i]] = True
        fused[j] = num[j] / den[j] if den[j] > 0 else b[i]
    scores = den[:m] / n
    keep = np.flatnonzero(scores >= conf)
    keep = keep[np.argsort(-scores[keep], kind="stable")]
    if max_det is not None:
        keep = keep[: int(max_det)]
    return fused[keep].astype(np.float32), scores[keep].astype(np.float32), ccls[keep]
