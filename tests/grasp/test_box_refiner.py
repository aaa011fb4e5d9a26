"""The box refiners: their input region, the shipped models' corrections of wrong boxes on synthetic
scenes they never saw (irregular and square dishes), how extract_grasp uses them (fallback, border,
which shapes), and bad model files."""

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


IRREGULAR = ["chopsticks", "spoon", "fish-dish", "leaf-dish"]
SQUARE = ["square-bowl", "towel-dish", "square-plate"]


def _scenes(seeds, names: list[str], shape: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, str]]:
    """(image, truth box, truth grasp points (k, 2), name) of the whole `shape` dishes of crowded scenes."""
    from edgegrasp.synth import render_scene

    out = []
    for s in seeds:
        rng = np.random.default_rng(s)
        sc = render_scene(s, objects=["round-plate"] + [str(n) for n in rng.choice(names, 3)])
        for o in sc.objects:
            b = np.asarray(o.bbox, float)
            if o.shape == shape and o.fully_visible and o.occluded_fraction == 0 and b.min() > 3 and b.max() < 412:
                out.append((sc.image, b, np.asarray(o.grasp_candidates_uv, float).reshape(-1, 2), o.name))
    return out


@pytest.fixture(scope="module")
def dishes():
    return _scenes(range(900001, 900025, 2), IRREGULAR, "irregular")


@pytest.fixture(scope="module")
def squares():
    return _scenes(range(900101, 900129, 2), SQUARE, "square")


def _one_side_wrong(tb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One side 20 % of the box too short or too long, as detector boxes are."""
    side = np.array([tb[2] - tb[0], tb[3] - tb[1]] * 2)
    wrong = tb.copy()
    k = int(rng.integers(4))
    wrong[k] += (1 if k < 2 else -1) * rng.choice([-1, 1]) * 0.2 * side[k]
    return wrong


def test_input_region_is_the_box_plus_margin_clipped() -> None:
    box = np.array([20.0, 10.0, 60.0, 30.0])  # 40 x 20: 35 % is 14 x 7 px
    assert br.input_region(box, (100, 100)) == (6, 3, 74, 37)
    assert br.input_region(box, (33, 70)) == (6, 3, 70, 33)
    reg = (6, 3, 74, 37)
    np.testing.assert_allclose(br.from_grid([-1, -1, 1, 1, 0, 0], reg), [6, 3, 74, 37, 40, 20])
    assert box_iou(np.array([0, 0, 2, 2]), np.array([1, 0, 3, 2]))[0, 0] == pytest.approx(1 / 3)  # the refined box's test


@pytest.mark.parametrize("shape", ["irregular", "square"])
def test_shipped_model_shortens_the_error_of_wrong_boxes(shape: str, dishes, squares) -> None:
    net = br.load("shipped", shape)
    assert br.load("shipped", shape) is net  # one session per model and process
    assert net.path.name == br.SHIPPED[shape]
    rng = np.random.default_rng(0)
    before, after, kept = [], [], []
    for img, tb, _, _ in dishes if shape == "irregular" else squares:
        wrong = _one_side_wrong(tb, rng)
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
        for params, errs in ((GraspParams(), on), (GraspParams(irregular_box_refiner_model=""), off)):
            g = extract_grasp(img, wrong, "irregular", params=params)
            errs.append(np.hypot(g.u - cen[0, 0], g.v - cen[0, 1]) if g.ok else 99.0)
    assert np.median(on) < np.median(off)
    assert np.mean(np.array(on) > 6) < np.mean(np.array(off) > 6)


def test_extract_grasp_with_the_square_refiner_finds_the_edge_midpoints_of_badly_boxed_squares(squares) -> None:
    rng = np.random.default_rng(2)
    on, off = [], []
    for img, tb, pts, _ in squares:
        wrong = _one_side_wrong(tb, rng)
        for params, errs in ((GraspParams(), on), (GraspParams(square_box_refiner_model=""), off)):
            g = extract_grasp(img, wrong, "square", params=params)
            errs.append(np.hypot(pts[:, 0] - g.u, pts[:, 1] - g.v).min() if g.ok else 99.0)
    assert len(on) >= 20
    # where the wrong side is not the grasped edge both are right, so compare the misses: with the box
    # as given about a third of these grasps are over 6 px, refined none or one
    assert np.mean(np.array(off) > 6) > 0.2
    assert np.mean(np.array(on) > 6) < 0.05 and np.median(on) < 2.0


def test_an_answer_far_from_the_box_keeps_the_box(tmp_path: Path, dishes) -> None:
    img, tb, _, _ = dishes[0]
    dot = _constant_model(tmp_path / "dot.onnx", [0, 0, 0.01, 0.01, 0, 0])  # a 1-px box: IoU ~0
    a = extract_grasp(img, tb, "irregular", params=GraspParams(irregular_box_refiner_model=str(dot)))
    b = extract_grasp(img, tb, "irregular", params=GraspParams(irregular_box_refiner_model=""))
    assert a.ok and (a.u, a.v, a.yaw_deg) == (b.u, b.v, b.yaw_deg)


def test_refined_box_at_the_border_is_cut_off_and_inside_it_is_fitted(tmp_path: Path) -> None:
    img = np.full((120, 160, 3), 80, np.uint8)
    img[30:60, 8:60] = 200
    whole = _constant_model(tmp_path / "whole.onnx", [-1, -1, 1, 1, 0, 0])  # the whole input region
    g = extract_grasp(img, (12, 30, 60, 60), "irregular", params=GraspParams(irregular_box_refiner_model=str(whole)))
    assert not g.ok and g.reason == CUT_OFF_REASON  # the region reaches x = 0
    # inside the image the fit runs in the refined box, as if that box had been given (16-bit gray here)
    img = np.full((120, 160), 80 * 200, np.uint16)
    img[40:70, 50:110] = 200 * 200
    box = np.array([56.0, 44.0, 100.0, 64.0])  # too short on every side
    inner = _constant_model(tmp_path / "inner.onnx", [-0.82, -0.94, 0.92, 1.0, 0.2, -0.2])
    refined = br.from_grid([-0.82, -0.94, 0.92, 1.0], br.input_region(box, img.shape))
    assert refined[0] < 50 and refined[2] > 110 and refined[1] < 40 and refined[3] > 70  # it holds the dish
    a = extract_grasp(img, box, "irregular", params=GraspParams(irregular_box_refiner_model=str(inner)))
    b = extract_grasp(img, refined, "irregular", params=GraspParams(irregular_box_refiner_model=""))
    c = extract_grasp(img, box, "irregular", params=GraspParams(irregular_box_refiner_model=""))
    assert a.ok and (a.u, a.v, a.yaw_deg) == pytest.approx((b.u, b.v, b.yaw_deg))
    assert (c.u, c.v) != pytest.approx((a.u, a.v))
    assert (a.u, a.v) == pytest.approx((79.5, 54.5), abs=1.5)  # the drawn dish's centre


def test_a_box_near_the_border_is_not_refined(tmp_path: Path) -> None:
    # a plate cut by the left border whose box ends 5 px short of it: a refiner answering a smaller,
    # whole dish could let it pass the border tests; within box_refiner_border_px the box stays as given
    # unless the refined box reaches the border
    img = np.full((120, 160, 3), 70, np.uint8)
    cv2.rectangle(img, (0, 30), (70, 95), (210, 200, 190), -1)
    box = np.array([5.0, 30.0, 71.0, 96.0])
    inner = _constant_model(tmp_path / "inner.onnx", [-0.2, -0.5, 0.5, 0.5, 0, 0])  # well inside the box
    params = GraspParams(square_box_refiner_model=str(inner), box_refiner_min_iou=0.0)
    a = extract_grasp(img, box, "square", params=params)
    b = extract_grasp(img, box, "square", params=GraspParams(square_box_refiner_model=""))
    assert b.ok and (a.ok, a.reason, a.u, a.v, a.yaw_deg) == (b.ok, b.reason, b.u, b.v, b.yaw_deg)
    c = extract_grasp(img, box, "square", params=params.replace(box_refiner_border_px=-1.0))  # no such rule
    assert (c.ok, c.u, c.v) != (b.ok, b.u, b.v)
    whole = _constant_model(tmp_path / "whole.onnx", [-1, -1, 1, 1, 0, 0])  # reaches the border: cut off
    g = extract_grasp(img, box, "square", params=params.replace(square_box_refiner_model=str(whole)))
    assert not g.ok and g.reason == CUT_OFF_REASON
    moved = box + [7, 0, 7, 0]  # 12 px from the border: refined
    d = extract_grasp(img, moved, "square", params=params)
    e = extract_grasp(img, moved, "square", params=GraspParams(square_box_refiner_model=""))
    assert (d.ok, d.u, d.v) != (e.ok, e.u, e.v)


def test_missing_or_wrong_model_is_a_clear_error(tmp_path: Path) -> None:
    img = np.full((100, 100, 3), 90, np.uint8)
    missing = tmp_path / "nothing.onnx"
    with pytest.raises(crop_net.CropModelError, match="nothing.onnx.*irregular_box_refiner_model"):
        extract_grasp(img, (20, 20, 70, 60), "irregular", params=GraspParams(irregular_box_refiner_model=str(missing)))
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(_constant_model(tmp_path / "c.onnx", [0] * 6).read_bytes()[:200])
    with pytest.raises(crop_net.CropModelError, match="cut.onnx"):
        br.BoxRefiner(cut)
    from edgegrasp.grasp import centroid_net

    with pytest.raises(crop_net.CropModelError, match="centroid.onnx takes input .*expected \\[N, 3, 64, 64\\]"):
        br.BoxRefiner(centroid_net.shipped_path())
    # a box too small to fit is refused before the refiner is asked; shapes it is not for never open it
    tiny = extract_grasp(img, (20, 20, 21, 60), "irregular", params=GraspParams(irregular_box_refiner_model=str(missing)))
    assert not tiny.ok and tiny.reason == "box too small"
    cv2.circle(img, (50, 50), 25, (220, 220, 220), -1)
    assert extract_grasp(img, (24, 24, 77, 77), "circle", params=GraspParams(irregular_box_refiner_model=str(missing))).ok
    with pytest.raises(crop_net.CropModelError, match="nothing.onnx.*square_box_refiner_model"):
        extract_grasp(img, (24, 24, 77, 77), "square", params=GraspParams(square_box_refiner_model=str(missing)))
    from edgegrasp.grasp import warm_up

    with pytest.raises(crop_net.CropModelError, match="nothing.onnx.*square_box_refiner_model"):
        warm_up(GraspParams(square_box_refiner_model=str(missing)))  # at start-up, not on the first square
    # each shape opens its own setting's file only; without use_fallbacks no refiner runs
    assert br.setting(GraspParams(square_box_refiner_model=str(missing)), "irregular") == "shipped"
    assert br.setting(GraspParams(use_fallbacks=False), "square") == ""
    assert br.setting(GraspParams(), "circle") == ""
