"""The box refiner: its input region, the shipped model's corrections of wrong boxes on synthetic
scenes it never saw, how extract_grasp uses it (fallback, border, centroid), and bad model files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from edgegrasp.datasets.dataset import box_iou
from edgegrasp.grasp import CUT_OFF_REASON, GraspParams, extract_grasp
from edgegrasp.grasp import box_refiner as br
from edgegrasp.grasp import crop_net


def _constant_model(path: Path, out: list[float]) -> Path:
    """An ONNX model with the refiner's input and output that answers `out` for every crop."""
    from onnx import TensorProto, helper, numpy_helper, save

    S = br.INPUT_PX
    x = helper.make_tensor_value_info("maps", TensorProto.FLOAT, ["n", 3, S, S])
    y = helper.make_tensor_value_info("box", TensorProto.FLOAT, ["n", 6])
    w = numpy_helper.from_array(np.zeros((3 * S * S, 6), np.float32), "w")
    b = numpy_helper.from_array(np.asarray(out, np.float32), "b")
    nodes = [helper.make_node("Flatten", ["maps"], ["f"]), helper.make_node("Gemm", ["f", "w", "b"], ["box"])]
    graph = helper.make_graph(nodes, "constant", [x], [y], initializer=[w, b])
    save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return path


def _scenes(seeds) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, str]]:
    """(image, truth box, truth centroid, name) of the whole irregular dishes of crowded scenes."""
    from edgegrasp.synth import render_scene

    out = []
    for s in seeds:
        rng = np.random.default_rng(s)
        names = [str(n) for n in rng.choice(["chopsticks", "spoon", "fish-dish", "leaf-dish"], 3)]
        sc = render_scene(s, objects=["round-plate"] + names)
        for o in sc.objects:
            b = np.asarray(o.bbox, float)
            if o.shape == "irregular" and o.fully_visible and o.occluded_fraction == 0 and b.min() > 3 and b.max() < 412:
                out.append((sc.image, b, np.asarray(o.grasp_candidates_uv, float).reshape(-1, 2)[0], o.name))
    return out


@pytest.fixture(scope="module")
def dishes():
    return _scenes(range(900001, 900025, 2))


def test_input_region_is_the_box_plus_margin_clipped() -> None:
    box = np.array([20.0, 10.0, 60.0, 30.0])  # 40 x 20: 35 % is 14 x 7 px
    assert br.input_region(box, (100, 100)) == (6, 3, 74, 37)
    assert br.input_region(box, (33, 70)) == (6, 3, 70, 33)
    reg = (6, 3, 74, 37)
    np.testing.assert_allclose(br.from_grid([-1, -1, 1, 1, 0, 0], reg), [6, 3, 74, 37, 40, 20])
    assert box_iou(np.array([0, 0, 2, 2]), np.array([1, 0, 3, 2]))[0, 0] == pytest.approx(1 / 3)  # the refined box's test


def test_shipped_model_shortens_the_error_of_wrong_boxes(dishes) -> None:
    net = br.load("shipped")
    assert br.load("shipped") is net  # one session per model and process
    rng = np.random.default_rng(0)
    before, after, kept = [], [], []
    for img, tb, _, _ in dishes:
        side = np.array([tb[2] - tb[0], tb[3] - tb[1]] * 2)
        wrong = tb.copy()
        k = int(rng.integers(4))  # one side 20 % of the box too short or too long, as detector boxes are
        wrong[k] += (1 if k < 2 else -1) * rng.choice([-1, 1]) * 0.2 * side[k]
        before.append(np.abs(wrong - tb).max())
        after.append(np.abs(net.refine_box(img, wrong)[0] - tb).max())
        kept.append(np.abs(net.refine_box(img, tb)[0] - tb).max())
    assert len(before) >= 20
    assert np.median(after) < 0.5 * np.median(before)
    assert np.median(kept) < 2.5  # a right box stays about right


def test_extract_grasp_with_the_refiner_finds_the_centroid_of_badly_boxed_dishes(dishes) -> None:
    rng = np.random.default_rng(1)
    on, off = [], []
    for img, tb, cen, _ in dishes:
        side = np.array([tb[2] - tb[0], tb[3] - tb[1]] * 2)
        wrong = tb + np.array([1, 1, -1, -1]) * rng.choice([0.0, 0.25], 4) * side  # some sides cut short
        for params, errs in ((GraspParams(), on), (GraspParams(box_refiner_model=""), off)):
            g = extract_grasp(img, wrong, "irregular", params=params)
            errs.append(np.hypot(g.u - cen[0], g.v - cen[1]) if g.ok else 99.0)
    assert np.median(on) < np.median(off)
    assert np.mean(np.array(on) > 6) < np.mean(np.array(off) > 6)


def test_an_answer_far_from_the_box_keeps_the_box(tmp_path: Path, dishes) -> None:
    img, tb, _, _ = dishes[0]
    dot = _constant_model(tmp_path / "dot.onnx", [0, 0, 0.01, 0.01, 0, 0])  # a 1-px box: IoU ~0
    a = extract_grasp(img, tb, "irregular", params=GraspParams(box_refiner_model=str(dot)))
    b = extract_grasp(img, tb, "irregular", params=GraspParams(box_refiner_model=""))
    assert a.ok and (a.u, a.v, a.yaw_deg) == (b.u, b.v, b.yaw_deg)


def test_refined_box_at_the_border_is_cut_off_and_inside_it_is_fitted(tmp_path: Path) -> None:
    img = np.full((120, 160, 3), 80, np.uint8)
    img[30:60, 8:60] = 200
    whole = _constant_model(tmp_path / "whole.onnx", [-1, -1, 1, 1, 0, 0])  # the whole input region
    g = extract_grasp(img, (8, 30, 60, 60), "irregular", params=GraspParams(box_refiner_model=str(whole)))
    assert not g.ok and g.reason == CUT_OFF_REASON  # the region reaches x = 0
    # inside the image the fit runs in the refined box, as if that box had been given (16-bit gray here)
    img = np.full((120, 160), 80 * 200, np.uint16)
    img[40:70, 50:110] = 200 * 200
    box = np.array([56.0, 44.0, 100.0, 64.0])  # too short on every side
    inner = _constant_model(tmp_path / "inner.onnx", [-0.82, -0.94, 0.92, 1.0, 0.2, -0.2])
    refined = br.from_grid([-0.82, -0.94, 0.92, 1.0], br.input_region(box, img.shape))
    assert refined[0] < 50 and refined[2] > 110 and refined[1] < 40 and refined[3] > 70  # it holds the dish
    a = extract_grasp(img, box, "irregular", params=GraspParams(box_refiner_model=str(inner)))
    b = extract_grasp(img, refined, "irregular", params=GraspParams(box_refiner_model=""))
    c = extract_grasp(img, box, "irregular", params=GraspParams(box_refiner_model=""))
    assert a.ok and (a.u, a.v, a.yaw_deg) == pytest.approx((b.u, b.v, b.yaw_deg))
    assert (c.u, c.v) != pytest.approx((a.u, a.v))
    assert (a.u, a.v) == pytest.approx((79.5, 54.5), abs=1.5)  # the drawn dish's centre


def test_missing_or_wrong_model_is_a_clear_error(tmp_path: Path) -> None:
    img = np.full((100, 100, 3), 90, np.uint8)
    missing = tmp_path / "nothing.onnx"
    with pytest.raises(crop_net.CropModelError, match="nothing.onnx.*box_refiner_model"):
        extract_grasp(img, (20, 20, 70, 60), "irregular", params=GraspParams(box_refiner_model=str(missing)))
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(_constant_model(tmp_path / "c.onnx", [0] * 6).read_bytes()[:200])
    with pytest.raises(crop_net.CropModelError, match="cut.onnx"):
        br.BoxRefiner(cut)
    from edgegrasp.grasp import centroid_net

    with pytest.raises(crop_net.CropModelError, match="centroid.onnx takes input .*expected \\[N, 3, 64, 64\\]"):
        br.BoxRefiner(centroid_net.shipped_path())
    # a box too small to fit is refused before the refiner is asked; shapes it is not for never open it
    tiny = extract_grasp(img, (20, 20, 21, 60), "irregular", params=GraspParams(box_refiner_model=str(missing)))
    assert not tiny.ok and tiny.reason == "box too small"
    cv2.circle(img, (50, 50), 25, (220, 220, 220), -1)
    assert extract_grasp(img, (24, 24, 77, 77), "circle", params=GraspParams(box_refiner_model=str(missing))).ok
