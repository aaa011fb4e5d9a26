"""scripts/train_grasp_centroid.py: its random dishes, and a tiny end-to-end run whose ONNX model the
grasp code loads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edgegrasp.grasp import GraspParams, extract_grasp
from edgegrasp.grasp import centroid_net as cn



def test_random_dish_box_and_centroid_match_the_drawn_pixels(load_script) -> None:
    t = load_script("train_grasp_centroid")
    rng = np.random.default_rng(4)
    base = np.full((160, 200, 3), 60, np.uint8)
    for _ in range(20):
        out = t.paste_random_dish(base, rng)
        if out is None:
            continue
        img, box, cen = out
        assert img is not base and base.max() == 60  # drawn on a copy
        changed = np.abs(img.astype(int) - 60).max(axis=2) > 30  # beyond the added noise (sigma <= 6)
        ys, xs = np.nonzero(changed)
        assert xs.min() >= box[0] - 2 and xs.max() + 1 <= box[2] + 2 and ys.min() >= box[1] - 2 and ys.max() + 1 <= box[3] + 2
        assert box[0] - 0.5 <= cen[0] <= box[2] - 0.5 and box[1] - 0.5 <= cen[1] <= box[3] - 0.5


def test_d4_point_inverse_undoes_each_symmetry(load_script) -> None:
    torch = pytest.importorskip("torch")
    t = load_script("train_grasp_centroid")
    y = torch.tensor([[0.3, -0.7], [0.1, 0.2]])
    x = torch.arange(2 * 3 * 4 * 4, dtype=torch.float32).reshape(2, 3, 4, 4)
    for g in range(8):
        assert torch.allclose(t.d4_point_inverse(t.d4_point(y, g), g), y)
        # a point marked in the maps moves as d4_point says: grid x = column, y = row, -1..1 edge to edge
        m = torch.zeros(1, 1, 4, 4)
        m[0, 0, 0, 3] = 1.0  # row 0, column 3: grid (0.75, -0.75)
        r, c = divmod(int(torch.argmax(t.d4(m, g))), 4)
        moved = t.d4_point(torch.tensor([[0.75, -0.75]]), g)[0]
        assert (c - 1.5) / 2 == pytest.approx(float(moved[0])) and (r - 1.5) / 2 == pytest.approx(float(moved[1]))
    assert x.shape == t.d4(x, 5).shape


def test_width_scales_the_conv_channels(load_script) -> None:
    torch = pytest.importorskip("torch")
    t = load_script("train_grasp_centroid")
    assert t.channels(1.0) == [16, 24, 32, 48] and t.channels(0.5) == [8, 12, 16, 24]
    net = t.build_net(0.5)
    convs = [m for m in net if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [8, 12, 16, 24]
    assert net(torch.zeros(2, 3, cn.INPUT_PX, cn.INPUT_PX)).shape == (2, 2)


def test_tiny_training_run_writes_a_model_the_grasp_code_uses(tmp_path: Path, load_script) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("edgegrasp.synth")
    t = load_script("train_grasp_centroid")
    out = tmp_path / "c.onnx"
    args = ["--scenes", "6", "--val-scenes", "3", "--epochs", "1", "--workers", "1", "--out", str(out)]
    assert t.main(args) == 0
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["train"]["samples"] > 6 and rec["val"]["truth_boxes"]["all"]["n"] > 0 and rec["symmetries"] == 2
    assert rec["channels"] == [16, 24, 32, 48]
    net = cn.CentroidNet(out)
    maps = np.random.default_rng(0).normal(size=(3, cn.INPUT_PX, cn.INPUT_PX)).astype(np.float32)
    np.testing.assert_allclose(net.grid_point(np.ascontiguousarray(maps[:, ::-1, ::-1])), -net.grid_point(maps), atol=1e-5)
    img = np.full((120, 140, 3), 70, np.uint8)
    img[40:80, 30:110] = (200, 180, 160)
    g = extract_grasp(img, (30, 40, 110, 80), "irregular", params=GraspParams(irregular_centroid_model=str(out)))
    assert g.ok
    with pytest.raises(SystemExit, match="overlap"):
        t.main(["--seed", "10", "--scenes", "5", "--val-seed", "12", "--out", str(out)])
