import json

import cv2
import numpy as np
import pytest

from edgegrasp.runtime import Detector, GraspPipeline, letterbox_transform
from edgegrasp.runtime.draw import annotate


@pytest.fixture
def scene():
    img = np.full((160, 200, 3), 30, np.uint8)
    cv2.circle(img, (100, 80), 30, (220, 220, 220), -1, cv2.LINE_AA)
    depth = np.full((160, 200), 500, np.uint16)
    return img, depth


@pytest.fixture
def circle_model(make_model, rows_to_preds):
    t = letterbox_transform((160, 200), (64, 64))
    box = t.to_input([[64, 44, 136, 116]])[0]
    cx, cy, w, h = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2, box[2] - box[0], box[3] - box[1]
    # plate = circle; a second, cut-off "bowl" at the image edge has no grasp
    return make_model(rows_to_preds([(cx, cy, w, h, 0.95, 0, 1.0), (3, 32, 6, 10, 0.6, 1, 1.0)], anchors=4))


def test_pipeline_grasp_depth_xyz_and_json(circle_model, scene, tmp_path):
    img, depth = scene
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps({"fx": 200, "fy": 200, "cx": 100, "cy": 80, "width": 200, "height": 160, "depth_scale": 0.001}))
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    pipe = GraspPipeline(Detector(circle_model, threads=1), camera=cam, cam_to_robot=T)
    res = pipe.run(img, depth, name="scene.png")
    assert len(res.detections) == 2 and res.detections.class_name(0) == "plate"
    g = res.grasps[0]
    assert g.ok and abs(g.u - 100) < 2 and abs(g.v - 50) < 2
    assert g.depth_m == pytest.approx(0.5, abs=1e-3)
    assert g.camera_xyz[1] == pytest.approx(-0.075, abs=0.006) and g.camera_xyz[2] == pytest.approx(0.5, abs=1e-3)
    assert g.robot_xyz[2] == pytest.approx(3.5, abs=1e-3)
    assert not res.grasps[1].ok
    assert res.pick_order == [0] and res.pick_rank(0) == 1 and res.pick_rank(1) is None
    assert set(res.timings) == {"preprocess_ms", "inference_ms", "nms_ms", "grasp_ms", "total_ms"}
    # one extraction time per detection, inside the grasp stage (which also holds the pick plan)
    assert len(res.grasp_ms_each) == 2 and all(t > 0 for t in res.grasp_ms_each)
    assert sum(res.grasp_ms_each) <= res.timings["grasp_ms"]
    out = res.to_json()
    json.dumps(out)
    assert out["source"] == "scene.png" and out["image_size"] == [200, 160] and out["pick_order"] == [0]
    assert out["objects"][0]["grasp"]["ok"] and out["objects"][0]["pick"] == 1
    assert out["picks"]["order"] == [0]
    ann = annotate(img, res.detections, res.grasps, res.pick_order)
    assert ann.shape == img.shape and not np.array_equal(ann, img)


def test_pipeline_without_depth_or_grasps(circle_model, scene):
    img, depth = scene
    pipe = GraspPipeline(circle_model)
    res = pipe.run(img)
    assert res.grasps[0].ok and res.grasps[0].depth_m is None and res.grasps[0].camera_xyz is None
    res = GraspPipeline(circle_model, grasps=False).run(img)
    assert res.grasps is None and "grasp" not in res.to_json()["objects"][0] and res.grasp_ms_each == []
    with pytest.raises(ValueError, match="depth"):
        pipe.run(img, depth[:100])
    with pytest.raises(ValueError, match="depth"):
        pipe.run(img, depth.astype(np.uint8))
    batch = pipe.run_batch([img, img[:, ::-1]], [depth, None], names=["a", "b"])
    assert [r.name for r in batch] == ["a", "b"] and batch[0].grasps[0].depth_m == pytest.approx(0.5, abs=1e-3)


def test_bad_camera_file(circle_model, tmp_path):
    with pytest.raises(FileNotFoundError, match="camera"):
        GraspPipeline(circle_model, camera=tmp_path / "nope.json")
    bad = tmp_path / "cam.json"
    bad.write_text('{"fx": 1}')
    with pytest.raises(ValueError, match="cam.json"):
        GraspPipeline(circle_model, camera=bad)


def test_warmup_runs_the_detector_and_grasp_extraction(circle_model, monkeypatch):
    import edgegrasp.grasp as G

    calls = []
    monkeypatch.setattr(G, "warm_up", lambda params=None: calls.append(params) or 0.0)
    params = G.GraspParams(work_px=80)
    GraspPipeline(Detector(circle_model), grasp_params=params).warmup()
    assert calls == [params]
    GraspPipeline(Detector(circle_model), grasps=False).warmup()  # detection only: no grasp warm-up
    assert calls == [params]


def test_pipeline_sets_opencv_threads_for_the_process(circle_model):
    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(2)
        GraspPipeline(circle_model)  # the default: one OpenCV thread (small crops)
        assert cv2.getNumThreads() == 1
        cv2.setNumThreads(2)
        GraspPipeline(circle_model, opencv_threads=None)  # left as it is
        assert cv2.getNumThreads() == 2
        GraspPipeline(circle_model, opencv_threads=3)
        assert cv2.getNumThreads() == 3
        for bad in (-1, 1.5, True, "2"):
            with pytest.raises(ValueError, match="opencv_threads"):
                GraspPipeline(circle_model, opencv_threads=bad)
    finally:
        cv2.setNumThreads(before)
