"""Files and formats of a small generated dataset; worker-count independence; the CLI."""

import hashlib
import json

import cv2
import numpy as np
import pytest
import yaml

from edgegrasp.synth import NAMES, SHAPES, generate_dataset, load_truth


def digest(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth1")
    summary = {}
    generate_dataset(root, 5, 2, seed=11, workers=1, summary=summary)
    return root, summary


def test_workers_do_not_change_a_byte(ds, tmp_path):
    root, _ = ds
    generate_dataset(tmp_path, 5, 2, seed=11, workers=2)
    assert digest(root) == digest(tmp_path)


def test_layout_yaml_and_camera(ds):
    root, summary = ds
    y = yaml.safe_load((root / "data.yaml").read_text())
    assert y["path"] == "." and y["train"] == "train/images" and y["val"] == "val/images"
    assert [y["names"][i] for i in range(20)] == list(NAMES)
    assert [y["shapes"][i] for i in range(20)] == [s.value for s in SHAPES]
    cam = json.loads((root / "camera.json").read_text())
    assert set(cam) >= {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"}
    assert cam["fx"] == cam["fy"] and cam["cx"] == 207.5 and cam["depth_scale"] == 0.001
    for split, n in (("train", 5), ("val", 2)):
        for sub, ext in (("images", "png"), ("labels", "txt"), ("depth", "png"), ("truth", "json")):
            assert sorted(p.name for p in (root / split / sub).iterdir()) == [f"{i:06d}.{ext}" for i in range(n)]
    assert summary["images"] == {"train": 5, "val": 2} and sum(summary["per_class"].values()) == summary["objects"]


def test_yolo_coco_truth_agree(ds):
    root, _ = ds
    holes = 0
    for split in ("train", "val"):
        coco = json.loads((root / split / "annotations.json").read_text())
        assert [c["name"] for c in coco["categories"]] == list(NAMES)
        by_img = {}
        for a in coco["annotations"]:
            by_img.setdefault(a["image_id"], []).append(a)
        assert len({a["id"] for a in coco["annotations"]}) == len(coco["annotations"])
        for im in coco["images"]:
            name = im["file_name"].rsplit(".", 1)[0]
            rows = [r.split() for r in (root / split / "labels" / f"{name}.txt").read_text().splitlines()]
            truth = load_truth(root / split / "truth" / f"{name}.json")
            anns = by_img.get(im["id"], [])
            assert len(rows) == len(anns) == len(truth["objects"]) >= 1
            for r, a, o in zip(rows, anns, truth["objects"]):
                assert len(r) == 5
                c, cx, cy, w, h = int(r[0]), *map(float, r[1:])
                assert 0 <= c < 20 and 0 < w <= 1 and 0 < h <= 1 and 0 <= cx <= 1 and 0 <= cy <= 1
                x, y, bw, bh = a["bbox"]
                W, H = im["width"], im["height"]
                assert a["category_id"] - 1 == c == o["class_id"] and NAMES[c] == o["name"]
                assert np.allclose([cx * W, cy * H, w * W, h * H], [x + bw / 2, y + bh / 2, bw, bh], atol=1e-3)
                assert np.allclose(o["bbox"], [x, y, x + bw, y + bh])
                for k in ("fully_visible", "occluded_fraction", "grasp_uv", "grasp_candidates_uv", "grasp_xyz",
                          "yaw_deg", "yaw_symmetry_deg", "center_uv", "outline", "shape"):
                    assert k in o
            img = cv2.imread(str(root / split / "images" / im["file_name"]), cv2.IMREAD_UNCHANGED)
            dep = cv2.imread(str(root / split / "depth" / im["file_name"]), cv2.IMREAD_UNCHANGED)
            assert img.dtype == np.uint8 and img.shape == (H, W, 3)
            assert dep.dtype == np.uint16 and dep.shape == (H, W)
            z = truth["table_z_m"] * 1000
            assert 0.9 * z < np.median(dep[dep > 0]) < 1.02 * z
            holes += int((dep == 0).sum())
    assert holes > 0


def test_cli_json_summary(tmp_path):
    from typer.testing import CliRunner

    from edgegrasp.cli import app

    r = CliRunner().invoke(app, ["synth", str(tmp_path / "d"), "--images", "2", "--val", "1", "--seed", "4",
                                 "--workers", "1", "--json"])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout[r.stdout.index("{"):])
    assert s["images"] == {"train": 2, "val": 1} and set(s["per_shape"]) == {x.value for x in SHAPES}
    assert 0 <= s["fully_visible_fraction"] <= 1 and s["seconds"] > 0
    assert (tmp_path / "d" / "data.yaml").exists()
    bad = CliRunner().invoke(app, ["synth", str(tmp_path / "e"), "--imgsz", "100"])
    assert bad.exit_code == 2
