"""Bad input never raises: it gives Grasp.failed(shape, reason). Boxes at the image border are refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import drawing as D  # noqa: E402

from edgegrasp.grasp import CUT_OFF_REASON, GraspParams, extract_grasp, extract_grasps  # noqa: E402
from edgegrasp.results import Detections, Grasp, ShapeType  # noqa: E402

SHAPES = [s.value for s in ShapeType]


def _img(seed: int = 0) -> np.ndarray:
    return D.background(120, 160, np.random.default_rng(seed))


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize(
    "box",
    [
        [np.nan, 10, 50, 50],
        [10, 10, np.inf, 50],
        [50, 50, 10, 10],  # reversed
        [30, 30, 30, 60],  # zero width
        [500, 500, 600, 600],  # outside
        [-100, -100, -50, -50],  # outside
        [40, 40, 42, 43],  # tiny
        [1, 2, 3],  # not four numbers
        [],
    ],
)
def test_bad_boxes_fail_with_a_reason(shape: str, box) -> None:
    g = extract_grasp(_img(), box, shape)
    assert isinstance(g, Grasp) and not g.ok and g.reason
    assert g.shape is ShapeType(shape)


@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize(
    "image",
    [
        np.zeros((0, 0, 3), np.uint8),
        np.zeros((120, 160, 3), np.uint8),  # constant
        np.full((120, 160), 255, np.uint8),
        np.random.default_rng(1).integers(0, 256, (120, 160, 3)).astype(np.uint8),  # pure noise
        np.random.default_rng(2).random((120, 160)).astype(np.float64) * np.nan,  # NaN float
        np.zeros((120, 160, 5), np.uint8),  # 5 channels
        np.zeros(10, np.uint8),  # 1-D
    ],
)
def test_garbage_images_do_not_raise(shape: str, image: np.ndarray) -> None:
    g = extract_grasp(image, [20, 20, 100, 90], shape)
    assert isinstance(g, Grasp)
    assert g.ok or g.reason


@pytest.mark.parametrize("shape", SHAPES)
def test_random_crops_never_raise(shape: str) -> None:
    rng = np.random.default_rng(3)
    img = _img(3)
    for _ in range(25):
        x1, y1 = rng.uniform(-20, 150), rng.uniform(-20, 110)
        box = [x1, y1, x1 + rng.uniform(-5, 90), y1 + rng.uniform(-5, 90)]
        g = extract_grasp(img, box, shape, depth=np.zeros((120, 160), np.uint16))
        assert isinstance(g, Grasp) and (g.ok or g.reason)
        if g.ok:
            assert np.isfinite(g.u) and np.isfinite(g.v) and -90 <= g.yaw_deg < 90


@pytest.mark.parametrize("side", ["left", "top", "right", "bottom"])
def test_dish_cut_off_by_the_border_is_refused(side: str) -> None:
    rng = np.random.default_rng(4)
    img = D.background(120, 160, rng)
    c = {"left": (20, 60), "top": (80, 20), "right": (140, 60), "bottom": (80, 100)}[side]
    pts = D.circle_pts(c[0], c[1], 30)
    D.dish(img, pts, rng)
    box = np.clip(D.bbox(pts), 0, [160, 120, 160, 120])
    g = extract_grasp(img, box, "circle")
    assert not g.ok and g.reason == CUT_OFF_REASON
    # ... unless the caller turns the rule off
    g2 = extract_grasp(img, box, "circle", params=GraspParams(reject_cut_off=False))
    assert g2.reason != CUT_OFF_REASON


@pytest.mark.parametrize("seed", [0, 3])
def test_square_whose_fit_runs_past_the_border_is_refused_behind_a_short_box(seed: int) -> None:
    # A turned square cut by the right border, its box ending 5 px short of it (as detector boxes
    # of cut dishes often do): the box test passes it, the fitted rectangle reaches past the image.
    rng = np.random.default_rng(seed)
    img = D.background(120, 160, rng)
    pts = D.regular_polygon_pts(135, 60, 34, 4, 20)
    D.dish(img, pts, rng)
    box = D.bbox(pts)
    assert box[2] > 160  # the dish is cut
    box[2] = 154.0
    g = extract_grasp(img, box, "square")
    assert not g.ok and g.reason == CUT_OFF_REASON
    # the test off (and the box refiner, whose box may reach the border and refuse it too)
    alone = GraspParams(square_cut_overshoot_px=0, square_box_refiner_model="")
    assert extract_grasp(img, box, "square", params=alone).ok
    # the same square whole, 5 px clear of the border, keeps its grasp
    img2 = D.background(120, 160, rng)
    pts2 = D.regular_polygon_pts(120, 60, 34, 4, 20)
    D.dish(img2, pts2, rng)
    assert D.bbox(pts2)[2] <= 155
    assert extract_grasp(img2, D.bbox(pts2), "square").ok


def test_box_near_but_clear_of_the_border_is_accepted() -> None:
    rng = np.random.default_rng(5)
    img = D.background(120, 160, rng)
    pts = D.circle_pts(36, 60, 30)  # 6 px clear of the left border
    D.dish(img, pts, rng)
    assert extract_grasp(img, D.bbox(pts), "circle").ok


def test_extract_grasps_follows_detections_and_shapes() -> None:
    rng = np.random.default_rng(6)
    img = D.background(200, 300, rng)
    circ = D.circle_pts(70, 90, 40)
    sq = D.regular_polygon_pts(200, 100, 50, 4, 45)
    D.dish(img, circ, rng)
    D.dish(img, sq, rng)
    dets = Detections(
        xyxy=[D.bbox(circ), D.bbox(sq), [0, 0, 40, 40], [250, 10, 299, 60]],
        confidence=[0.9, 0.8, 0.5, 0.4],
        class_id=[0, 1, 7, 1],
    )
    grasps = extract_grasps(img, dets, [ShapeType.CIRCLE, "square"])
    assert len(grasps) == 4
    assert grasps[0].ok and grasps[0].shape is ShapeType.CIRCLE
    assert grasps[1].ok and grasps[1].shape is ShapeType.SQUARE
    assert grasps[2].shape is ShapeType.IRREGULAR  # class id without a shape
    assert not grasps[2].ok and grasps[2].reason == CUT_OFF_REASON
    assert extract_grasps(img, Detections.empty(), ["circle"]) == []
    by_dict = extract_grasps(img, dets[:2], {0: "circle", 1: "square"})
    assert [g.shape for g in by_dict] == [ShapeType.CIRCLE, ShapeType.SQUARE]


def test_programming_errors_raise() -> None:
    """An unknown shape name, a camera that is not CameraIntrinsics: the caller's bug, not bad data."""
    with pytest.raises(ValueError):
        extract_grasp(_img(), [10, 10, 60, 60], "banana")
    img = np.zeros((60, 60, 3), np.uint8)
    with pytest.raises(TypeError, match="CameraIntrinsics.from_dict"):
        extract_grasp(img, (10, 10, 40, 40), "circle", camera={"fx": 100.0, "fy": 100.0, "cx": 30.0, "cy": 30.0})


def test_grasp_serialises() -> None:
    rng = np.random.default_rng(8)
    img = D.background(120, 160, rng)
    pts = D.circle_pts(80, 60, 30)
    D.dish(img, pts, rng)
    d = extract_grasp(img, D.bbox(pts), "circle").to_dict()
    assert d["ok"] and d["shape"] == "circle" and len(d["pixel"]) == 2


def test_grasp_package_stays_off_the_training_and_runtime_stack() -> None:
    code = (
        "import sys, edgegrasp.grasp\n"
        "bad = [m for m in sys.modules if m == 'torch' or m.startswith(('torch.', 'edgegrasp.model_zoo', "
        "'edgegrasp.export', 'edgegrasp.runtime', 'onnxruntime'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
