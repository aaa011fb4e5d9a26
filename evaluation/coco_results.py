"""Predictions in the COCO results format: [{"image_id", "category_id", "bbox": [x, y, w, h], "score"}].

Ids follow edgegrasp's COCO writer (`edgegrasp.datasets.formats.coco`):
image id = index + 1 in dataset order, category id = class id + 1, so the
file pairs with an annotations.json written by `edgegrasp data convert --to
coco`. Pass `image_ids` / `category_ids` to match another json.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence


from edgegrasp.datasets.formats.coco import CATEGORY_OFFSET
from edgegrasp.evaluation.metrics import _pred_arrays
from edgegrasp.fileio import atomic_write_text


def coco_results(
    predictions: Sequence[Any],
    image_ids: Sequence[int] | None = None,
    category_ids: Sequence[int] | None = None,
    min_score: float = 0.0,
    decimals: int = 3,
) -> list[dict]:
    """One COCO result dict per detection (predictions as for `evaluate`)."""
    if image_ids is not None and len(image_ids) != len(predictions):
        raise ValueError(f"{len(image_ids)} image ids for {len(predictions)} images")
    out = []
    for i, p in enumerate(predictions):
        boxes, scores, ids = _pred_arrays(p)
        image_id = int(image_ids[i]) if image_ids is not None else i + 1
        for b, s, c in zip(boxes, scores, ids):
            if s < min_score:
                continue
            if category_ids is not None:
                if not 0 <= c < len(category_ids):
                    raise ValueError(f"class id {c} of image {i} has no entry in category_ids")
                cat = int(category_ids[int(c)])
            else:
                cat = int(c) + CATEGORY_OFFSET
            x1, y1, x2, y2 = (float(v) for v in b)
            bbox = [round(x1, decimals), round(y1, decimals), round(x2 - x1, decimals), round(y2 - y1, decimals)]
            out.append({"image_id": image_id, "category_id": cat, "bbox": bbox, "score": round(float(s), 5)})
    return out


def write_coco_results(
    path: str | Path,
    predictions: Sequence[Any],
    image_ids: Sequence[int] | None = None,
    category_ids: Sequence[int] | None = None,
    min_score: float = 0.0,
) -> Path:
    """Write `coco_results(...)` as json (atomically); returns the path."""
    results = coco_results(predictions, image_ids, category_ids, min_score)
    atomic_write_text(path, json.dumps(results))
    return Path(path)


__all__ = ["coco_results", "write_coco_results"]
