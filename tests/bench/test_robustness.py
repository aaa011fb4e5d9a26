"""Robustness sweep transforms: rotated truth equals the truth of the rotated scene rendered directly."""

from __future__ import annotations

import numpy as np
import pytest

from edgegrasp.bench.robustness import (
    Condition,
    adjust_lighting,
    from_scene,
    grasp_outcomes,
    match_detections,
    rotate_scene,
    rotation_points,
    run_robustness,
)
from edgegrasp.results import Detections

OBJECTS = [
    {"name": "round-plate", "uv": (60, 50), "yaw_deg": 0, "size_m": 0.12},
    {"name": "square-plate", "uv": (130, 120), "yaw_deg": 20, "size_m": 0.12},
    {"name": "oval-plate", "uv": (60, 140), "yaw_deg": -30, "size_m": 0.14},
]
RENDER = dict(imgsz=192, clean=True, camera_height=0.7, table="plain")


def _render(objects):
    from edgegrasp.synth import render_scene

    return from_scene(render_scene(1, objects=objects, **RENDER))


@pytest.fixture(scope="module")
def scene():
    return _render(OBJECTS)


@pytest.mark.parametrize("angle", [90, 270, 30])
def test_rotated_truth_matches_a_scene_rendered_rotated(scene, angle):
    # a counter-clockwise turn of the image = dishes moved about the centre and their yaw reduced by the angle
    f, _ = rotation_points(angle, (192, 192))
    turned = [dict(o, uv=tuple(f(np.array(o["uv"], float))[0]), yaw_deg=o["yaw_deg"] - angle) for o in OBJECTS]
    direct = _render(turned)
    rot = rotate_scene(scene, angle)
    assert [o.name for o in rot.objects] == [o.name for o in direct.objects]
    for a, b in zip(rot.objects, direct.objects):
        np.testing.assert_allclose(a.bbox, b.bbox, atol=1.0)  # visible boxes, up to anti-aliasing
        # every candidate has a partner within 0.05 px (circles: the rim point straight above the new centre)
        d = np.hypot(a.candidates[:, None, 0] - b.candidates[None, :, 0], a.candidates[:, None, 1] - b.candidates[None, :, 1])
        assert d.shape[0] == d.shape[1] and d.min(1).max() < 0.05, (a.name, a.candidates, b.candidates)
        assert a.fully_visible == b.fully_visible


def test_quarter_turns_are_exact_and_compose(scene):
    r = rotate_scene(scene, 90)
    assert np.array_equal(r.rgb, np.rot90(scene.rgb))
    w = scene.rgb.shape[1]
    for o, q in zip(scene.objects, r.objects):  # pixel-edge boxes: x' = y, y' = W - x
        x1, y1, x2, y2 = o.bbox
        np.testing.assert_array_equal(q.bbox, [y1, w - x2, y2, w - x1])
    back = rotate_scene(rotate_scene(rotate_scene(r, 90), 90), 90)
    assert np.array_equal(back.rgb, scene.rgb)
    for o, q in zip(scene.objects, back.objects):
        np.testing.assert_allclose(q.bbox, o.bbox)
        np.testing.assert_allclose(q.candidates, o.candidates, atol=1e-9)


def test_corners_cut_by_an_arbitrary_rotation_leave_the_truth():
    from edgegrasp.synth import render_scene

    ts = from_scene(render_scene(1, objects=[{"name": "round-plate", "uv": (14, 14), "size_m": 0.05}], **RENDER))
    r = rotate_scene(ts, 45)  # the top-left corner leaves the canvas
    assert len(r.objects) == 0 or not r.objects[0].fully_visible
    assert r.rgb.shape == ts.rgb.shape


def test_lighting_gain_and_gamma():
    img = np.full((4, 4, 3), 100, np.uint8)
    assert (adjust_lighting(img, gain=0.5) == 50).all()
    assert (adjust_lighting(img, gain=3.0) == 255).all()
    assert (adjust_lighting(img, gamma=2.0) == round(255 * (100 / 255) ** 2)).all()


def test_matching_and_grasp_success_with_truth_boxes(scene, names):
    gt, cls = scene.gt()
    dets = Detections(gt.astype(np.float32), np.linspace(0.9, 0.8, len(gt)).astype(np.float32), cls, names)
    assert match_detections(dets.xyxy, dets.confidence, gt) == {i: i for i in range(len(gt))}
    from edgegrasp.synth import SHAPES

    out = grasp_outcomes(scene, dets, list(SHAPES))
    assert out["graspable"] == 3 and out["matched"] == 3
    assert out["success"] >= 2  # exact boxes on a clean scene: the grasp extractor finds the truth
    none = grasp_outcomes(scene, Detections.empty(names), list(SHAPES))
    assert none["success"] == 0 and none["matched"] == 0


def test_run_robustness_reports_each_condition(make_toy):
    from edgegrasp.runtime import Detector

    det = Detector(make_toy(name="rob-fp32.onnx"))
    conds = [Condition("baseline", "baseline"), Condition("dim", "lighting", gain=0.5),
             Condition("2 dishes", "clutter", n_objects=2), Condition("rotate 90", "rotation", angle=90)]
    res = run_robustness({"toy": det}, 1, imgsz=96, conditions=conds)
    assert [c["name"] for c in res["conditions"]] == ["baseline", "dim", "2 dishes", "rotate 90"]
    for c in conds:
        m = res["results"]["toy"][c.name]
        assert set(m) >= {"map50", "map50_95", "grasp_success", "graspable", "matched", "success"}
        assert m["map50"] is None or 0.0 <= m["map50"] <= 1.0
    assert res["settings"]["grasp_tol_px"] == 6.0
