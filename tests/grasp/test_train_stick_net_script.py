"""scripts/train_stick_net.py: its scenes and samples, and a tiny end-to-end run whose ONNX model the
grasp code loads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edgegrasp.grasp import stick_net as sn
from edgegrasp.weights import WEIGHTS_DIR


def test_scenes_hold_chopsticks_and_vary_their_length_only_in_training(load_script) -> None:
    t = load_script("train_stick_net")
    lo, hi = 0.22, 0.25  # the catalogue's chopstick lengths (m)
    plain = [t.scene(s, 416, 0.0) for s in (600001, 600002, 600004)]
    assert all(any(o.name == "chopsticks" for o in sc.objects) for sc in plain)
    varied = t.scene(600001, 416, 1.0)
    assert any(o.name == "chopsticks" for o in varied.objects)
    assert t.scene(600003, 416, 1.0).objects == t.scene(600003, 416, 0.0).objects  # every third: the generator's own
    from edgegrasp.synth.render import BY_NAME

    assert BY_NAME["chopsticks"].size_m == (lo, hi)


def test_samples_target_the_hull_centroid_in_strip_coordinates(load_script) -> None:
    t = load_script("train_stick_net")
    rows = []
    for seed in range(700000, 700012):
        rows += t.scene_samples((seed, str(WEIGHTS_DIR / "yolo-gs-relu-synth_int8.onnx"), 416, False, 0.0))
    assert rows, "no chopstick pair found in 12 validation scenes"
    for maps, y, st, ss, y0, kind in rows:
        assert maps.shape == (3, *sn.STRIP_HW) and maps.dtype == np.float32 and kind == 0
        assert np.all(np.abs(y) < 1.0) and st > 0 and ss > 0  # the centroid lies inside its strip
        assert abs(y0[1]) < 1e-6  # the strip runs through the point it is given


def test_tiny_training_run_writes_a_model_the_grasp_code_loads(load_script, tmp_path: Path) -> None:
    pytest.importorskip("torch")
    t = load_script("train_stick_net")
    out = tmp_path / "stick.onnx"
    assert t.main(["--scenes", "12", "--val-scenes", "8", "--epochs", "1", "--workers", "1", "--out", str(out)]) == 0
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["train"]["seeds"] == [600000, 600011] and rec["train"]["samples"] > 12 and rec["train"]["vary_length"] == 0.5
    assert rec["val"]["pairs"] > 0 and set(rec["val"]["network_px"]) == {"med", "p95", "over_6px"}
    assert rec["strip_hw"] == list(sn.STRIP_HW)
    net = sn.StickNet(out)
    img = np.random.default_rng(1).integers(0, 255, (120, 160, 3)).astype(np.uint8)
    pt = net.point(img, np.array([80.0, 60.0]), 30.0, np.array([30.0, 20.0, 130.0, 100.0]))
    assert pt.shape == (2,) and np.isfinite(pt).all()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stick.json", "stick.onnx"]  # no temporary files left
    with pytest.raises(SystemExit, match="overlap"):
        t.main(["--seed", "700000", "--scenes", "10", "--val-seed", "700005", "--out", str(out)])
