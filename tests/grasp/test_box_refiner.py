"""The box refiners: their input region, the shipped models' corrections of wrong boxes on synthetic
scenes they never saw (irregular and square dishes), how extract_grasp uses them (fallback, border,
which shapes), and bad model files."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from edgegrasp.datasets.dataset import box_iou
from edgegrasp.grasp import CUT_OFF_REASON, GraspParams, extract_grasp
from edgegrasp.grasp import box_refiner as br
from edgegrasp.grasp import crop_net


def _linear_model(path: Path, w: np.ndarray, b) -> Path:
    """An ONNX model with the refiner's input and output that answers flatten(maps) @ w + b."""
    from onnx import TensorProto, helper, numpy_helper, save

    S = br.INPUT_PX
    x = helper.make_tensor_value_info("maps", TensorProto.FLOAT, ["n", 3, S, S])
    y = helper.make_tensor_value_info("box", TensorProto.FLOAT, ["n", 6])
    inits = [numpy_helper.from_array(np.asarray(w, np.float32), "w"), numpy_helper.from_array(np.asarray(b, np.float32), "b")]
    nodes = [helper.make_node("Flatten", ["maps"], ["f"]), helper.make_node("Gemm", ["f", "w", "b"], ["box"])]
    graph = helper.make_graph(nodes, "linear", [x], [y], initializer=inits)
    save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), str(path))
    return path


def _constant_model(path: Path, out: list[float]) -> Path:
    """An ONNX model with the refiner's input and output that answers `out` for every crop."""
    return _linear_model(path, np.zeros((3 * br.INPUT_PX ** 2, 6)), out)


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
    on, no_class, off = [], [], []
    for img, tb, cen, name in dishes:
        side = np.array([tb[2] - tb[0], tb[3] - tb[1]] * 2)
        wrong = tb + np.array([1, 1, -1, -1]) * rng.choice([0.0, 0.25], 4) * side  # some sides cut short
        for params, errs, cls in ((GraspParams(), on, name), (GraspParams(), no_class, None),
                                  (GraspParams(irregular_box_refiner_model=""), off, name)):
            g = extract_grasp(img, wrong, "irregular", params=params, class_name=cls)
            errs.append(np.hypot(g.u - cen[0, 0], g.v - cen[0, 1]) if g.ok else 99.0)
    on, no_class, off = np.array(on), np.array(no_class), np.array(off)
    # a quarter of a side cut off is a hard box: with the class about 36 % of these grasps are still
    # over 6 px, 39 % without it (medians about 1.7, 4.0 and 9.3 px, means 5.1, 6.5 and 10.7; session
    # 23's file, its centroid averaged over the symmetries; with session 22's the two shares were equal)
    assert np.median(on) < np.median(no_class) < np.median(off)
    assert np.mean(on) < np.mean(no_class) < np.mean(off)
    assert np.mean(on > 6) <= np.mean(no_class > 6) < np.mean(off > 6)


@pytest.mark.parametrize("shape", ["irregular", "square"])
def test_the_shipped_refiners_read_the_class(shape: str, dishes, squares) -> None:
    net = br.load("shipped", shape)
    assert net.classes == {"irregular": ("leaf-dish", "fish-dish", "chopsticks", "chopstick-rest", "spoon"),
                           "square": ("square-plate", "square-bowl", "towel-dish")}[shape]
    rng = np.random.default_rng(0)
    given, hidden = [], []
    for img, tb, _, name in dishes if shape == "irregular" else squares:
        wrong = _one_side_wrong(tb, rng)
        given.append(np.abs(net.refine_box(img, wrong, name)[0] - tb).max())
        hidden.append(np.abs(net.refine_box(img, wrong)[0] - tb).max())
    # irregular about 3.3 against 4.4 px, squares 3.3 against 3.7 (validation: p95 12.0 / 14.9, 5.71 / 6.71)
    assert np.mean(given) < {"irregular": 0.85, "square": 0.95}[shape] * np.mean(hidden)


def test_extract_grasp_with_the_square_refiner_finds_the_edge_midpoints_of_badly_boxed_squares(squares) -> None:
    rng = np.random.default_rng(2)
    on, off = [], []
    for img, tb, pts, name in squares:
        wrong = _one_side_wrong(tb, rng)
        for params, errs in ((GraspParams(), on), (GraspParams(square_box_refiner_model=""), off)):
            g = extract_grasp(img, wrong, "square", params=params, class_name=name)
            errs.append(np.hypot(pts[:, 0] - g.u, pts[:, 1] - g.v).min() if g.ok else 99.0)
    assert len(on) >= 20
    # where the wrong side is not the grasped edge both are right, so compare the misses: with the box
    # as given about a third of these 28 grasps are over 6 px, refined 2 (session 21's file without the
    # class input: 1; this one with the class hidden: 3)
    assert np.mean(np.array(off) > 6) > 0.2
    assert np.mean(np.array(on) > 6) < 0.1 and np.median(on) < 2.0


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
    as_box = GraspParams(irregular_box_refiner_model=str(inner), irregular_second_pass_cells=-1,
                         irregular_refiner_point_below=0.0)  # the fit's own point, in the box of one pass
    a = extract_grasp(img, box, "irregular", params=as_box)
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


def _class_model(path: Path, classes: list[str] | None, base: list[float], per_class: list[list[float]],
                 n_class: int | None = None) -> Path:
    """A refiner model with a class input: it answers `base` plus the row of `per_class` of the one-hot
    class, for every crop; `classes` go into its metadata (None: no metadata)."""
    from onnx import TensorProto, helper, numpy_helper, save

    S, K = br.INPUT_PX, n_class or len(per_class)
    x = helper.make_tensor_value_info("maps", TensorProto.FLOAT, ["n", 3, S, S])
    c = helper.make_tensor_value_info("class", TensorProto.FLOAT, ["n", K])
    y = helper.make_tensor_value_info("box", TensorProto.FLOAT, ["n", 6])
    inits = [numpy_helper.from_array(np.zeros((3 * S * S, 6), np.float32), "w"),
             numpy_helper.from_array(np.asarray(base, np.float32), "b"),
             numpy_helper.from_array(np.asarray(per_class, np.float32).reshape(K, 6), "wc")]
    nodes = [helper.make_node("Flatten", ["maps"], ["f"]), helper.make_node("Gemm", ["f", "w", "b"], ["m"]),
             helper.make_node("MatMul", ["class", "wc"], ["k"]), helper.make_node("Add", ["m", "k"], ["box"])]
    model = helper.make_model(helper.make_graph(nodes, "by-class", [x, c], [y], initializer=inits),
                              opset_imports=[helper.make_opsetid("", 17)])
    if classes is not None:
        helper.set_model_props(model, {br.CLASSES_KEY: json.dumps(classes)})
    save(model, str(path))
    return path


def test_a_class_input_gets_the_one_hot_class_and_zeros_without_one(tmp_path: Path) -> None:
    # two classes whose answers are two different boxes inside the input region
    base = [0, 0, 0, 0, 0, 0]
    per_class = [[-0.6, -0.6, 0.6, 0.6, 0.1, 0.1], [-0.3, -0.3, 0.3, 0.3, -0.1, -0.1]]
    net = br.BoxRefiner(_class_model(tmp_path / "c.onnx", ["fish-dish", "chopsticks"], base, per_class))
    assert net.classes == ("fish-dish", "chopsticks")
    np.testing.assert_array_equal(net.class_input("chopsticks"), [[0, 1]])
    np.testing.assert_array_equal(net.class_input("round-plate"), [[0, 0]])
    np.testing.assert_array_equal(net.class_input(None), [[0, 0]])
    img = np.full((200, 200, 3), 90, np.uint8)
    box = np.array([60.0, 60.0, 140.0, 140.0])
    reg = br.input_region(box, img.shape[:2])
    for name, row in (("fish-dish", 0), ("chopsticks", 1)):
        got, _ = net.refine_box(img, box, name)
        np.testing.assert_allclose(got, br.from_grid(per_class[row][:4], reg), atol=1e-4)
    got, _ = net.refine_box(img, box, "spoon")  # a class it was not trained on: zeros, the base answer
    np.testing.assert_allclose(got, br.from_grid([0, 0, 0, 0], reg), atol=1e-4)


def test_extract_grasp_passes_the_class_name_unless_told_not_to(tmp_path: Path) -> None:
    # the dish is the bright block; only the "fish-dish" row of the model gives its box
    img = np.full((200, 200, 3), 70, np.uint8)
    img[70:130, 60:140] = 210
    box = np.array([64.0, 74.0, 120.0, 110.0])  # too short
    reg = br.input_region(box, img.shape[:2])
    right = [(60 - reg[0]) / (reg[2] - reg[0]) * 2 - 1, (70 - reg[1]) / (reg[3] - reg[1]) * 2 - 1,
             (140 - reg[0]) / (reg[2] - reg[0]) * 2 - 1, (130 - reg[1]) / (reg[3] - reg[1]) * 2 - 1]
    given = [(box[0] - reg[0]) / (reg[2] - reg[0]) * 2 - 1, (box[1] - reg[1]) / (reg[3] - reg[1]) * 2 - 1,
             (box[2] - reg[0]) / (reg[2] - reg[0]) * 2 - 1, (box[3] - reg[1]) / (reg[3] - reg[1]) * 2 - 1]
    delta = [r - g for r, g in zip(right, given)] + [0, 0]
    model = _class_model(tmp_path / "c.onnx", ["fish-dish", "chopsticks"], given + [0, 0], [delta, [0] * 6])
    p = GraspParams(irregular_box_refiner_model=str(model), irregular_second_pass_cells=-1,
                    irregular_refiner_point_below=0.0)  # the fit in the box the class gave
    fish = extract_grasp(img, box, "irregular", params=p, class_name="fish-dish")
    assert fish.ok and (fish.u, fish.v) == pytest.approx((99.5, 99.5), abs=1.5)  # the block's centre
    truth_box = extract_grasp(img, (60, 70, 140, 130), "irregular", params=GraspParams(irregular_box_refiner_model=""))
    assert (fish.u, fish.v) == pytest.approx((truth_box.u, truth_box.v), abs=0.6)
    as_given = extract_grasp(img, box, "irregular", params=GraspParams(irregular_box_refiner_model=""))
    assert not as_given.ok  # inside the block the given box holds no outline
    for g in (extract_grasp(img, box, "irregular", params=p),  # no class: the given box (the base answer)
              extract_grasp(img, box, "irregular", params=p, class_name="chopsticks"),
              extract_grasp(img, box, "irregular", params=p.replace(box_refiner_class=False), class_name="fish-dish")):
        assert (g.ok, g.reason) == (as_given.ok, as_given.reason)
    # extract_grasps gives each detection its class name from the detector's names
    from edgegrasp.grasp import extract_grasps
    from edgegrasp.results import Detections

    dets = Detections([box, box], [0.9, 0.9], [0, 1], ["fish-dish", "chopsticks"])
    a, b = extract_grasps(img, dets, ["irregular", "irregular"], params=p)
    assert (a.u, a.v) == (fish.u, fish.v) and (b.ok, b.reason) == (as_given.ok, as_given.reason)


def test_a_class_input_without_its_class_list_is_a_clear_error(tmp_path: Path) -> None:
    rows = [[0] * 6, [0] * 6]
    with pytest.raises(crop_net.CropModelError, match="n.onnx takes a class input but its metadata has no 'classes'"):
        br.BoxRefiner(_class_model(tmp_path / "n.onnx", None, [0] * 6, rows))
    with pytest.raises(crop_net.CropModelError, match="w.onnx has inputs .*expected maps and class \\[N, 3\\]"):
        br.BoxRefiner(_class_model(tmp_path / "w.onnx", ["a", "b", "c"], [0] * 6, rows))


def test_a_far_moved_irregular_box_is_refined_again_and_the_grasp_is_its_centroid(tmp_path: Path) -> None:
    img = np.full((240, 240, 3), 70, np.uint8)
    cv2.ellipse(img, (120, 120), (40, 25), 30, 0, 360, (215, 205, 190), -1)
    box = np.array([95.0, 100.0, 145.0, 140.0])  # too short on every side
    out = [-0.75, -0.75, 0.75, 0.75, 0.1, -0.2]  # grows the box: each side moves ~2.6 of the 32 cells
    model = _constant_model(tmp_path / "grow.onnx", out)
    reg1 = br.input_region(box, img.shape[:2])
    b1 = br.from_grid(out[:4], reg1)
    cell = np.array([reg1[2] - reg1[0], reg1[3] - reg1[1]] * 2) / br.GRID_CELLS
    assert 2 < (np.abs(b1 - box) / cell).max() < 3
    reg2 = br.input_region(b1, img.shape[:2])
    b2, c2, c1 = br.from_grid(out[:4], reg2), br.from_grid(out[4:], reg2) - 0.5, br.from_grid(out[4:], reg1) - 0.5
    p = GraspParams(irregular_box_refiner_model=str(model), irregular_refiner_point_below=1.01,  # whatever the fit
                    irregular_refiner_point_symmetries=1)
    two = extract_grasp(img, box, "irregular", params=p)
    assert two.ok and (two.u, two.v) == pytest.approx(tuple(c2))  # the second pass's centroid
    # averaged over the symmetries, a constant answer's centroid is the region's centre (its mirror
    # images cancel); the box, symmetric about the centre, is the same in each
    for n in (2, 4, 8):
        sym = extract_grasp(img, box, "irregular", params=p.replace(irregular_refiner_point_symmetries=n))
        assert (sym.u, sym.v) == pytest.approx(tuple(br.from_grid([0, 0], reg2) - 0.5))
    both = extract_grasp(img, box, "irregular", params=p.replace(irregular_refiner_symmetries=8, irregular_refiner_point_symmetries=8))
    assert (both.u, both.v) == pytest.approx((sym.u, sym.v))
    one = extract_grasp(img, box, "irregular", params=p.replace(irregular_second_pass_cells=3.0))
    assert one.ok and (one.u, one.v) == pytest.approx(tuple(c1))
    # with irregular_refiner_point_below 0 the grasp is the fit in the refined box, as if it had been given
    fit = extract_grasp(img, box, "irregular", params=p.replace(irregular_refiner_point_below=0.0))
    given = extract_grasp(img, b2, "irregular", params=GraspParams(irregular_box_refiner_model=""))
    assert fit.ok and (fit.u, fit.v, fit.yaw_deg) == pytest.approx((given.u, given.v, given.yaw_deg))
    assert two.yaw_deg == pytest.approx(given.yaw_deg)  # the yaw still comes from the fit
    noted = extract_grasp(img, box, "irregular", params=p.replace(note_method=True))
    assert noted.reason.startswith("box refiner's centroid")
    # a refined box that is refused (here: too far from the given one) leaves the fitted point
    far = _constant_model(tmp_path / "far.onnx", [-1, -1, 1, 1, 0.1, -0.2])
    kept = extract_grasp(img, box, "irregular", params=p.replace(irregular_box_refiner_model=str(far), box_refiner_min_iou=0.9))
    plain = extract_grasp(img, box, "irregular", params=GraspParams(irregular_box_refiner_model=""))
    assert (kept.u, kept.v) == (plain.u, plain.v)


def test_a_clean_outline_keeps_its_own_point_and_a_doubtful_one_takes_the_refiners() -> None:
    # drawn leaves unlike the synthetic dishes: the refiner's centroid is 3-5 px off their hull
    # centroid (its grid is 7 px a cell on a dish this large; this one 3.4 px, averaged over the
    # symmetries, with session 23's file), the fit in its box within 0.4 px
    sys.path.insert(0, str(Path(__file__).parent))
    import drawing as D

    rng = np.random.default_rng(502)
    img = D.background(200, 240, rng, "texture")
    pts = D.leaf_pts(120, 100, 130, 55, 65, seed=2)  # as in test_shapes.py
    D.dish(img, pts, rng, rim_frac=0.85)
    img = D.noise(img, rng)
    cen, _ = D.hull_centroid(pts)
    box = D.bbox(pts)
    fit = extract_grasp(img, box, "irregular", params=GraspParams(irregular_refiner_point_below=0.0), class_name="leaf-dish")
    net = extract_grasp(img, box, "irregular", params=GraspParams(irregular_refiner_point_below=1.01), class_name="leaf-dish")
    assert fit.ok and np.hypot(fit.u - cen[0], fit.v - cen[1]) < 1.0
    assert fit.quality >= 0.8 and np.hypot(net.u - cen[0], net.v - cen[1]) > 2.0
    g = extract_grasp(img, box, "irregular", class_name="leaf-dish")  # the default: 0.8
    assert (g.u, g.v) == (fit.u, fit.v)
    # a doubtful fit (below the level) takes the refiner's centroid
    low = extract_grasp(img, box, "irregular", params=GraspParams(irregular_refiner_point_below=fit.quality + 1e-6),
                        class_name="leaf-dish")
    assert (low.u, low.v) == (net.u, net.v)


def test_the_centroid_network_is_left_out_where_the_refiners_point_replaces_the_fit(monkeypatch) -> None:
    from edgegrasp.grasp import centroid_net, extract_grasp_geometry

    sys.path.insert(0, str(Path(__file__).parent))
    import drawing as D

    rng = np.random.default_rng(502)
    img = D.background(200, 240, rng, "texture")
    pts = D.leaf_pts(120, 100, 130, 55, 65, seed=2)
    D.dish(img, pts, rng, rim_frac=0.85)
    img = D.noise(img, rng)
    box = D.bbox(pts)
    runs = []
    real_run = centroid_net.CentroidNet.run
    monkeypatch.setattr(centroid_net.CentroidNet, "run", lambda self, *a, **k: runs.append(1) or real_run(self, *a, **k))
    wants_net = dict(irregular_centroid_below=np.inf, irregular_centroid_agree=0.0)  # the network's point always wins
    # the refiner's centroid replaces the fit's point: the network is not run, the dish's centre is that point
    g, geom = extract_grasp_geometry(img, box, "irregular", params=GraspParams(irregular_refiner_point_below=1.01, **wants_net),
                                     class_name="leaf-dish")
    assert g.ok and not runs
    assert geom.center_uv == pytest.approx((g.u, g.v), abs=1e-9)
    both = extract_grasp_geometry(img, box, "irregular", params=GraspParams(irregular_refiner_point_below=1.01),
                                  class_name="leaf-dish")[0]
    assert (both.u, both.v, both.yaw_deg) == (g.u, g.v, g.yaw_deg)
    # the fit keeps its point: the network runs and gives it
    kept, geom = extract_grasp_geometry(img, box, "irregular", params=GraspParams(irregular_refiner_point_below=0.0, **wants_net),
                                        class_name="leaf-dish")
    assert runs and kept.ok and geom.center_uv == pytest.approx((kept.u, kept.v), abs=1e-9)
    assert np.hypot(kept.u - g.u, kept.v - g.v) > 0.5
    # without a refiner the network runs as before
    runs.clear()
    extract_grasp(img, box, "irregular", params=GraspParams(irregular_box_refiner_model="", **wants_net))
    assert runs


@pytest.mark.parametrize("g", range(8))
def test_each_symmetry_turns_a_marked_point_back_to_where_it_was(g: int) -> None:
    S = br.INPUT_PX
    maps = np.zeros((3, S, S), np.float32)
    maps[0, 10, 40] = 1.0  # row 10, column 40
    i, j = np.unravel_index(np.argmax(br.transform_maps(maps, g)[0]), (S, S))
    grid = lambda r, c: [(c + 0.5) / S * 2 - 1, (r + 0.5) / S * 2 - 1]  # noqa: E731
    q = br.untransform_output(grid(i, j) * 3, g)
    np.testing.assert_allclose(q, grid(10, 40) * 3, atol=1e-12)
    assert (g == 0) == ((i, j) == (10, 40))


def _tracking_model(path: Path, offsets: list[float]) -> Path:
    """A model that answers the mean grid position of the maps' first channel as the centroid and the
    box that position plus `offsets` (x0, y0, x1, y1): it follows any turn of its input exactly."""
    S = br.INPUT_PX
    g = (np.arange(S) + 0.5) / S * 2 - 1
    gx, gy = np.tile(g, S), np.repeat(g, S)  # of the flattened S x S map, row-major
    w = np.zeros((3 * S * S, 6), np.float32)
    for k, col in ((0, gx), (1, gy), (2, gx), (3, gy), (4, gx), (5, gy)):
        w[:S * S, k] = col
    return _linear_model(path, w, list(offsets) + [0, 0])


def test_symmetric_answers_follow_the_input_and_average_out_a_lopsided_box(tmp_path: Path) -> None:
    S = br.INPUT_PX
    net = br.BoxRefiner(_tracking_model(tmp_path / "t.onnx", [-0.2, -0.1, 0.3, 0.4]))
    maps = np.zeros((3, S, S), np.float32)
    maps[0, 20, 44] = 1.0
    c = np.array([(44 + 0.5) / S * 2 - 1, (20 + 0.5) / S * 2 - 1])
    one = net.answers(maps, None, (0,))
    np.testing.assert_allclose(one[0], np.r_[c - [0.2, 0.1], c + [0.3, 0.4], c], atol=1e-6)
    for n in (2, 4, 8):
        a = net.answers(maps, None, br.SYMMETRIES[n])
        assert a.shape == (n, 6)
        np.testing.assert_allclose(a[:, 4:], np.tile(c, (n, 1)), atol=1e-6)  # every turn finds the point
        # the box's lopsided margins (0.2 / 0.3 on x, 0.1 / 0.4 on y) average to 0.25 on every side
        np.testing.assert_allclose(a.mean(0), np.r_[c - 0.25, c + 0.25, c], atol=1e-6)
    region = np.full((40, 40), 90, np.uint8)
    box, cen = net.refine(region, (0, 0, 40, 40), symmetries=8)  # one run of the batch of eight
    assert box.shape == (4,) and cen.shape == (2,)


def test_symmetry_counts_other_than_1_2_4_8_are_refused() -> None:
    with pytest.raises(ValueError, match="irregular_refiner_point_symmetries"):
        GraspParams(irregular_refiner_point_symmetries=3)
    with pytest.raises(ValueError, match="irregular_refiner_symmetries"):
        GraspParams.from_dict({"irregular_refiner_symmetries": 0})
    with pytest.raises(ValueError, match="1, 2, 4, 8"):
        br.symmetry_elements(16)


def test_the_point_takes_all_eight_symmetries_only_where_the_half_turn_disagrees(tmp_path: Path) -> None:
    """A model whose box answer is the given box (no second pass, always taken) and whose centroid is a
    random linear function of the maps: the point is the mean over the half turn where its two centroids
    agree within irregular_refiner_point_agree_px, else over all eight."""
    img = np.full((240, 240, 3), 60, np.uint8)
    cv2.ellipse(img, (110, 130), (42, 22), 25, 0, 360, (210, 190, 170), -1)
    box = np.array([70.0, 100.0, 150.0, 160.0])
    reg = br.input_region(box, img.shape[:2])
    maps = br.network_input(img[reg[1]:reg[3], reg[0]:reg[2]], reg)
    S = br.INPUT_PX
    box_grid = (box.reshape(2, 2) - [reg[0], reg[1]]) / ([reg[2] - reg[0], reg[3] - reg[1]]) * 2 - 1
    w = np.zeros((3 * S * S, 6), np.float32)
    w[:, 4:] = np.random.default_rng(7).normal(size=(3 * S * S, 2))
    w[:, 4:] *= 0.3 / np.abs(maps.reshape(-1) @ w[:, 4:]).max()  # centroid answers of about 0.3 of the grid
    bias = np.r_[box_grid.reshape(-1), 0.05, -0.04]
    path = _linear_model(tmp_path / "linear.onnx", w, bias)
    net = br.BoxRefiner(path)
    a = net.answers(maps, None, br.SYMMETRIES[8])
    np.testing.assert_allclose(a[0, :4], box_grid.reshape(-1), atol=1e-5)
    half, eight = (br.to_image(a[list(g)].mean(0), reg)[1] for g in (br.SYMMETRIES[2], br.SYMMETRIES[8]))
    apart = float(np.hypot(*(br.to_image(a[0], reg)[1] - br.to_image(a[3], reg)[1])))
    assert apart > 1.0 and np.hypot(*(half - eight)) > 1.0  # the rule's two answers are told apart
    p = GraspParams(irregular_box_refiner_model=str(path), irregular_refiner_point_below=1.01,
                    box_pixel_edges=True)
    for agree, want in ((0.0, eight), (apart - 0.01, eight), (apart + 0.01, half), (1e6, half)):
        g = extract_grasp(img, box, "irregular", params=p.replace(irregular_refiner_point_agree_px=agree))
        assert g.ok and (g.u, g.v) == pytest.approx(tuple(want), abs=1e-6), agree
    g = extract_grasp(img, box, "irregular", params=p.replace(irregular_refiner_point_symmetries=2))
    assert (g.u, g.v) == pytest.approx(tuple(half), abs=1e-6)
    g = extract_grasp(img, box, "irregular", params=p.replace(irregular_refiner_point_symmetries=1))
    assert (g.u, g.v) == pytest.approx(tuple(br.to_image(a[0], reg)[1]), abs=1e-6)


def test_to_image_is_from_grid_with_sorted_corners() -> None:
    rng = np.random.default_rng(4)
    for _ in range(50):
        q = rng.uniform(-1.2, 1.2, 6)
        reg = tuple(int(v) for v in (rng.integers(0, 50), rng.integers(0, 50), rng.integers(60, 200), rng.integers(60, 200)))
        out = br.from_grid(q, reg)
        x0, y0, x1, y1 = reg  # from_grid's arithmetic on floats is numpy's on arrays, to the bit
        assert np.array_equal(out, np.stack([(q[0::2] + 1.0) * 0.5 * (x1 - x0) + x0, (q[1::2] + 1.0) * 0.5 * (y1 - y0) + y0], -1).reshape(-1))
        box, c = br.to_image(q, reg)
        assert np.array_equal(box, [min(out[0], out[2]), min(out[1], out[3]), max(out[0], out[2]), max(out[1], out[3])])
        assert np.array_equal(c, out[4:6] - 0.5)


def test_one_pair_iou_equals_the_array_path() -> None:
    rng = np.random.default_rng(5)
    for _ in range(200):
        a = np.sort(rng.uniform(0, 100, (2, 2)), 0).T.reshape(-1)[[0, 2, 1, 3]]
        b = np.sort(rng.uniform(0, 100, (2, 2)), 0).T.reshape(-1)[[0, 2, 1, 3]]
        assert box_iou(a, b)[0, 0] == box_iou(np.stack([a, a]), b)[0, 0]
    assert box_iou(np.array([0.0, 0, 10, 10]), np.array([20.0, 20, 30, 30]))[0, 0] == 0.0
    assert box_iou(np.array([0.0, 0, 10, 10]), np.array([0.0, 0, 10, 10]))[0, 0] == 1.0


@pytest.mark.parametrize("shape", ["irregular", "square"])
def test_a_batch_answers_each_crop_as_it_would_alone(shape: str, dishes, squares) -> None:
    # the frame's first passes run as one batch (extract_grasps_geometry): onnxruntime must give a crop
    # the same numbers in a batch as alone, with each crop's own class and symmetry elements
    net = br.load("shipped", shape)
    names = IRREGULAR if shape == "irregular" else SQUARE
    crops = []
    for k, (img, tb, _, name) in enumerate((dishes if shape == "irregular" else squares)[:5]):
        reg = br.input_region(tb, img.shape[:2])
        maps = br.network_input(img[reg[1]:reg[3], reg[0]:reg[2]], reg)
        crops.append((maps, [name, None, names[(k + 1) % len(names)]][k % 3], (0,) if k % 2 else (0, 3, 5)))
    together = net.answers_many(crops)
    for (maps, name, elements), got in zip(crops, together):
        alone = net.answers(maps, name, elements)
        assert got.shape == (len(elements), 6) and np.array_equal(got, alone)


def test_a_frame_gets_the_grasps_of_its_detections_one_by_one(dishes, squares) -> None:
    # extract_grasps_geometry batches the refiners' first passes over the frame's boxes; the grasps
    # must be those of one extract_grasp_geometry per box, including boxes refused before the refiner
    # (cut off, too small) and a box that no refiner sees (a circle)
    from edgegrasp.grasp import extract as ex
    from edgegrasp.grasp import extract_grasp_geometry, extract_grasps_geometry
    from edgegrasp.results import Detections

    img = dishes[0][0]
    sq_img, sq_box = squares[0][0], squares[0][1]
    frame = img.copy()
    h = int(sq_box[3] - sq_box[1]) + 4
    w = int(sq_box[2] - sq_box[0]) + 4
    y0, x0 = int(sq_box[1]) - 2, int(sq_box[0]) - 2
    frame[300:300 + h, 8:8 + w] = sq_img[y0:y0 + h, x0:x0 + w]  # a square dish pasted into the frame
    xyxy = [dishes[0][1], np.array([10.0, 302.0, 6.0 + w, 298.0 + h]), np.array([0.0, 0.0, 60.0, 50.0]),
            np.array([200.0, 200.0, 203.0, 203.0]), np.array([150.0, 150.0, 260.0, 260.0])]
    kinds = ["irregular", "square", "square", "irregular", "circle"]
    names = ["leaf-dish", "square-bowl", "square-plate", "spoon", "round-plate"]
    dets = Detections(np.array(xyxy, np.float32), np.full(5, 0.9, np.float32), np.arange(5), names)
    runs = []
    orig = ex._refiner_first_passes
    ex._refiner_first_passes = lambda *a: runs.append(len(a[1])) or orig(*a)
    try:
        times: list[float] = []
        grasps, geoms = extract_grasps_geometry(frame, dets, kinds, times_ms=times)
    finally:
        ex._refiner_first_passes = orig
    assert runs == [5] and len(times) == 5 and all(t >= 0 for t in times)
    for i in range(5):
        g, geo = extract_grasp_geometry(frame, dets.xyxy[i], kinds[i], class_name=names[i])
        assert repr(grasps[i]) == repr(g) and repr(geoms[i]) == repr(geo)
    assert grasps[0].ok and grasps[1].ok
    assert grasps[2].reason == CUT_OFF_REASON and grasps[3].reason == "box too small"
    passes = orig(frame, dets.xyxy, [ex.ShapeType.parse(k) for k in kinds], names, GraspParams())
    assert sorted(passes) == [0, 1]  # the refused boxes and the circle get no pass
