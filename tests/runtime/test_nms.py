import numpy as np
import pytest

import edgegrasp.runtime.nms as nms_module
from edgegrasp.runtime.nms import BOX_VOTE_IOU, batched_nms, fuse_passes, nms, postprocess, vote_boxes


def iou_ref(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def brute_force(boxes, scores, classes, iou, max_det):
    """Per class: walk candidates by descending score (ties: lower index) and keep those
    overlapping no kept box of their class by more than iou; then merge by score."""
    kept = []
    for c in sorted(set(classes.tolist())):
        idx = sorted((i for i in range(len(boxes)) if classes[i] == c), key=lambda i: (-scores[i], i))
        mine = []
        for i in idx:
            if all(iou_ref(boxes[i], boxes[j]) <= iou for j in mine):
                mine.append(i)
        kept += mine
    kept.sort(key=lambda i: (-scores[i], i))
    return kept[:max_det]


def random_boxes(rng, n, classes=3, extent=200):
    xy = rng.uniform(0, extent, (n, 2))
    wh = rng.uniform(5, 60, (n, 2))
    boxes = np.concatenate([xy, xy + wh], 1)
    scores = rng.choice(np.linspace(0.05, 1, 40), n)  # repeated values: ties happen
    cls = rng.integers(0, classes, n)
    return boxes, scores, cls


@pytest.fixture(params=["matrix", "loop"])
def nms_path(request, monkeypatch):
    """Run each test through both implementations: the IoU-matrix one and the per-class loop."""
    if request.param == "loop":
        monkeypatch.setattr(nms_module, "MATRIX_NMS_MAX", 0)
    return request.param


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("iou", [0.0, 0.3, 0.45, 0.7])
def test_batched_nms_matches_brute_force(seed, iou, nms_path):
    rng = np.random.default_rng(seed)
    boxes, scores, cls = random_boxes(rng, int(rng.integers(1, 120)))
    got = batched_nms(boxes, scores, cls, iou, max_det=300).tolist()
    assert got == brute_force(boxes, scores, cls, iou, 300)


def test_max_det_and_empty(nms_path):
    rng = np.random.default_rng(5)
    boxes, scores, cls = random_boxes(rng, 200, extent=2000)
    got = batched_nms(boxes, scores, cls, 0.45, max_det=7).tolist()
    assert got == brute_force(boxes, scores, cls, 0.45, 7) and len(got) == 7
    assert batched_nms(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)).size == 0


def test_classes_do_not_suppress_each_other(nms_path):
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [0, 0, 10, 10]], float)
    assert sorted(batched_nms(boxes, np.array([0.9, 0.8, 0.7]), np.array([0, 1, 0]), 0.5).tolist()) == [0, 1]
    assert nms(boxes, np.array([0.9, 0.8, 0.7]), 0.5).tolist() == [0]


def test_iou_threshold_is_strict(nms_path):
    # IoU of these two is exactly 1/3.
    boxes = np.array([[0, 0, 10, 10], [5, 0, 15, 10]], float)
    assert nms(boxes, np.array([0.9, 0.8]), 1 / 3).tolist() == [0, 1]
    assert nms(boxes, np.array([0.9, 0.8]), 0.33).tolist() == [0]


def pred(rows, c=3):
    p = np.zeros((len(rows), 5 + c), np.float32)
    for i, (cx, cy, w, h, obj, probs) in enumerate(rows):
        p[i, :5] = cx, cy, w, h, obj
        p[i, 5:] = probs
    return p


def test_postprocess_conf_scores_and_decode():
    p = pred([
        (50, 50, 20, 10, 0.9, (0.1, 1.0, 0.2)),   # score 0.9, class 1
        (52, 50, 20, 10, 0.8, (0.0, 0.75, 0.0)),  # score 0.6, class 1, IoU 0.82 with the first
        (10, 10, 4, 4, 0.5, (1.0, 0.0, 0.0)),     # score 0.5 exactly
        (90, 90, 8, 8, 0.3, (0.0, 0.0, 0.9)),     # score 0.27
        (60, 60, 0, 8, 0.9, (1.0, 0.0, 0.0)),     # degenerate w = 0: dropped
        (70, 70, np.nan, 8, 0.9, (1.0, 0, 0)),    # non-finite: dropped
    ])
    xyxy, s, c = postprocess(p, conf=0.25, iou=0.45, vote_iou=0)
    assert c.tolist() == [1, 0, 2]
    assert np.allclose(s, sorted(s, reverse=True))
    assert np.allclose(xyxy[0], [40, 45, 60, 55])
    # box voting (the default): the suppressed second box (IoU 0.82) pulls the first by its score share
    xyxy_v, s_v, c_v = postprocess(p, conf=0.25, iou=0.45)
    assert np.allclose(xyxy_v[0], [40.8, 45, 60.8, 55]) and np.allclose(s_v, s) and c_v.tolist() == c.tolist()
    assert np.allclose(xyxy_v[1:], xyxy[1:])
    xyxy, s, c = postprocess(p, conf=0.5, iou=0.45)  # conf keeps score >= conf
    assert np.allclose(s, [0.9, 0.5]) and c.tolist() == [1, 0]
    xyxy, s, c = postprocess(p, conf=0.5, iou=0.9)  # looser IoU keeps the overlapping box
    assert np.allclose(s, [0.9, 0.6, 0.5])
    xyxy, s, c = postprocess(p, conf=0.01, iou=0.45, max_det=2)
    assert len(s) == 2


def test_postprocess_multi_label():
    p = pred([(50, 50, 20, 20, 1.0, (0.9, 0.8, 0.1))])
    _, s, c = postprocess(p, conf=0.5, multi_label=True)
    assert c.tolist() == [0, 1] and np.allclose(s, [0.9, 0.8])
    _, s, c = postprocess(p, conf=0.5)
    assert c.tolist() == [0]


def test_postprocess_rejects_bad_shape():
    with pytest.raises(ValueError, match="5 \\+ C"):
        postprocess(np.zeros((10, 5), np.float32))


def test_box_voting_weights_owned_candidates_of_the_same_class():
    boxes = np.array([
        [0, 0, 10, 10],      # 0 kept, score 0.9
        [1, 0, 11, 10],      # 1 IoU 0.82 with 0: voted, score 0.6
        [4, 0, 14, 10],      # 2 IoU 0.43 with 0: below the voting IoU, not voted
        [0, 1, 10, 11],      # 3 another class: never voted into box 0
        [40, 40, 50, 50],    # 4 kept, nothing near it
    ], float)
    scores = np.array([0.9, 0.6, 0.8, 0.7, 0.5])
    cls = np.array([0, 0, 0, 1, 0])
    out = vote_boxes(boxes, scores, cls, np.array([0, 4]), 0.65)
    assert np.allclose(out[0], (0.9 * boxes[0] + 0.6 * boxes[1]) / 1.5)
    assert np.allclose(out[1], boxes[4])
    assert np.allclose(vote_boxes(boxes, scores, cls, np.array([0, 4]), 0.0), boxes[[0, 4]])
    assert vote_boxes(boxes, scores, cls, np.zeros(0, np.int64)).shape == (0, 4)


def test_box_voting_kept_boxes_never_pull_each_other():
    """Two kept boxes of one class (a loose NMS IoU) overlapping by 0.74: each keeps its place, and a
    candidate between them is voted into the one it overlaps most only."""
    boxes = np.array([[0, 0, 20, 10], [3, 0, 23, 10], [0.5, 0, 20.5, 10]], float)
    scores = np.array([0.9, 0.8, 0.4])
    cls = np.zeros(3, np.int64)
    out = vote_boxes(boxes, scores, cls, np.array([0, 1]), 0.65)
    assert np.allclose(out[0], (0.9 * boxes[0] + 0.4 * boxes[2]) / 1.3)
    assert np.allclose(out[1], boxes[1])


@pytest.mark.parametrize("seed", range(5))
def test_box_voting_off_is_plain_nms_and_on_stays_inside_the_candidates(seed):
    rng = np.random.default_rng(seed)
    n = 200
    c = rng.uniform(20, 300, (n, 2))
    wh = rng.uniform(8, 60, (n, 2))
    p = np.concatenate([c, wh, rng.uniform(0.3, 1, (n, 1)), rng.uniform(0, 1, (n, 3))], axis=1).astype(np.float32)
    plain, s0, c0 = postprocess(p, conf=0.25, iou=0.45, vote_iou=0)
    voted, s1, c1 = postprocess(p, conf=0.25, iou=0.45)
    assert BOX_VOTE_IOU > 0 and np.array_equal(s0, s1) and np.array_equal(c0, c1)
    xyxy = np.concatenate([p[:, :2] - p[:, 2:4] / 2, p[:, :2] + p[:, 2:4] / 2], axis=1)
    assert np.all(voted[:, :2] >= xyxy[:, :2].min(0) - 1e-3) and np.all(voted[:, 2:] <= xyxy[:, 2:].max(0) + 1e-3)
    moved = np.abs(voted - plain).max(axis=1) > 1e-4
    assert 0 < moved.sum() < len(voted)  # some kept boxes have voters at IoU >= 0.65, some do not


def test_box_voting_in_chunks_gives_the_same_boxes(monkeypatch):
    import edgegrasp.runtime.nms as nms_mod

    rng = np.random.default_rng(7)
    n = 300
    c = rng.uniform(20, 200, (n, 2))
    wh = rng.uniform(10, 50, (n, 2))
    boxes = np.concatenate([c - wh / 2, c + wh / 2], axis=1)
    scores, cls = rng.uniform(0.1, 1, n), rng.integers(0, 3, n)
    keep = batched_nms(boxes, scores, cls, 0.45)
    whole = vote_boxes(boxes, scores, cls, keep)
    monkeypatch.setattr(nms_mod, "VOTE_CHUNK", 7)
    assert np.allclose(vote_boxes(boxes, scores, cls, keep), whole)
    assert not np.allclose(whole, boxes[keep])


def test_fuse_passes_averages_matched_boxes_by_score_and_halves_lone_ones():
    a = (np.array([[10, 10, 30, 30], [50, 50, 60, 60]], float), np.array([0.9, 0.4]), np.array([0, 1]))
    b = (np.array([[12, 10, 32, 30], [100, 0, 110, 10]], float), np.array([0.6, 0.8]), np.array([0, 2]))
    xyxy, scores, cls = fuse_passes([a, b])
    # the two class-0 boxes (IoU 0.82) fuse; the other two have no partner and keep half their score
    assert cls.tolist() == [0, 2, 1]
    assert np.allclose(scores, [0.75, 0.4, 0.2])
    assert np.allclose(xyxy[0], [(0.9 * 10 + 0.6 * 12) / 1.5, 10, (0.9 * 30 + 0.6 * 32) / 1.5, 30])
    assert np.allclose(xyxy[1:], [[100, 0, 110, 10], [50, 50, 60, 60]])
    xyxy, scores, cls = fuse_passes([a, b], conf=0.3, max_det=2)
    assert np.allclose(scores, [0.75, 0.4]) and cls.tolist() == [0, 2]


def test_fuse_passes_never_joins_classes_or_two_boxes_of_one_pass():
    box = np.array([[0, 0, 10, 10]], float)
    a = (np.vstack([box, box + 0.5]), np.array([0.9, 0.8]), np.array([0, 0]))  # two boxes of one pass: two clusters
    b = (box, np.array([0.7]), np.array([1]))  # same place, another class
    xyxy, scores, cls = fuse_passes([a, b])
    assert sorted(zip(cls.tolist(), np.round(scores.astype(float), 3).tolist())) == [(0, 0.4), (0, 0.45), (1, 0.35)]
    # below the match IoU two boxes stay apart
    c = (box + [6, 0, 6, 0], np.array([0.9]), np.array([0]))  # IoU 0.25 with box
    assert len(fuse_passes([(box, np.array([0.9]), np.array([0])), c], match_iou=0.55)[0]) == 2
    assert len(fuse_passes([(box, np.array([0.9]), np.array([0])), c], match_iou=0.2)[0]) == 1


def test_fuse_passes_of_one_pass_is_that_pass_and_is_symmetric_in_the_passes():
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 300, (40, 2))
    boxes = np.hstack([xy, xy + rng.uniform(10, 60, (40, 2))])
    scores, cls = rng.uniform(0.3, 1, 40), rng.integers(0, 3, 40)
    keep = batched_nms(boxes, scores, cls, 0.45)
    one = (boxes[keep], scores[keep], cls[keep])
    xyxy, s, c = fuse_passes([one])
    assert np.allclose(xyxy, one[0]) and np.allclose(s, one[1]) and (c == one[2]).all()
    jitter = boxes + rng.normal(0, 2, boxes.shape)
    other = (jitter[keep], scores[keep] * rng.uniform(0.8, 1.0, len(keep)), cls[keep])
    f1, f2 = fuse_passes([one, other]), fuse_passes([other, one])
    key = lambda f: np.lexsort((f[0][:, 0], -f[1]))  # noqa: E731
    for x, y in zip(f1, f2):
        assert np.allclose(x[key(f1)], y[key(f2)], atol=1e-4)
    with pytest.raises(ValueError, match="at least one pass"):
        fuse_passes([])
    empty = (np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64))
    xyxy, s, c = fuse_passes([empty, empty])
    assert xyxy.shape == (0, 4) and s.shape == (0,) and c.shape == (0,)
    with pytest.raises(ValueError, match=r"disagree in length \(2, 3, 2\)"):
        fuse_passes([(np.zeros((2, 4)), np.zeros(3), np.zeros(2, np.int64))])
