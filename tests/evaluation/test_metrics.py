"""evaluate() against answers worked out by hand, and against pycocotools."""

from __future__ import annotations

import contextlib
import io
import json
import math

import numpy as np
import pytest

from edgegrasp.datasets import load_dataset
from edgegrasp.evaluation import evaluate, write_coco_results
from edgegrasp.results import Detections
from edgegrasp.samples import tableware_yaml

BOX = [0.0, 0.0, 100.0, 100.0]


def gt1(*boxes, cls=0):
    return (np.array(boxes, float).reshape(-1, 4), np.full(len(boxes), cls))


def pred(boxes, scores, cls):
    return (np.array(boxes, float).reshape(-1, 4), np.array(scores, float), np.array(cls))


def shifted(d):
    """BOX moved right by d px: IoU = (100 - d) / (100 + d)."""
    return [d, 0.0, 100.0 + d, 100.0]


def test_perfect_predictions_score_one():
    gt = [gt1(BOX, [200, 50, 260, 90]), gt1([10, 10, 50, 70], cls=1)]
    preds = [pred([BOX, [200, 50, 260, 90]], [0.9, 0.8], [0, 0]), pred([[10, 10, 50, 70]], [0.7], [1])]
    r = evaluate(gt, preds, ["plate", "bowl"])
    assert (r.map50_95, r.map50, r.map75) == (1.0, 1.0, 1.0)
    assert (r.precision, r.recall, r.f1) == (1.0, 1.0, 1.0)
    assert r.per_class["plate"].n_gt == 2 and r.per_class["plate"].tp == 2
    d = r.to_dict()
    assert set(d) >= {"map50_95", "map50", "map75", "per_class", "precision", "recall", "f1"}
    assert set(d["per_class"]["bowl"]) >= {"ap50_95", "ap50", "precision", "recall", "f1", "n_gt"}
    json.dumps(r.to_dict(curves=True))  # serialisable as it is


def test_iou_exactly_0_6_counts_up_to_threshold_0_6():
    # shift 25 px: IoU = 75 / 125 = 0.6 exactly. COCO matches at IoU >= threshold, so the box is a
    # true positive at 0.50, 0.55 and 0.60 and a miss at 0.65 ... 0.95: AP50:95 = 3 / 10.
    assert (100 - 25) / (100 + 25) == 0.6
    r = evaluate([gt1(BOX)], [pred([shifted(25)], [0.9], [0])], ["plate"])
    assert r.map50 == 1.0 and r.map75 == 0.0
    assert r.map50_95 == pytest.approx(0.3, abs=1e-12)


def test_iou_0_575_counts_at_0_5_and_0_55_only():
    # shift 27 px: IoU = 73 / 127 = 0.5748: true positive at 0.50 and 0.55 only -> AP50:95 = 2 / 10
    r = evaluate([gt1(BOX)], [pred([shifted(27)], [0.9], [0])], ["plate"])
    assert r.map50 == 1.0 and r.map75 == 0.0
    assert r.map50_95 == pytest.approx(0.2, abs=1e-12)
    # at the operating point IoU 0.5 it is a hit; at IoU 0.6 a miss (FP + FN)
    assert r.precision == 1.0 and r.recall == 1.0
    r6 = evaluate([gt1(BOX)], [pred([shifted(27)], [0.9], [0])], ["plate"], iou=0.6)
    assert (r6.precision, r6.recall, r6.f1) == (0.0, 0.0, 0.0)
    assert r6.micro["fp"] == 1 and r6.micro["fn"] == 1


def test_false_positive_ranked_above_true_positive():
    # ranks: FP (0.9) then TP (0.8): precision 0 at recall 0, 1/2 at recall 1 -> interpolated
    # precision 0.5 at all 101 recall points, at every IoU threshold: AP = 0.5.
    r = evaluate([gt1(BOX)], [pred([[300, 300, 350, 350], BOX], [0.9, 0.8], [0, 0])], ["plate"])
    assert r.map50_95 == pytest.approx(0.5) and r.map50 == pytest.approx(0.5)
    assert r.precision == 0.5 and r.recall == 1.0 and r.f1 == pytest.approx(2 / 3)
    # the other order is a perfect ranking (AP 1) but still one FP at the operating point
    r2 = evaluate([gt1(BOX)], [pred([[300, 300, 350, 350], BOX], [0.6, 0.8], [0, 0])], ["plate"])
    assert r2.map50_95 == 1.0 and r2.precision == 0.5


def test_confidence_threshold_only_affects_the_operating_point():
    r = evaluate([gt1(BOX)], [pred([BOX], [0.4], [0])], ["plate"])
    assert r.map50_95 == 1.0
    assert r.recall == 0.0 and r.precision == 0.0 and r.per_class["plate"].n_pred == 0
    assert evaluate([gt1(BOX)], [pred([BOX], [0.4], [0])], ["plate"], conf=0.3).recall == 1.0


def test_image_without_predictions():
    # two images, one GT each; only the first is found: recall reaches 0.5 with precision 1,
    # so 51 of the 101 recall points (0.00 .. 0.50) have precision 1 -> AP = 51 / 101.
    r = evaluate([gt1(BOX), gt1(BOX)], [pred([BOX], [0.9], [0]), None], ["plate"])
    assert r.map50 == pytest.approx(51 / 101) and r.map50_95 == pytest.approx(51 / 101)
    assert r.precision == 1.0 and r.recall == 0.5 and r.f1 == pytest.approx(2 / 3)


def test_class_without_ground_truth_is_excluded_and_null():
    gt = [gt1(BOX)]
    preds = [pred([BOX, [300, 300, 350, 350]], [0.9, 0.9], [0, 1])]  # class 1 has no GT: its box is an FP
    r = evaluate(gt, preds, ["plate", "cup"])
    assert r.map50_95 == 1.0 and r.precision == 1.0  # means over classes with GT only
    cup = r.to_dict()["per_class"]["cup"]
    assert cup["ap50_95"] is None and cup["ap50"] is None and cup["recall"] is None and cup["n_gt"] == 0
    assert cup["precision"] == 0.0 and cup["fp"] == 1
    assert "cup" not in r.curves and r.micro["fp"] == 1


def test_empty_predictions_score_zero():
    r = evaluate([gt1(BOX), gt1([5, 5, 20, 20], cls=1)], [None, pred([], [], [])], ["plate", "bowl"])
    assert (r.map50_95, r.map50, r.map75) == (0.0, 0.0, 0.0)
    assert (r.precision, r.recall, r.f1) == (0.0, 0.0, 0.0)


def test_no_ground_truth_at_all_is_null_not_a_crash():
    r = evaluate([gt1()], [pred([BOX], [0.9], [0])], ["plate"])
    assert math.isnan(r.map50_95) and r.to_dict()["map50_95"] is None


def test_pr_curve_at_iou_0_5():
    gt = [gt1(BOX, [200, 0, 300, 100])]
    preds = [pred([BOX, [500, 500, 520, 520], [200, 0, 300, 100]], [0.9, 0.8, 0.7], [0, 0, 0])]
    curve = evaluate(gt, preds, ["plate"]).curves["plate"]
    assert curve.recall.shape == curve.precision.shape == curve.score.shape == (101,)
    assert np.all(np.diff(curve.precision) <= 1e-12)  # interpolated: non-increasing
    assert curve.precision[0] == 1.0 and curve.precision[50] == 1.0 and curve.precision[100] == pytest.approx(2 / 3)
    assert curve.score[0] == pytest.approx(0.9) and curve.score[100] == pytest.approx(0.7)


def test_input_kinds_and_errors():
    ds = load_dataset(tableware_yaml(), "val", verify_images=False)
    preds = [Detections(s.boxes, np.full(len(s), 0.9), s.class_ids) for s in ds]
    r = evaluate(ds, preds)
    assert r.map50_95 == 1.0 and r.names == ds.names and r.n_images == 6
    assert sum(m.n_gt for m in r.per_class.values()) == 43
    dict_preds = [{"xyxy": s.boxes, "scores": np.ones(len(s)), "class_ids": s.class_ids} for s in ds]
    assert evaluate(ds, dict_preds).map50 == 1.0
    with pytest.raises(ValueError, match="predictions for 5 images"):
        evaluate(ds, preds[:5])
    with pytest.raises(ValueError, match="names are required"):
        evaluate([gt1(BOX)], [None])
    with pytest.raises(ValueError, match="class ids outside"):
        evaluate([gt1(BOX)], [pred([BOX], [0.9], [3])], ["plate"])


def _random_case(seed=0, n_images=12, n_classes=3):
    rng = np.random.default_rng(seed)
    gts, preds = [], []
    for _ in range(n_images):
        n = rng.integers(0, 6)
        xy = rng.uniform(0, 400, (n, 2))
        wh = rng.uniform(10, 150, (n, 2))
        boxes = np.concatenate([xy, xy + wh], 1)
        cls = rng.integers(0, n_classes, n)
        gts.append((boxes, cls))
        keep = rng.random(n) < 0.8  # some misses
        jitter = rng.normal(0, 8, (n, 4))
        pb = np.concatenate([boxes[keep] + jitter[keep], rng.uniform(0, 300, (2, 2)) @ np.array([[1, 0, 1, 0], [0, 1, 0, 1]]) + [0, 0, 40, 40]])
        pc = np.concatenate([cls[keep], rng.integers(0, n_classes, 2)])
        ps = rng.uniform(0.05, 1.0, len(pc))
        preds.append((pb, ps, pc))
    return gts, preds


def test_matches_pycocotools():
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    gts, preds = _random_case()
    names = ["a", "b", "c"]
    ours = evaluate(gts, preds, names)

    images, anns, dets = [], [], []
    for i, ((gb, gc), (pb, ps, pc)) in enumerate(zip(gts, preds)):
        images.append({"id": i + 1, "width": 640, "height": 640})
        for b, c in zip(gb, gc):
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": int(c) + 1, "iscrowd": 0,
                         "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]], "area": (b[2] - b[0]) * (b[3] - b[1])})
        for b, s, c in zip(pb, ps, pc):
            dets.append({"image_id": i + 1, "category_id": int(c) + 1, "score": float(s),
                         "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]]})
    with contextlib.redirect_stdout(io.StringIO()):
        cg = COCO()
        cg.dataset = {"images": images, "annotations": anns, "categories": [{"id": k + 1, "name": n} for k, n in enumerate(names)]}
        cg.createIndex()
        ev = COCOeval(cg, cg.loadRes(dets), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    assert 0.2 < ours.map50_95 < 0.9  # a non-trivial case
    assert ours.map50_95 == pytest.approx(ev.stats[0], abs=1e-9)
    assert ours.map50 == pytest.approx(ev.stats[1], abs=1e-9)
    assert ours.map75 == pytest.approx(ev.stats[2], abs=1e-9)
    p = ev.eval["precision"][:, :, :, 0, -1]
    for k, n in enumerate(names):
        assert ours.per_class[n].ap50_95 == pytest.approx(p[:, :, k].mean(), abs=1e-9)
        assert ours.per_class[n].ap50 == pytest.approx(p[0, :, k].mean(), abs=1e-9)


def test_write_coco_results(tmp_path):
    from faster_coco_eval import COCO, COCOeval_faster

    from edgegrasp.datasets import convert

    coco_dir, data = convert(tableware_yaml(), tmp_path / "coco", "coco", splits=["val"], link_images=True,
                             verify_images=False)
    ds = data["val"]
    preds = [(s.boxes, np.linspace(0.9, 0.5, len(s)), s.class_ids) for s in ds]
    out = write_coco_results(tmp_path / "results.json", preds)
    results = json.loads(out.read_text())
    assert len(results) == 43 and set(results[0]) == {"image_id", "category_id", "bbox", "score"}
    b = ds[0].boxes[0]
    assert results[0]["image_id"] == 1 and results[0]["category_id"] == ds[0].class_ids[0] + 1
    np.testing.assert_allclose(results[0]["bbox"], [b[0], b[1], b[2] - b[0], b[3] - b[1]], atol=1e-3)
    # the files pair up: an outside evaluator gets AP 1 from the json the converter wrote
    gt = COCO(str(coco_dir / "val/annotations.json"))
    ev = COCOeval_faster(gt, gt.loadRes(str(out)), "bbox", print_function=lambda *a, **k: None)
    ev.run()
    assert ev.stats[0] == pytest.approx(1.0)
