"""The stick-strip network (edgegrasp.grasp.stick_net): its strip, its mirrors, the shipped model on
drawn chopstick pairs, and where extract_grasp asks it."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from edgegrasp.grasp import GraspParams, crop_net, extract_grasp, extract_grasp_geometry
from edgegrasp.grasp import stick_net as sn

sys.path.insert(0, str(Path(__file__).parent))
import drawing as D  # noqa: E402

H, W = sn.STRIP_HW


def _linear_model(path: Path, w: np.ndarray, b) -> Path:
    """An ONNX model with the stick network's input and output that answers flatten(maps) @ w + b."""
    from onnx import TensorProto, helper, numpy_helper, save

    x = helper.make_tensor_value_info("maps", TensorProto.FLOAT, ["n", 3, H, W])
    y = helper.make_tensor_value_info("ts", TensorProto.FLOAT, ["n", 2])
    inits = [numpy_helper.from_array(np.asarray(w, np.float32), "w"), numpy_helper.from_array(np.asarray(b, np.float32), "b")]
    nodes = [helper.make_node("Flatten", ["maps"], ["f"]), helper.make_node("Gemm", ["f", "w", "b"], ["ts"])]
    save(helper.make_model(helper.make_graph(nodes, "linear", [x], [y], initializer=inits),
                           opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return path


def _pair(seed: int, back, tip, **kw):
    rng = np.random.default_rng(seed)
    img = D.background(220, 260, rng)
    corners = D.chopstick_pair(img, back, tip, rng, **kw)
    cen, _ = D.hull_centroid(corners)
    return D.noise(img, rng), corners, cen


def test_the_strip_maps_image_points_to_strip_coordinates_and_back() -> None:
    point, box = np.array([120.0, 90.0]), np.array([60.0, 40.0, 190.0, 150.0])
    frame = sn.strip_frame(point, 30.0, box)
    d, n, t0, t1, hs = frame
    assert np.isclose(d @ n, 0.0) and np.isclose(np.hypot(*d), 1.0)
    assert np.isclose(np.degrees(np.arctan2(d[1], d[0])), 120.0)  # along the pair: the yaw turned by 90 deg
    assert t0 < 0 < t1 and np.isclose(hs, sn.S_HALF * (t1 - t0) / (1 + 2 * sn.T_MARGIN))
    for q in ([0.0, 0.0], [-0.7, 0.4], [0.9, -0.95]):
        assert np.allclose(sn.to_strip(sn.from_strip(np.array(q), point, frame), point, frame), q)
    # a bright dot on a dark frame shows at its strip position (row across, column along)
    img = np.full((200, 260, 3), 40, np.uint8)
    dot = sn.from_strip(np.array([0.5, -0.5]), point, frame)
    img[int(round(dot[1])) - 1:int(round(dot[1])) + 2, int(round(dot[0])) - 1:int(round(dot[0])) + 2] = 250
    m = sn.strip_maps(img, point, frame)
    assert m.shape == (3, H, W) and m.dtype == np.float32
    r, c = np.unravel_index(np.argmax(m[0]), m[0].shape)
    assert abs((c + 0.5) / W * 2 - 1 - 0.5) < 0.03 and abs((r + 0.5) / H * 2 - 1 + 0.5) < 0.1


def test_the_point_averages_the_mirrored_strips_turned_back(tmp_path: Path) -> None:
    point, box = np.array([120.0, 90.0]), np.array([60.0, 40.0, 190.0, 150.0])
    frame = sn.strip_frame(point, -20.0, box)
    img = np.full((200, 260, 3), 40, np.uint8)
    dot = sn.from_strip(np.array([0.4, 0.3]), point, frame)
    img[int(round(dot[1])) - 1:int(round(dot[1])) + 2, int(round(dot[0])) - 1:int(round(dot[0])) + 2] = 250
    # a model that follows the dot: its output is the mass-weighted strip coordinate of the first map
    cols = np.broadcast_to((np.arange(W) + 0.5) / W * 2 - 1, (H, W))
    rows = np.broadcast_to(((np.arange(H) + 0.5) / H * 2 - 1)[:, None], (H, W))
    w = np.zeros((3 * H * W, 2))
    w[: H * W, 0], w[: H * W, 1] = cols.ravel() / 40.0, rows.ravel() / 40.0
    net = sn.StickNet(_linear_model(tmp_path / "dot.onnx", w, [0.0, 0.0]))
    plain = sn.from_strip(net.run(sn.strip_maps(img, point, frame)), point, frame)
    assert np.hypot(*(plain - point)) > 5.0  # the model moves the point: the test can tell signs apart
    for k in (1, 2, 4):  # each mirror sees the dot mirrored and turns it back
        assert np.allclose(net.point(img, point, -20.0, box, mirrors=k), plain, atol=1e-4)
    # an answer that does not depend on the strip averages out to the strip's middle over mirrors
    const = sn.StickNet(_linear_model(tmp_path / "const.onnx", np.zeros((3 * H * W, 2)), [0.5, 0.2]))
    assert np.allclose(const.point(img, point, -20.0, box, mirrors=1), sn.from_strip(np.array([0.5, 0.2]), point, frame))
    for k in (2, 4):
        assert np.allclose(const.point(img, point, -20.0, box, mirrors=k), sn.from_strip(np.zeros(2), point, frame))
    with pytest.raises(ValueError, match="mirrors"):
        const.point(img, point, -20.0, box, mirrors=3)
    with pytest.raises(ValueError, match="irregular_stick_mirrors"):
        GraspParams(irregular_stick_mirrors=8)


def test_a_model_of_the_wrong_input_is_a_clear_error(tmp_path: Path) -> None:
    from onnx import TensorProto, helper, save

    x = helper.make_tensor_value_info("maps", TensorProto.FLOAT, ["n", 3, 32, 32])
    y = helper.make_tensor_value_info("ts", TensorProto.FLOAT, ["n", 2])
    save(helper.make_model(helper.make_graph([helper.make_node("ReduceMean", ["maps"], ["r"], axes=[2, 3], keepdims=0),
                                              helper.make_node("Slice", ["r", "s", "e", "a"], ["ts"])], "bad", [x], [y],
                                             initializer=[helper.make_tensor(k, TensorProto.INT64, [1], [v])
                                                          for k, v in (("s", 0), ("e", 2), ("a", 1))]),
                           opset_imports=[helper.make_opsetid("", 17)]), str(tmp_path / "square.onnx"))
    with pytest.raises(crop_net.CropModelError, match=r"expected \[N, 3, 32, 160\]"):
        sn.StickNet(tmp_path / "square.onnx")
    p = GraspParams(irregular_stick_model=str(tmp_path / "missing.onnx"))
    img, corners, _ = _pair(3, (60, 160), (200, 60))
    with pytest.raises(crop_net.CropModelError, match="irregular_stick_model"):
        extract_grasp(img, D.bbox(corners), "irregular", params=p, class_name="chopsticks")


@pytest.mark.parametrize("seed, back, tip", [(11, (50, 170), (210, 60)), (12, (215, 165), (60, 45)), (13, (40, 110), (220, 120))])
def test_the_shipped_model_finds_the_centroid_of_drawn_tapered_pairs(seed: int, back, tip) -> None:
    img, corners, cen = _pair(seed, back, tip, w_back=6.5, w_tip=3.2, gap_back=4.0, gap_tip=1.5)
    box = D.bbox(corners)
    g = extract_grasp(img, box, "irregular", class_name="chopsticks")
    before = extract_grasp(img, box, "irregular", params=GraspParams(irregular_stick_model=""), class_name="chopsticks")
    assert g.ok and before.ok and g.reason is None  # note_method is off by default
    err, err_before = np.hypot(g.u - cen[0], g.v - cen[1]), np.hypot(before.u - cen[0], before.v - cen[1])
    assert err < 1.5, (err, err_before)  # 0.3-0.9 px with the shipped file; the fit alone 0.8-6.9
    # the midpoint of the sticks is about 4 px from the centroid: the model sees the taper
    mid = (np.asarray(back, float) + np.asarray(tip, float)) / 2
    assert np.hypot(*(mid - cen)) > 3.0 and err < np.hypot(*(mid - cen))
    # a box that ends a fifth of the way short of the tips (as a detector's box of sticks often does)
    part = corners.copy()
    part[[1, 2, 5, 6]] = np.asarray(back, float) + 0.8 * (part[[1, 2, 5, 6]] - np.asarray(back, float))
    short = extract_grasp(img, D.bbox(part), "irregular", class_name="chopsticks")
    short_before = extract_grasp(img, D.bbox(part), "irregular", params=GraspParams(irregular_stick_model=""),
                                 class_name="chopsticks")
    e_short, e_short_before = np.hypot(short.u - cen[0], short.v - cen[1]), np.hypot(short_before.u - cen[0], short_before.v - cen[1])
    assert e_short < 1.5 and e_short < e_short_before, (e_short, e_short_before)


def test_only_stick_classes_in_colour_frames_ask_the_network() -> None:
    img, corners, _ = _pair(21, (60, 160), (200, 60))
    box = D.bbox(corners)
    off = GraspParams(irregular_stick_model="", note_method=True)
    on = GraspParams(note_method=True)
    g, geom = extract_grasp_geometry(img, box, "irregular", params=on, class_name="chopsticks")
    assert g.reason.startswith("stick network") and geom.center_uv == pytest.approx((g.u, g.v))
    for kw in ({"class_name": "spoon"}, {"class_name": None}):
        a = extract_grasp(img, box, "irregular", params=on, **kw)
        b = extract_grasp(img, box, "irregular", params=off, **kw)
        assert (a.u, a.v) == (b.u, b.v) and not (a.reason or "").startswith("stick network")
    gray = img[:, :, 1].copy()
    a = extract_grasp(gray, box, "irregular", params=on, class_name="chopsticks")
    b = extract_grasp(gray, box, "irregular", params=off, class_name="chopsticks")
    assert (a.u, a.v) == (b.u, b.v)
    other = GraspParams(note_method=True, irregular_stick_classes=("spoon",))
    a = extract_grasp(img, box, "irregular", params=other, class_name="chopsticks")
    assert (a.u, a.v) == (extract_grasp(img, box, "irregular", params=off, class_name="chopsticks").u,
                          extract_grasp(img, box, "irregular", params=off, class_name="chopsticks").v)
    # a BGRA frame of the same pixels gives the colour frame's answer
    bgra = np.concatenate([img, np.full(img.shape[:2] + (1,), 255, np.uint8)], 2)
    assert (extract_grasp(bgra, box, "irregular", class_name="chopsticks").u) == pytest.approx(g.u)


def test_bad_crops_with_the_stick_class_give_a_grasp_or_a_reason_never_an_exception() -> None:
    flat = np.full((120, 160, 3), 90, np.uint8)
    noise = np.random.default_rng(5).integers(0, 255, (120, 160, 3)).astype(np.uint8)
    for img, box in ((flat, (20, 20, 140, 100)), (noise, (20, 20, 140, 100)), (noise, (10, 50, 150, 53)),
                     (noise, (70, 10, 73, 110)), (noise[:8, :8], (1, 1, 6, 6))):
        g = extract_grasp(img, box, "irregular", class_name="chopsticks")
        assert g.ok or g.reason, (box, g)
        if g.ok:
            assert np.isfinite([g.u, g.v]).all()
