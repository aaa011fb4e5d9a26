"""`edgegrasp demo`: images + results.json, a table row per detection, the JSON schema, the shipped-model paths."""

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from edgegrasp.cli import app

WIDE = {"COLUMNS": "250"}  # one table row per line
SIZE = 416


def run(*args):
    return CliRunner().invoke(app, ["demo", *map(str, args)], env=WIDE)


@pytest.fixture
def truth_model(make_toy_model):
    """A 20-class toy model whose constant output is the truth boxes of demo scene 0 (seed 0)."""
    from edgegrasp.runtime.demo import DEMO_CAMERA_HEIGHT_M
    from edgegrasp.synth import NAMES, SHAPES, render_scene

    sc = render_scene(0, imgsz=SIZE, camera_height=DEMO_CAMERA_HEIGHT_M)
    rows = [((o.bbox[0] + o.bbox[2]) / 2, (o.bbox[1] + o.bbox[3]) / 2, o.bbox[2] - o.bbox[0], o.bbox[3] - o.bbox[1],
             0.95 - 0.01 * k, o.class_id, 1.0) for k, o in enumerate(sc.objects)]
    return make_toy_model(rows=rows, names=NAMES, shapes=[s.value for s in SHAPES], imgsz=(SIZE, SIZE), anchors=16)


def table_rows(stdout: str) -> list[list[str]]:
    return [[c.strip() for c in line.split("│")[1:-1]] for line in stdout.splitlines() if line.startswith("│")]


def test_demo_table_images_results(truth_model, tmp_path):
    out = tmp_path / "demo"
    r = run("--model", truth_model, "--scenes", "1", "--out", out, "--threads", "1")
    assert r.exit_code == 0, r.output
    res = json.loads((out / "results.json").read_text())
    scene = res["scenes"][0]
    n = len(scene["objects"])
    assert n >= 1
    rows = table_rows(r.stdout)
    assert len(rows) == n  # one row per detection
    assert sorted(int(row[0]) for row in rows) == list(range(n))
    picks = [row[1] for row in rows if row[1] != "-"]
    assert picks == [str(k + 1) for k in range(len(scene["pick_order"]))]  # pick order first
    assert "1 scene(s)" in r.stdout and "FPS" in r.stdout and "grasp points" in r.stdout
    img = cv2.imread(str(out / "scene_000.png"))
    assert img is not None and img.shape == (SIZE, SIZE, 3)
    assert sorted(p.name for p in out.iterdir()) == ["results.json", "scene_000.png"]
    comp = scene["comparison"]
    assert comp["matched"] == n and comp["false_positives"] == [] and comp["wrong_class"] == []


def test_demo_json_schema(truth_model, tmp_path):
    out = tmp_path / "demo"
    r = run("--model", truth_model, "--scenes", "2", "--seed", "0", "--out", out, "--json", "--threads", "1")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d == json.loads((out / "results.json").read_text())
    assert {"model", "seed", "scene_size", "thresholds", "cam_to_robot", "cam_to_robot_note", "scenes", "summary"} <= set(d)
    assert d["scene_size"] == [SIZE, SIZE] and len(d["scenes"]) == 2 and [s["scene"]["seed"] for s in d["scenes"]] == [0, 1]
    T = np.array(d["cam_to_robot"])
    assert np.allclose(T, [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.6], [0, 0, 0, 1]])

    # the per-scene JSON is predict --json's frame JSON plus scene, truth and comparison
    p = CliRunner().invoke(app, ["predict", str(truth_model), str(out / "scene_000.png"), "--json"])
    assert p.exit_code == 0, p.output
    predict_keys = set(json.loads(p.stdout.splitlines()[0]))
    s0 = d["scenes"][0]
    assert predict_keys <= set(s0) and {"scene", "truth", "comparison", "saved"} <= set(s0)
    assert set(s0["objects"][0]) == set(json.loads(p.stdout.splitlines()[0])["objects"][0])
    for obj in s0["objects"]:
        g = obj["grasp"]
        if g["ok"] and g["camera_xyz"] is not None:
            X, Y, Z = g["camera_xyz"]
            assert g["robot_xyz"] == pytest.approx([X, -Y, 0.6 - Z], abs=2e-4)
            assert 0.0 <= g["robot_xyz"][2] < 0.2  # a height above the table
    t0 = s0["truth"][0]
    assert {"class_name", "box", "grasp_uv", "grasp_candidates_uv", "grasp_xyz", "grasp_robot_xyz", "fully_visible"} <= set(t0)

    s = d["summary"]
    for key in ("detections", "truth_objects", "matched", "missed", "false_positives", "precision", "recall",
                "grasp", "mean_ms", "fps", "picks"):
        assert key in s
    assert {"preprocess", "inference", "nms", "grasp", "total"} <= set(s["mean_ms"]) and s["fps"] > 0
    # scene 0: the detections are its truth boxes, so every one matches and grasp points lie near the truth
    c0 = s0["comparison"]
    assert c0["matched"] == len(s0["objects"]) and c0["n_truth"] == len(s0["truth"])
    errs = [m["grasp_error_px"] for m in c0["matches"] if m.get("grasp_error_px") is not None]
    if errs:
        assert np.median(errs) < 8.0
    assert s["grasp"]["evaluated"] == sum(m["evaluated"] for sc in d["scenes"] for m in sc["comparison"]["matches"])


def test_demo_real_network(synth_onnx, tmp_path):
    """The untrained yolo-gs, exported: the robot path runs end to end (it finds nothing yet)."""
    out = tmp_path / "demo"
    r = run("--model", synth_onnx, "--scenes", "1", "--out", out, "--json", "--threads", "1")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["scene_size"] == [128, 128] and d["model"]["num_classes"] == 20
    assert d["summary"]["truth_objects"] >= 1 and (out / "scene_000.png").is_file()


def test_demo_bad_model(tmp_path, toy_onnx):
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"\x08\x07garbage")
    r = run("--model", broken, "--out", tmp_path / "o")
    assert r.exit_code == 2 and "broken.onnx" in r.output
    r = run("--model", tmp_path / "absent.onnx")
    assert r.exit_code == 2 and "absent.onnx" in r.output
    r = run("--precision", "int4")
    assert r.exit_code == 2 and "--precision" in r.output
    # a model with other classes still runs; matching falls back to boxes only, with a warning
    r = CliRunner().invoke(app, ["demo", "--model", str(toy_onnx), "--scenes", "1", "--imgsz", "64", "--out",
                                 str(tmp_path / "o2"), "--json"])
    assert r.exit_code == 0, r.output
    assert "boxes only" in json.loads(r.stdout)["summary"]["match_rule"]


def test_demo_missing_shipped_model(tmp_path, monkeypatch):
    import edgegrasp.weights as weights

    monkeypatch.setattr(weights, "WEIGHTS_DIR", tmp_path)
    r = run("--out", tmp_path / "o")
    assert r.exit_code == 2
    assert str(tmp_path / f"{weights.DEFAULT_MODEL}_int8.onnx") in r.output
    assert f"edgegrasp train runs/synth/data.yaml --model {weights.DEFAULT_VARIANT}" in r.output
    r = run("--precision", "fp16", "--out", tmp_path / "o")
    assert r.exit_code == 2 and f"{weights.DEFAULT_MODEL}_fp16.onnx" in r.output


def test_demo_default_shipped_model(tmp_path):
    from edgegrasp.weights import DEFAULT_MODEL, WEIGHTS_DIR

    shipped = WEIGHTS_DIR / f"{DEFAULT_MODEL}_int8.onnx"
    assert shipped.is_file(), f"the embedded default {shipped} is part of the product and must be committed"
    r = run("--scenes", "1", "--out", tmp_path / "demo", "--json", "--threads", "1")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["model"]["file"] == shipped.name and d["summary"]["scenes"] == 1
    assert (tmp_path / "demo" / "results.json").is_file()


def test_demo_tta_reaches_the_detector(tmp_path):
    """--tta: the report's thresholds say so, and the scene still runs end to end on the shipped model."""
    r = run("--scenes", "1", "--out", tmp_path / "demo", "--json", "--threads", "1", "--tta")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["thresholds"]["tta"] is True and d["summary"]["scenes"] == 1 and d["summary"]["detections"] > 0
    plain = json.loads(run("--scenes", "1", "--out", tmp_path / "plain", "--json", "--threads", "1").stdout)
    assert plain["thresholds"]["tta"] is False
