import numpy as np
import pytest

from edgegrasp.runtime import PAPER_THRESHOLDS, Detector, Timing, letterbox_transform


def xyxy_to_row(b, obj, cid, p=1.0):
    x1, y1, x2, y2 = b
    return ((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1, obj, cid, p)


@pytest.mark.parametrize("hw", [(480, 640), (640, 480), (64, 64), (100, 37), (1080, 1920), (31, 257)])
def test_boxes_come_back_in_original_pixels_exactly(make_model, rows_to_preds, hw):
    h, w = hw
    truth = np.array([[w * 0.1, h * 0.2, w * 0.6, h * 0.7], [w * 0.5, h * 0.05, w * 0.9, h * 0.5]])
    t = letterbox_transform((h, w), (64, 64))
    inp = t.to_input(truth)
    model = make_model(rows_to_preds([xyxy_to_row(inp[0], 0.9, 0), xyxy_to_row(inp[1], 0.8, 2)], anchors=6))
    det = Detector(model, threads=1)
    d = det(np.zeros((h, w, 3), np.uint8))
    assert d.class_id.tolist() == [0, 2]
    assert np.allclose(d.xyxy, truth, atol=1e-3 * max(h, w) / 64 + 1e-3)
    assert d.names == ["plate", "bowl", "cup"]


def test_boxes_are_clipped_to_the_image(make_model, rows_to_preds):
    # A box spilling over the letterbox padding: 64x64 input, 128x64 (w x h) image -> pad top 16.
    model = make_model(rows_to_preds([(32, 32, 80, 60, 0.9, 1, 1.0)]))
    d = Detector(model, threads=1)(np.zeros((64, 128, 3), np.uint8))
    assert np.allclose(d.xyxy, [[0, 0, 128, 64]])
    # A box wholly inside the padding (rows 0..15 of the input) is dropped.
    model = make_model(rows_to_preds([(32, 6, 10, 8, 0.9, 1, 1.0), (32, 32, 10, 10, 0.8, 0, 1.0)]))
    d = Detector(model, threads=1)(np.zeros((64, 128, 3), np.uint8))
    assert d.class_id.tolist() == [0]


def test_conf_and_iou_thresholds(make_model, rows_to_preds):
    rows = [
        (32, 32, 20, 20, 0.9, 0, 1.0),  # 0.9
        (33, 32, 20, 20, 0.7, 0, 1.0),  # 0.7, IoU ~0.9 with the first
        (10, 10, 6, 6, 0.6, 1, 0.75),   # 0.45
        (50, 50, 6, 6, 0.4, 2, 1.0),    # 0.4
    ]
    model = make_model(rows_to_preds(rows, anchors=10))
    img = np.zeros((64, 64, 3), np.uint8)
    det = Detector(model, threads=1)
    assert np.allclose(det(img).confidence, [0.9, 0.45, 0.4])
    assert np.allclose(det(img, conf=0.42).confidence, [0.9, 0.45])
    assert np.allclose(det(img, iou=0.95).confidence, [0.9, 0.7, 0.45, 0.4])
    assert np.allclose(det(img, max_det=1).confidence, [0.9])
    paper = Detector.from_preset(model, "paper", threads=1)
    assert (paper.conf, paper.iou) == (PAPER_THRESHOLDS.conf, PAPER_THRESHOLDS.iou) == (0.5, 0.3)
    assert np.allclose(paper(img).confidence, [0.9])
    with pytest.raises(ValueError):
        det(img, conf=1.5)
    with pytest.raises(ValueError, match="preset"):
        Detector.from_preset(model, "nope")


def test_box_voting_in_original_pixels(make_model, rows_to_preds):
    """Two anchors on one object (IoU 0.9): the detection is their score-weighted box, mapped back like
    any other; vote_iou=0 gives the top anchor's box; the score stays the top anchor's."""
    rows = [(32, 32, 20, 20, 0.9, 0, 1.0), (34, 32, 20, 20, 0.6, 0, 1.0)]
    model = make_model(rows_to_preds(rows, anchors=10))
    img = np.zeros((32, 64, 3), np.uint8)  # the 64 x 64 input holds it unscaled, 16 rows of padding above
    voted = Detector(model, threads=1)(img)
    plain = Detector(model, threads=1, vote_iou=0)(img)
    assert np.allclose(plain.xyxy, [[22, 6, 42, 26]], atol=1e-4)
    cx = (0.9 * 32 + 0.6 * 34) / 1.5  # 32.8
    assert np.allclose(voted.xyxy, [[cx - 10, 6, cx + 10, 26]], atol=1e-4)
    assert np.allclose(voted.confidence, plain.confidence) and np.allclose(voted.confidence, [0.9])
    with pytest.raises(ValueError, match="vote_iou"):
        Detector(model, vote_iou=1.5)


def test_timings_and_session_options(toy_model):
    det = Detector(toy_model, threads=1)
    assert det.last_timing is None
    det(np.zeros((48, 64, 3), np.uint8))
    t = det.last_timing
    assert isinstance(t, Timing) and t.preprocess_ms > 0 and t.inference_ms > 0 and t.nms_ms > 0
    assert set(t.to_dict()) == {"preprocess_ms", "inference_ms", "nms_ms", "total_ms"}
    assert det.active_providers[-1] == "CPUExecutionProvider"
    with pytest.raises(ValueError, match="not available"):
        Detector(toy_model, providers=["NoSuchExecutionProvider"])


def test_input_kinds_give_the_same_detections(make_model, rows_to_preds):
    h, w = 40, 70
    t = letterbox_transform((h, w), (64, 64))
    model = make_model(rows_to_preds([xyxy_to_row(t.to_input([[5, 5, 30, 30]])[0], 0.9, 0)]))
    det = Detector(model, threads=1)
    rgb = np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)
    kinds = [
        (rgb[:, :, ::-1], "bgr"), (rgb, "rgb"), (rgb[:, :, 0], "bgr"), (rgb[:, :, :1], "bgr"),
        (np.dstack([rgb, np.full((h, w), 255, np.uint8)]), "rgb"), (rgb.astype(np.uint16) * 257, "rgb"),
        (rgb / 255.0, "rgb"),
    ]
    for img, color in kinds:
        d = det(img, color=color)
        assert np.allclose(d.xyxy, [[5, 5, 30, 30]], atol=1e-3), (img.shape, img.dtype)


@pytest.mark.parametrize("dynamic", [True, False])
def test_batch(make_model, rows_to_preds, dynamic):
    model = make_model(rows_to_preds([(32, 32, 20, 10, 0.9, 0, 1.0)], anchors=4), dynamic_batch=dynamic)
    det = Detector(model, threads=1)
    assert det.info.dynamic_batch is dynamic
    imgs = [np.zeros((64, 128, 3), np.uint8), np.zeros((128, 64), np.uint16), np.zeros((64, 64, 3), np.float32)]
    out = det.detect_batch(imgs)
    assert [d.xyxy.round(3).tolist() for d in out] == [det(i).xyxy.round(3).tolist() for i in imgs]
    assert np.allclose(out[0].xyxy, [[44, 22, 84, 42]])  # scale 0.5, pad top 16
    assert np.allclose(out[1].xyxy, [[12, 54, 52, 74]])  # scale 0.5, pad left 16
    det.detect_batch(imgs)
    assert det.last_timing.frames == 3
    assert det.detect_batch([]) == []


def test_simulate_qdq_scores_a_tensorrt_file_as_its_float_model():
    """The shipped TensorRT QDQ file, run as written (quantization simulated in float): the same
    dishes as the FP32 file on generated scenes, and graph optimizations really off."""
    import onnxruntime as ort

    from edgegrasp.bench.frames import bench_frames
    from edgegrasp.weights import WEIGHTS_DIR

    def box_iou(a, b):
        lo, hi = np.maximum(a[:, None, :2], b[None, :, :2]), np.minimum(a[:, None, 2:], b[None, :, 2:])
        inter = np.clip(hi - lo, 0, None).prod(-1)
        area = lambda x: (x[:, 2] - x[:, 0]) * (x[:, 3] - x[:, 1])  # noqa: E731
        return inter / (area(a)[:, None] + area(b)[None] - inter)

    frames, _ = bench_frames(3, 416)
    fp32 = Detector(WEIGHTS_DIR / "yolo-gs-relu-synth_fp32.onnx", threads=1, conf=0.5)
    sim = Detector(WEIGHTS_DIR / "yolo-gs-relu-synth_int8_trt.onnx", threads=1, conf=0.5, simulate_qdq=True)
    assert sim.session.get_session_options().graph_optimization_level == ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    assert fp32.session.get_session_options().graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    n = 0
    for f in frames:
        a, b = fp32(f.bgr), sim(f.bgr)
        assert len(a) == len(b) and len(a) > 0
        iou = box_iou(a.xyxy, b.xyxy)
        best = iou.argmax(1)
        assert (iou.max(1) > 0.9).all() and (b.class_id[best] == a.class_id).all()
        n += len(a)
    assert n >= 6


@pytest.mark.parametrize("dynamic", [True, False])
def test_tta_fuses_a_left_right_mirrored_pass(make_model, rows_to_preds, dynamic):
    """The toy model predicts the same anchors whatever it sees, so its mirrored pass, mirrored back, puts
    every box at its mirror image: a box centred on the middle column is found by both passes (one box,
    its score), an off-centre one by one pass each (two boxes, half the score each)."""
    rows = [(32, 32, 20, 10, 0.9, 0, 1.0), (16, 20, 8, 8, 0.8, 1, 0.9)]
    model = make_model(rows_to_preds(rows, anchors=6), dynamic_batch=dynamic)
    img = np.zeros((32, 64, 3), np.uint8)  # 16 rows of padding above: y - 16 in the image
    plain = Detector(model, threads=1)(img)
    det = Detector(model, threads=1, tta=True)
    assert "tta=True" in repr(det) and "tta" not in repr(Detector(model, threads=1))
    d = det(img)
    assert np.allclose(plain.xyxy, [[22, 11, 42, 21], [12, 0, 20, 8]], atol=1e-4)
    assert d.class_id.tolist() == [0, 1, 1]
    assert np.allclose(d.confidence, [0.9, 0.36, 0.36], atol=1e-6)
    assert np.allclose(d.xyxy[0], [22, 11, 42, 21], atol=1e-4)
    assert sorted(d.xyxy[1:, 0].round(3).tolist()) == [12, 44]  # 64 - 20 = 44
    assert len(det(img, conf=0.4)) == 1  # a box only one pass found falls below 0.4 at half its score
    # per call: tta=False on this detector, tta=True on the plain one
    assert np.allclose(det(img, tta=False).xyxy, plain.xyxy) and len(Detector(model, threads=1)(img, tta=True)) == 3
    batch = det.detect_batch([img, img[:, ::-1], np.zeros((64, 32), np.uint8)])
    assert [len(b) for b in batch] == [3, 3, 3]
    assert np.allclose(batch[0].xyxy, d.xyxy) and det.last_timing.frames == 3


def test_tta_passes_keep_boxes_down_to_half_the_threshold_before_fusing(make_model, rows_to_preds):
    """Two dishes at each other's mirror positions, scored 0.6 and 0.3: each place is found by one pass at
    0.6 and by the other at 0.3, so both fuse to 0.45 and pass conf 0.4, which they would not if each pass
    had dropped its 0.3 box first (0.6 / 2 = 0.3)."""
    model = make_model(rows_to_preds([(20, 32, 10, 10, 0.6, 0, 1.0), (44, 32, 10, 10, 0.3, 0, 1.0)], anchors=6))
    d = Detector(model, threads=1, conf=0.4, tta=True)(np.zeros((64, 64, 3), np.uint8))
    assert np.allclose(d.confidence, [0.45, 0.45]) and sorted(d.xyxy[:, 0].round(3).tolist()) == [15, 39]
    assert len(Detector(model, threads=1, conf=0.46, tta=True)(np.zeros((64, 64, 3), np.uint8))) == 0


def test_tta_on_the_shipped_model_is_mirror_symmetric_and_keeps_the_dishes():
    """The real network: TTA of a mirrored scene is the mirror of TTA of the scene (its two passes swap),
    and TTA finds the same confident dishes as one pass, with boxes that moved little."""
    from edgegrasp.bench.frames import bench_frames
    from edgegrasp.weights import WEIGHTS_DIR

    frames, _ = bench_frames(3, 416)
    path = WEIGHTS_DIR / "yolo-gs-relu-synth_int8.onnx"
    one, tta = Detector(path, threads=1, conf=0.5), Detector(path, threads=1, conf=0.5, tta=True)
    n = 0
    for f in frames:
        h, w = f.bgr.shape[:2]
        a, m = tta(f.bgr), tta(np.ascontiguousarray(f.bgr[:, ::-1]))
        assert len(a) == len(m) > 0
        back = m.xyxy.copy()
        back[:, [0, 2]] = w - m.xyxy[:, [2, 0]]
        oa, om = np.lexsort((a.xyxy[:, 0], a.class_id)), np.lexsort((back[:, 0], m.class_id))
        assert np.allclose(a.xyxy[oa], back[om], atol=1e-2) and (a.class_id[oa] == m.class_id[om]).all()
        assert np.allclose(a.confidence[oa], m.confidence[om], atol=1e-5)
        p = one(f.bgr)
        strong = a[a.confidence >= 0.6]
        for k in range(len(strong)):
            same = p.class_id == strong.class_id[k]
            ious = [_iou(strong.xyxy[k], p.xyxy[j]) for j in np.flatnonzero(same)]
            assert ious and max(ious) > 0.8
            n += 1
    assert n >= 6


def _iou(a, b):
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)
