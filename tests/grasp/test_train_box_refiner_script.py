"""scripts/train_box_refiner.py: its targets and their symmetries, and a tiny end-to-end run whose ONNX
model the grasp code loads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edgegrasp.grasp import box_refiner as br


def test_sample_target_maps_back_to_the_truth(load_script) -> None:
    t = load_script("train_box_refiner")
    img = np.random.default_rng(0).integers(0, 255, (200, 240, 3)).astype(np.uint8)
    box, truth, cen = np.array([50.0, 60.0, 130.0, 110.0]), np.array([45.0, 58.0, 140.0, 112.0]), np.array([90.0, 84.0])
    maps, y, scale = t._sample(img, box, truth, cen)
    reg = br.input_region(box, img.shape[:2])
    assert maps.shape == (3, br.INPUT_PX, br.INPUT_PX)
    np.testing.assert_allclose(br.from_grid(y, reg), [*truth, *(cen + 0.5)], atol=1e-4)
    np.testing.assert_allclose(scale, [(reg[2] - reg[0]) / 2, (reg[3] - reg[1]) / 2])
    assert t._sample(img, np.array([50.0, 60.0, 54.0, 110.0]), truth, cen) is None  # under 6 px wide


def test_centroid_target_is_the_grasp_of_irregular_dishes_and_the_centre_of_squares(load_script) -> None:
    from edgegrasp.synth import render_scene

    t = load_script("train_box_refiner")
    sc = render_scene(300001, objects=["towel-dish", "spoon"])
    sq, irr = (next(o for o in sc.objects if o.shape == s) for s in ("square", "irregular"))
    np.testing.assert_allclose(t.centroid_target(irr), np.asarray(irr.grasp_candidates_uv).reshape(-1, 2)[0])
    np.testing.assert_allclose(t.centroid_target(sq), sq.center_uv)
    edge_mid = np.asarray(sq.grasp_candidates_uv).reshape(-1, 2)
    assert len(edge_mid) >= 2 and np.allclose(edge_mid.mean(0), sq.center_uv, atol=0.5)  # the centre of its grasps


def test_target_symmetries_move_the_box_with_the_maps(load_script) -> None:
    torch = pytest.importorskip("torch")
    t = load_script("train_box_refiner")
    S = 16
    x = torch.zeros(1, 1, S, S)
    x[0, 0, 2:6, 3:12] = 1.0  # rows 2..5, columns 3..11: grid box x -0.625..0.5, y -0.75..-0.25
    y = torch.tensor([[3 / 8 - 1, 2 / 8 - 1, 12 / 8 - 1, 6 / 8 - 1, 0.1, -0.3]])
    for g in range(8):
        m = t.d4(x, g)[0, 0]
        rows, cols = torch.nonzero(m, as_tuple=True)
        want = torch.tensor([cols.min() / 8 - 1, rows.min() / 8 - 1, (cols.max() + 1) / 8 - 1, (rows.max() + 1) / 8 - 1])
        assert torch.allclose(t.d4_target(y, g)[0, :4], want)


def test_tiny_training_run_writes_a_model_the_grasp_code_loads(load_script, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    t = load_script("train_box_refiner")
    out = tmp_path / "refiner.onnx"
    assert t.main(["--scenes", "12", "--val-scenes", "6", "--epochs", "1", "--workers", "1", "--out", str(out)]) == 0
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["train"]["seeds"] == [300000, 300011] and rec["train"]["samples"] > 12
    assert rec["val"]["detector_boxes"]["all"]["n"] > 0 and set(rec["val"]["detector_boxes"]["all"]) >= {
        "detector_side_px", "refined_side_px", "centroid_px"}
    irregular = ["leaf-dish", "fish-dish", "chopsticks", "chopstick-rest", "spoon"]
    assert rec["classes"] == irregular and "detector_boxes_no_class" in rec["val"]
    net = br.BoxRefiner(out)
    assert net.classes == tuple(irregular)  # the class input and its names in the model's metadata
    img = np.random.default_rng(1).integers(0, 255, (120, 160, 3)).astype(np.uint8)
    box, cen = net.refine_box(img, np.array([40.0, 30.0, 100.0, 80.0]))
    assert box.shape == (4,) and cen.shape == (2,) and np.isfinite(box).all()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["refiner.json", "refiner.onnx"]  # no temporary files left


def test_no_class_run_and_the_sample_cache(load_script, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    t = load_script("train_box_refiner")
    out, cache = tmp_path / "plain.onnx", tmp_path / "cache"
    args = ["--scenes", "6", "--val-scenes", "4", "--epochs", "1", "--workers", "1", "--out", str(out), "--cache", str(cache)]
    assert t.main(args + ["--no-class"]) == 0
    assert br.BoxRefiner(out).classes == () and json.loads(out.with_suffix(".json").read_text())["classes"] is None
    files = sorted(p.name for p in cache.iterdir())
    assert len(files) == 2 and all(f.endswith(".npz") for f in files)
    kept = {f: (cache / f).stat().st_mtime_ns for f in files}
    assert t.main(args) == 0  # the same sets again: read from the cache, not collected again
    assert {f: (cache / f).stat().st_mtime_ns for f in sorted(p.name for p in cache.iterdir())} == kept
    with np.load(cache / files[0]) as z:
        assert z["x"].dtype == np.float16 and len(z["det_class"]) == len(z["x"]) > 0
