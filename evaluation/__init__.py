"""Detection metrics (COCO mAP through faster-coco-eval; P/R/F1 at an operating point; PR curves).

    from edgegrasp.evaluation import evaluate
    result = evaluate(dataset, predictions)      # predictions: per image (xyxy, scores, class_ids)
    result.map50_95, result.map50, result.per_class["bowl"].ap50, result.to_dict()

torch-free (numpy, faster_coco_eval).
"""

from edgegrasp.evaluation.coco_results import coco_results, write_coco_results
from edgegrasp.evaluation.metrics import ClassMetrics, EvalResult, PRCurve, evaluate

__all__ = ["ClassMetrics", "EvalResult", "PRCurve", "coco_results", "evaluate", "write_coco_results"]
