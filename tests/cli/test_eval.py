"""`edgegrasp eval`: known metrics from a toy ONNX model, JSON, COCO results, the checkpoint path, errors."""

import json
import sys

import pytest
from typer.testing import CliRunner

from edgegrasp.cli import app

WIDE = {"COLUMNS": "200"}
TWO_CLASS_ROWS = [(32, 32, 20, 10, 0.9, 0, 1.0)]


def run(*args, **kw):
    return CliRunner().invoke(app, ["eval", *map(str, args)], env=WIDE, **kw)


def test_eval_onnx_table_known_map(toy_onnx, toy_data):
    r = run(toy_onnx, "--data", toy_data, "--threads", "1")
    assert r.exit_code == 0, r.output
    out = r.stdout
    assert "mAP@0.5:0.95 66.67" in out and "mAP@0.5 66.67" in out and "mAP@0.75 66.67" in out
    rows = {line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:-1]]
            for line in out.splitlines() if line.startswith("│")}
    # n_gt, AP50-95, AP50, precision, recall, F1
    assert rows["plate"] == ["2", "100.00", "100.00", "100.00", "100.00", "100.00"]
    assert rows["bowl"] == ["2", "100.00", "100.00", "100.00", "100.00", "100.00"]
    assert rows["cup"] == ["1", "0.00", "0.00", "0.00", "0.00", "0.00"]
    assert rows["all"][:3] == ["5", "66.67", "66.67"]


def test_eval_json_keys_and_function(toy_onnx, toy_data):
    r = run(toy_onnx, "--data", toy_data, "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    for key in ("map50_95", "map50", "map75", "per_class", "precision", "recall", "f1", "model", "data", "nms"):
        assert key in d
    assert d["map50_95"] == pytest.approx(2 / 3) and d["map50"] == pytest.approx(2 / 3) and d["map75"] == pytest.approx(2 / 3)
    assert d["per_class"]["plate"]["ap50_95"] == pytest.approx(1.0) and d["per_class"]["cup"]["ap50"] == 0.0
    assert d["per_class"]["bowl"]["f1"] == pytest.approx(1.0) and d["per_class"]["cup"]["recall"] == 0.0
    assert d["model"]["type"] == "onnx" and d["model"]["names"] == ["plate", "bowl", "cup"]
    assert d["data"]["split"] == "val" and d["data"]["images"] == 2 and d["n_images"] == 2
    assert d["nms"] == {"conf": 0.001, "iou": 0.6, "vote_iou": 0.65, "multi_label": True, "preset": "map"}
    assert (d["conf"], d["iou"]) == (0.5, 0.5)  # the P/R/F1 operating point

    from edgegrasp.runtime.evaluate import evaluate_onnx

    res, preds = evaluate_onnx(toy_onnx, toy_data, threads=1)
    assert res.map50_95 == pytest.approx(2 / 3) and len(preds) == 2 and len(preds[0][0]) == 2

    r = run(toy_onnx, "--data", toy_data, "--json", "--paper")
    d = json.loads(r.stdout)
    assert r.exit_code == 0 and d["nms"]["conf"] == 0.5 and d["nms"]["iou"] == 0.3
    assert d["map50"] == pytest.approx(2 / 3)  # both toy boxes score above 0.5

    r = run(toy_onnx, "--data", toy_data, "--json", "--vote-iou", "0")
    assert r.exit_code == 0 and json.loads(r.stdout)["nms"]["vote_iou"] == 0.0


def test_eval_save_json_coco_results(toy_onnx, toy_data, tmp_path):
    dest = tmp_path / "out" / "dets.json"
    r = run(toy_onnx, "--data", toy_data, "--save-json", dest, "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(dest.read_text())
    assert sorted(p.name for p in dest.parent.iterdir()) == ["dets.json"]  # atomic: no temp file left
    assert len(res) == 4 and {x["image_id"] for x in res} == {1, 2}
    plate = [x for x in res if x["category_id"] == 1]
    bowl = [x for x in res if x["category_id"] == 2]
    assert len(plate) == 2 and plate[0]["bbox"] == [22.0, 27.0, 20.0, 10.0] and plate[0]["score"] == pytest.approx(0.9)
    assert bowl[0]["bbox"] == [12.0, 16.0, 8.0, 8.0] and bowl[0]["score"] == pytest.approx(0.72)
    assert json.loads(r.stdout)["saved"] == str(dest)


def test_eval_checkpoint(tiny_checkpoint, toy_data):
    r = run(tiny_checkpoint, "--data", toy_data, "--json", "--threads", "1")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["model"]["type"] == "checkpoint" and d["model"]["imgsz"] == [64, 64]
    assert 0.0 <= d["map50_95"] <= 1.0 and set(d["per_class"]) == {"plate", "bowl", "cup"}


def test_eval_checkpoint_without_torch(tmp_path, toy_data, monkeypatch):
    fake = tmp_path / "model.pt"
    fake.write_bytes(b"not used")
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    r = run(fake, "--data", toy_data)
    assert r.exit_code == 2 and "needs torch" in r.output and "model.pt" in r.output


def test_eval_name_mismatch(make_toy_model, toy_data):
    other = make_toy_model(names=["plate", "bowl", "mug"])
    r = run(other, "--data", toy_data)
    assert r.exit_code == 2
    assert "['plate', 'bowl', 'mug']" in r.output and "['plate', 'bowl', 'cup']" in r.output
    assert "--allow-name-mismatch" in r.output
    r = run(other, "--data", toy_data, "--allow-name-mismatch", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["map50"] == pytest.approx(2 / 3)  # paired by class id
    fewer = make_toy_model(rows=TWO_CLASS_ROWS, names=["plate", "bowl"])
    r = run(fewer, "--data", toy_data, "--allow-name-mismatch")
    assert r.exit_code == 2 and "2 classes" in r.output and "3" in r.output


def test_eval_bad_inputs(toy_onnx, toy_data, tmp_path):
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(toy_onnx.read_bytes()[:60])
    r = run(broken, "--data", toy_data)
    assert r.exit_code == 2 and "broken.onnx" in r.output
    r = run(toy_onnx, "--data", tmp_path / "nowhere" / "data.yaml")
    assert r.exit_code == 2 and "nowhere" in r.output
    r = run(toy_onnx, "--data", toy_data, "--split", "test")
    assert r.exit_code == 2 and "'test'" in r.output and "data.yaml" in r.output
    r = run(tmp_path / "missing.onnx", "--data", toy_data)
    assert r.exit_code == 2 and "missing.onnx" in r.output
    (tmp_path / "model.tflite").write_bytes(b"x")
    r = run(tmp_path / "model.tflite", "--data", toy_data)
    assert r.exit_code == 2 and ".onnx" in r.output
    r = run(toy_onnx, "--data", toy_data, "--imgsz", "128")
    assert r.exit_code == 2 and "64x64" in r.output
    corrupt_pt = tmp_path / "corrupt.pt"
    corrupt_pt.write_bytes(b"\x80\x02garbage")
    pytest.importorskip("torch")
    r = run(corrupt_pt, "--data", toy_data)
    assert r.exit_code == 2 and "corrupt.pt" in r.output


def test_eval_simulate_qdq_runs_the_graph_as_written(toy_onnx, toy_data, tiny_checkpoint):
    r = run(toy_onnx, "--data", toy_data, "--json", "--simulate-qdq")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["model"]["simulate_qdq"] is True and d["map50_95"] == pytest.approx(2 / 3)  # a float graph: same answer
    assert json.loads(run(toy_onnx, "--data", toy_data, "--json").stdout)["model"]["simulate_qdq"] is False
    r = run(tiny_checkpoint, "--data", toy_data, "--simulate-qdq")
    assert r.exit_code != 0 and "--simulate-qdq applies to exported .onnx models" in r.output


def test_eval_tta_runs_the_detectors_mirrored_pass(toy_onnx, toy_data, tiny_checkpoint):
    """The toy model's boxes do not move with the image, so its mirrored pass puts the bowl at its mirror
    image: the plate (centred) is found by both passes and keeps score 0.9, the bowl by one pass each at
    half its score (0.36), under the 0.5 operating point."""
    r = run(toy_onnx, "--data", toy_data, "--json", "--tta")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["model"]["tta"] is True and json.loads(run(toy_onnx, "--data", toy_data, "--json").stdout)["model"]["tta"] is False
    assert d["per_class"]["plate"]["ap50_95"] == pytest.approx(1.0) and d["per_class"]["plate"]["f1"] == pytest.approx(1.0)
    assert d["per_class"]["bowl"]["recall"] == 0.0 and d["per_class"]["bowl"]["ap50"] < 1.0
    r = run(tiny_checkpoint, "--data", toy_data, "--tta")
    assert r.exit_code != 0 and "--tta applies to exported .onnx models" in r.output
