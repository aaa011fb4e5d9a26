"""Peer adapters decode known boxes from tiny onnx.helper models of each output layout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edgegrasp.bench.peers import (
    PeerError,
    YOLOv8Detector,
    YOLOXDetector,
    is_peer_spec,
    letterbox_topleft,
    open_peer,
    parse_peer,
)

NAMES = ["plate", "bowl", "cup"]


def _v8_output(boxes, nc=3, anchors=10, transposed=False) -> np.ndarray:
    """boxes: (cx, cy, w, h, class_id, prob) in input px -> [1, 4 + C, A] (or [1, A, 4 + C])."""
    out = np.zeros((4 + nc, anchors), np.float32)
    out[:4] = np.array([5, 5, 2, 2], np.float32)[:, None]
    for i, (cx, cy, w, h, c, p) in enumerate(boxes):
        out[:4, i] = [cx, cy, w, h]
        out[4 + c, i] = p
    out = out[None]
    return out.transpose(0, 2, 1).copy() if transposed else out


def test_yolov8_decodes_boxes_through_the_letterbox(tmp_path, onnx_const):
    path = onnx_const(tmp_path / "v8.onnx", _v8_output([(32, 24, 20, 10, 1, 0.9), (10, 50, 8, 6, 2, 0.6)]),
                      output_name="output0")
    det = open_peer(path, "yolov8", names=NAMES, conf=0.25, iou=0.45)
    assert isinstance(det, YOLOv8Detector) and det.info.num_classes == 3 and det.info.imgsz == (64, 64)
    # a 128 x 64 (W x H) frame: scale 0.5, 16 px of padding above and below
    d = det.detect(np.zeros((64, 128, 3), np.uint8))
    order = np.argsort(-d.confidence)
    np.testing.assert_allclose(d.confidence[order], [0.9, 0.6], atol=1e-6)
    assert d.class_id[order].tolist() == [1, 2]
    # (cx - w / 2 - pad_x) / 0.5 ...: box 1 is (22, 19, 42, 29) in input px -> (44, 6, 84, 26)
    np.testing.assert_allclose(d.xyxy[order[0]], [44, 6, 84, 26], atol=1e-4)
    np.testing.assert_allclose(d.xyxy[order[1]], [12, 62, 28, 64], atol=1e-4)  # clipped at the bottom edge


def test_yolov8_accepts_a_transposed_output_and_reads_ultralytics_names(tmp_path, onnx_const):
    meta = {"names": "{0: 'plate', 1: 'bowl', 2: 'cup'}", "imgsz": "[64, 64]", "stride": "32"}
    path = onnx_const(tmp_path / "v8t.onnx", _v8_output([(32, 32, 16, 16, 0, 0.8)], transposed=True),
                      metadata=meta, output_name="output0")
    det = open_peer(path, "yolov8")
    assert det.info.names == tuple(NAMES)
    d = det.detect(np.zeros((64, 64, 3), np.uint8))
    assert len(d) == 1 and d.class_id[0] == 0
    np.testing.assert_allclose(d.xyxy[0], [24, 24, 40, 40], atol=1e-4)


def test_yolov8_preprocessing_is_centred_rgb_over_255(tmp_path, onnx_const):
    path = onnx_const(tmp_path / "v8p.onnx", _v8_output([]), output_name="output0")
    det = open_peer(path, "yolov8", names=NAMES)
    img = np.zeros((32, 64, 3), np.uint8)
    img[..., 0] = 255  # BGR blue
    chw, t = det.prepare(img, "bgr")
    assert chw.shape == (3, 64, 64) and t.pad == (0, 16)
    assert chw[2, 30, 30] == pytest.approx(1.0) and chw[0, 30, 30] == 0.0  # RGB order, / 255
    assert chw[0, 2, 2] == pytest.approx(114 / 255)  # centred padding


def _yolox_raw(entries, nc=3, imgsz=(64, 64), strides=(8, 16, 32)) -> np.ndarray:
    """entries: (level, gx, gy, tx, ty, tw, th, obj, class_id, prob) -> raw [1, A, 5 + C]."""
    h, w = imgsz
    sizes = [(h // s) * (w // s) for s in strides]
    out = np.zeros((sum(sizes), 5 + nc), np.float32)
    for lvl, gx, gy, tx, ty, tw, th, obj, c, p in entries:
        idx = sum(sizes[:lvl]) + gy * (w // strides[lvl]) + gx
        out[idx, :5] = [tx, ty, tw, th, obj]
        out[idx, 5 + c] = p
    return out[None]


def test_yolox_raw_grid_offsets_are_decoded_with_strides(tmp_path, onnx_const):
    raw = _yolox_raw([
        (0, 3, 2, 0.5, 0.25, math.log(2.5), math.log(1.25), 0.8, 2, 0.9),  # stride 8 -> cx 28, cy 18, w 20, h 10
        (2, 0, 1, 0.5, 0.5, 0.0, 0.0, 0.9, 0, 1.0),                       # stride 32 -> cx 16, cy 48, 32 x 32
    ])
    path = onnx_const(tmp_path / "yolox.onnx", raw, output_name="output")
    det = open_peer(path, "yolox", names=NAMES, conf=0.3)
    assert isinstance(det, YOLOXDetector) and not det.decoded
    d = det.detect(np.zeros((64, 64, 3), np.uint8))
    by_class = {int(c): (b, s) for b, s, c in zip(d.xyxy, d.confidence, d.class_id)}
    np.testing.assert_allclose(by_class[2][0], [18, 13, 38, 23], atol=1e-4)
    assert by_class[2][1] == pytest.approx(0.72, abs=1e-6)  # objectness x class probability
    np.testing.assert_allclose(by_class[0][0], [0, 32, 32, 64], atol=1e-4)


def test_yolox_top_left_letterbox_maps_back(tmp_path, onnx_const):
    raw = _yolox_raw([(0, 3, 2, 0.5, 0.25, math.log(2.5), math.log(1.25), 0.8, 1, 0.9)])
    det = open_peer(onnx_const(tmp_path / "yolox2.onnx", raw, output_name="output"), "yolox", names=NAMES)
    d = det.detect(np.zeros((64, 128, 3), np.uint8))  # W 128: ratio 0.5, image at the top-left, no offset
    assert len(d) == 1
    np.testing.assert_allclose(d.xyxy[0], [36, 26, 76, 46], atol=1e-4)


def test_yolox_preprocessing_is_bgr_0_255_top_left(tmp_path, onnx_const):
    det = open_peer(onnx_const(tmp_path / "yolox3.onnx", _yolox_raw([]), output_name="output"), "yolox", names=NAMES)
    img = np.zeros((32, 64, 3), np.uint8)
    img[..., 0] = 200  # BGR: blue 200
    chw, t = det.prepare(img, "bgr")
    assert t.pad == (0, 0) and t.scale == (1.0, 1.0)
    assert chw[0, 10, 10] == 200 and chw[2, 10, 10] == 0  # BGR order kept, no / 255
    assert (chw[:, 32:, :] == 114).all()  # padding below the image, none above
    padded, _ = letterbox_topleft(img[..., ::-1].copy(), (64, 64))
    assert padded.shape == (64, 64, 3)


def test_yolox_decoded_and_logits(tmp_path, onnx_const):
    out = np.zeros((1, 84, 8), np.float32)
    out[0, :, 4:] = -10.0  # logits: sigmoid -> ~0
    out[0, 5] = [30, 20, 10, 8, 3.0, 3.0, -10.0, -10.0]  # decoded box, objectness / class logits
    det = YOLOXDetector(onnx_const(tmp_path / "yoloxd.onnx", out, output_name="output"), names=NAMES,
                        decoded=True, logits=True, conf=0.5)
    assert det.info.extra["adapter"] == "yolox-decoded"
    d = det.detect(np.zeros((64, 64, 3), np.uint8))
    s = 1 / (1 + math.exp(-3.0))
    assert len(d) == 1 and d.confidence[0] == pytest.approx(s * s, rel=1e-5)
    np.testing.assert_allclose(d.xyxy[0], [25, 16, 35, 24], atol=1e-4)


def test_layout_errors_are_clear(tmp_path, onnx_const):
    decoded_like = np.zeros((1, 50, 8), np.float32)  # 50 anchors: not the 84 of a 64x64 grid
    det = open_peer(onnx_const(tmp_path / "odd.onnx", decoded_like, output_name="output"), "yolox", names=NAMES)
    with pytest.raises(PeerError, match="yolox-decoded"):
        det.detect(np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(PeerError, match="class names"):
        open_peer(onnx_const(tmp_path / "v8n.onnx", _v8_output([]), output_name="output0"), "yolov8",
                  names=["a", "b"])
    with pytest.raises(PeerError, match="unknown adapter"):
        parse_peer("model.onnx:ssd")
    assert parse_peer("dir/m.onnx:YOLOX") [1] == "yolox"
    assert is_peer_spec("m.onnx:yolov8") and not is_peer_spec("m.onnx") and not is_peer_spec("C:/m.onnx")
