import numpy as np
import pytest
import cv2

from edgegrasp.runtime.preprocess import letterbox, letterbox_transform, preprocess, to_rgb

SIZES = [(480, 640), (640, 480), (416, 416), (100, 37), (37, 100), (1080, 1920), (7, 5), (333, 1)]


@pytest.mark.parametrize("hw", SIZES)
@pytest.mark.parametrize("imgsz", [(416, 416), (320, 640)])
def test_letterbox_geometry_and_round_trip(hw, imgsz):
    h, w = hw
    rng = np.random.default_rng(h * 7 + w)
    img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    chw, t = letterbox(img, imgsz)
    H, W = imgsz
    assert chw.shape == (3, H, W) and chw.dtype == np.float32
    # The resized image keeps the aspect ratio to within rounding and is centred.
    new_w, new_h = round(w * t.scale[0]), round(h * t.scale[1])
    assert new_w == W or new_h == H
    r = min(H / h, W / w)
    assert abs(new_w - w * r) <= 0.5 + 1e-9 and abs(new_h - h * r) <= 0.5 + 1e-9
    left, top = t.pad
    assert left == (W - new_w) // 2 and top == (H - new_h) // 2
    # Padding is exactly 114 / 255, the content is cv2.resize of the RGB image.
    hwc = np.rint(chw.transpose(1, 2, 0) * 255).astype(np.uint8)
    mask = np.ones((H, W), bool)
    mask[top : top + new_h, left : left + new_w] = False
    assert np.all(hwc[mask] == 114)
    content = hwc[top : top + new_h, left : left + new_w]
    expected = img if (new_h, new_w) == (h, w) else cv2.resize(img, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    assert np.array_equal(content, expected)
    # Boxes map to the input and back exactly, and the image's own border maps onto the content border.
    boxes = np.array([[0, 0, w, h], [w * 0.25, h * 0.1, w * 0.75, h * 0.9]], np.float64)
    back = t.to_original(t.to_input(boxes))
    assert np.allclose(back, boxes, atol=1e-3)
    assert np.allclose(t.to_input(boxes[:1]), [[left, top, left + new_w, top + new_h]], atol=1e-3)


def test_letterbox_known_values():
    t = letterbox_transform((480, 640), 416)
    assert t.scale == (0.65, 0.65) and t.pad == (0, 52)
    t = letterbox_transform((100, 50), (64, 64))  # r = 0.64 -> 32x64, 16 px each side
    assert t.pad == (16, 0) and t.scale == (32 / 50, 64 / 100)
    t = letterbox_transform((10, 7), (10, 10))  # odd padding: extra pixel right
    assert t.pad == (1, 0)


def test_letterbox_is_pure():
    img = np.full((30, 50, 3), 7, np.uint8)
    before = img.copy()
    a, _ = letterbox(img, 64)
    b, _ = letterbox(img, 64)
    assert np.array_equal(a, b) and np.array_equal(img, before)


def test_to_rgb_input_kinds():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    bgr = rgb[:, :, ::-1].copy()
    assert np.array_equal(to_rgb(bgr, "bgr"), rgb)
    assert np.array_equal(to_rgb(rgb, "rgb"), rgb)
    assert np.array_equal(to_rgb(bgr), rgb)  # BGR is the default
    gray = rgb[:, :, 0]
    for g in (gray, gray[:, :, None]):
        out = to_rgb(g)
        assert out.shape == (20, 30, 3) and all(np.array_equal(out[:, :, c], gray) for c in range(3))
    alpha = rng.integers(0, 256, (20, 30, 1), dtype=np.uint8)
    assert np.array_equal(to_rgb(np.concatenate([bgr, alpha], 2), "bgr"), rgb)
    assert np.array_equal(to_rgb(np.concatenate([rgb, alpha], 2), "rgb"), rgb)
    assert np.array_equal(to_rgb(rgb.astype(np.uint16) * 257, "rgb"), rgb)
    assert np.array_equal(to_rgb(rgb.astype(np.float32) / 255, "rgb"), rgb)
    assert np.array_equal(to_rgb(rgb.astype(np.float64), "rgb"), rgb)  # floats above 1 are 0..255
    assert to_rgb(np.ones((4, 4), bool)).max() == 255
    for bad in (np.zeros((4, 4, 2), np.uint8), np.zeros((0, 4, 3), np.uint8), np.zeros((2, 2, 2, 3), np.uint8)):
        with pytest.raises(ValueError):
            to_rgb(bad)
    with pytest.raises(ValueError, match="color"):
        to_rgb(rgb, "hsv")


def test_preprocess_batch_and_channel_order():
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for h, w in ((40, 60), (60, 40), (64, 64))]
    batch, ts = preprocess(imgs, 64, color="bgr")
    assert batch.shape == (3, 3, 64, 64) and len(ts) == 3
    for img, chw in zip(imgs, batch):
        assert np.array_equal(chw, letterbox(img[:, :, ::-1], 64)[0])
    bgr_batch, _ = preprocess(imgs, 64, color="bgr", channel_order="BGR")
    assert np.array_equal(bgr_batch, batch[:, ::-1])
