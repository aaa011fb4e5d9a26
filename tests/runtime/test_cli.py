import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from edgegrasp.cli import app


@pytest.fixture
def folder(tmp_path):
    d = tmp_path / "imgs"
    d.mkdir()
    for i, (h, w) in enumerate([(64, 96), (80, 80), (48, 64)]):
        img = np.full((h, w, 3), 40, np.uint8)
        cv2.circle(img, (w // 2, h // 2), 10, (200, 200, 200), -1)
        cv2.imwrite(str(d / f"{i:06d}.png"), img)
    return d


def test_predict_folder_json_and_save(toy_model, folder, tmp_path):
    out = tmp_path / "annotated"
    r = CliRunner().invoke(app, ["predict", str(toy_model), str(folder), "--json", "--save", str(out), "--threads", "1"])
    assert r.exit_code == 0, r.output
    lines = [json.loads(line) for line in r.stdout.strip().splitlines()]
    assert [x["source"] for x in lines] == ["000000.png", "000001.png", "000002.png"]
    assert all(len(x["objects"]) == 2 and "grasp" in x["objects"][0] and "timings" in x for x in lines)
    saved = sorted(p.name for p in out.iterdir())
    assert saved == ["000000.png", "000001.png", "000002.png"]  # no temp files left behind
    assert cv2.imread(str(out / "000000.png")).shape == (64, 96, 3)


def test_predict_table_and_thresholds(toy_model, folder):
    r = CliRunner().invoke(app, ["predict", str(toy_model), str(folder / "000000.png"), "--conf", "0.85", "--threads", "1"])
    assert r.exit_code == 0, r.output
    assert "plate" in r.stdout and "bowl" not in r.stdout and "1 frame(s)" in r.stdout
    r = CliRunner().invoke(app, ["predict", str(toy_model), str(folder), "--preset", "paper", "--no-grasp", "--json"])
    assert r.exit_code == 0 and all(len(json.loads(x)["objects"]) == 2 for x in r.stdout.splitlines())


def test_predict_vote_iou(make_model, rows_to_preds, folder):
    """Two anchors on one dish: by default the box is their score-weighted mean; --vote-iou 0 keeps the top one."""
    model = make_model(rows_to_preds([(32, 32, 20, 20, 0.9, 0, 1.0), (34, 32, 20, 20, 0.6, 0, 1.0)], anchors=8))
    img = str(folder / "000001.png")  # 80 x 80: letterboxed 0.8x into the 64 x 64 input, no padding
    boxes = {}
    for extra in ([], ["--vote-iou", "0"]):
        r = CliRunner().invoke(app, ["predict", str(model), img, "--json", "--no-grasp", "--threads", "1", *extra])
        assert r.exit_code == 0, r.output
        (obj,) = json.loads(r.stdout)["objects"]
        boxes[bool(extra)] = np.array(obj["box"])
    assert np.allclose(boxes[True], np.array([22, 22, 42, 42]) / 0.8, atol=1e-3)
    assert np.allclose(boxes[False], np.array([22.8, 22, 42.8, 42]) / 0.8, atol=1e-3)


def test_predict_bad_inputs_exit_2(toy_model, folder, tmp_path):
    runner = CliRunner()
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(toy_model.read_bytes()[:50])
    r = runner.invoke(app, ["predict", str(broken), str(folder)])
    assert r.exit_code == 2 and "broken.onnx" in r.output
    (folder / "000003.png").write_bytes(b"garbage")
    r = runner.invoke(app, ["predict", str(toy_model), str(folder), "--json"])
    assert r.exit_code == 2 and "000003.png" in r.output
    with pytest.warns(UserWarning, match="000003.png"):
        r = runner.invoke(app, ["predict", str(toy_model), str(folder), "--json", "--skip-bad"])
    assert r.exit_code == 0 and len(r.stdout.strip().splitlines()) == 3
    r = runner.invoke(app, ["predict", str(toy_model), str(folder / "000000.png"), "--depth", str(tmp_path / "nodepth")])
    assert r.exit_code == 2 and "nodepth" in r.output
    r = runner.invoke(app, ["predict", str(toy_model), str(tmp_path / "missing")])
    assert r.exit_code == 2 and "missing" in r.output


def test_predict_streams_and_staged_give_the_same_frames_in_order(toy_model, folder, tmp_path):
    def lines(*extra):
        r = CliRunner().invoke(app, ["predict", str(toy_model), str(folder), "--json", "--threads", "1", *extra])
        assert r.exit_code == 0, r.output
        out = [json.loads(line) for line in r.stdout.strip().splitlines()]
        for x in out:
            x.pop("timings")
            x.pop("saved", None)
        return out

    one = lines()
    assert lines("--streams", "3", "--save", str(tmp_path / "ann")) == one
    assert sorted(p.name for p in (tmp_path / "ann").iterdir()) == ["000000.png", "000001.png", "000002.png"]
    assert lines("--staged") == one
    for bad in (["--staged", "--streams", "2"], ["--staged", "--no-grasp"]):
        r = CliRunner().invoke(app, ["predict", str(toy_model), str(folder), *bad])
        assert r.exit_code == 2 and "--staged" in r.output
    depth = tmp_path / "depth"
    depth.mkdir()
    cv2.imwrite(str(depth / "000000.png"), np.full((64, 96), 500, np.uint16))
    cv2.imwrite(str(depth / "000001.png"), np.full((10, 10), 500, np.uint16))  # wrong size for its frame
    cv2.imwrite(str(depth / "000002.png"), np.full((48, 64), 500, np.uint16))
    for mode in (["--streams", "2"], ["--staged"]):
        r = CliRunner().invoke(app, ["predict", str(toy_model), str(folder), "--depth", str(depth), *mode, "--json"])
        assert r.exit_code == 2 and "000001" in r.output and "depth" in r.output


def test_serve_help():
    r = CliRunner().invoke(app, ["serve", "--help"])
    assert r.exit_code == 0 and "--port" in r.output



def test_predict_min_grasp_quality(make_model, rows_to_preds, tmp_path):
    """Each grasp carries its fit's quality; --min-grasp-quality refuses those below it as doubtful fits."""
    model = make_model(rows_to_preds([(32, 32, 34, 34, 0.9, 0, 1.0)], anchors=8))  # a plate (circle)
    img = np.full((80, 80, 3), 40, np.uint8)
    cv2.circle(img, (40, 40), 21, (210, 210, 210), -1)
    img[:, 54:] = 40  # the dish's right third in shadow: no edge there
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), img)

    def grasp(*extra):
        r = CliRunner().invoke(app, ["predict", str(model), str(path), "--json", "--threads", "1", *extra])
        assert r.exit_code == 0, r.output
        (obj,) = json.loads(r.stdout)["objects"]
        return obj["grasp"]

    g = grasp()
    assert g["ok"] and 0.3 < g["quality"] < 0.8
    assert grasp("--min-grasp-quality", "0.3")["ok"]
    refused = grasp("--min-grasp-quality", "0.8")
    assert not refused["ok"] and refused["reason"].startswith("doubtful fit") and refused["quality"] == g["quality"]
    r = CliRunner().invoke(app, ["predict", str(model), str(path), "--min-grasp-quality", "1.5"])
    assert r.exit_code == 2 and "min-grasp-quality" in r.output


def test_predict_grasp_params(make_model, rows_to_preds, tmp_path):
    """--grasp-params (JSON or a .json file) reaches the grasps; --min-grasp-quality wins over its
    min_quality; a bad value or file is a one-line error naming the field or file."""
    model = make_model(rows_to_preds([(32, 32, 34, 34, 0.9, 0, 1.0)], anchors=8))  # a plate (circle)
    img = np.full((80, 80, 3), 40, np.uint8)
    cv2.circle(img, (40, 40), 21, (210, 210, 210), -1)
    img[:, 54:] = 40  # the dish's right third in shadow: quality about 0.6
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), img)

    def run(*extra):
        return CliRunner().invoke(app, ["predict", str(model), str(path), "--json", "--threads", "1", *extra])

    def grasp(*extra):
        r = run(*extra)
        assert r.exit_code == 0, r.output
        return json.loads(r.stdout)["objects"][0]["grasp"]

    assert grasp()["ok"]
    assert not grasp("--grasp-params", '{"min_quality": 0.9}')["ok"]
    f = tmp_path / "grasp.json"
    f.write_text('{"min_quality": 0.9, "circle_hough_px": 48}')
    assert not grasp("--grasp-params", str(f))["ok"]
    assert grasp("--grasp-params", str(f), "--min-grasp-quality", "0.1")["ok"]  # the flag wins
    for spec, msg in (('{"min_quality": "high"}', "GraspParams.min_quality: expected float, got str"),
                      ('{"no_such": 1}', "unknown GraspParams field(s): no_such"),
                      ("[1, 2]", "expected a JSON object"),
                      ('{"min_quality": 0.5', "not JSON"),
                      (str(tmp_path / "missing.json"), "missing.json: cannot read it")):
        r = run("--grasp-params", spec)
        assert r.exit_code == 2 and msg in r.output, (spec, r.output)


def test_predict_tta(make_model, rows_to_preds, folder):
    """--tta reaches the detector: the toy's off-centre box comes back twice (it and its mirror image), each
    at half its score, as `Detector(tta=True)` fuses a pass that found it with one that did not."""
    model = make_model(rows_to_preds([(20, 32, 10, 10, 0.8, 0, 1.0)], anchors=8))
    img = str(folder / "000001.png")  # 80 x 80: letterboxed 0.8x, no padding
    r = CliRunner().invoke(app, ["predict", str(model), img, "--json", "--no-grasp", "--threads", "1", "--tta"])
    assert r.exit_code == 0, r.output
    objs = json.loads(r.stdout)["objects"]
    assert sorted(round(o["box"][0] * 0.8, 3) for o in objs) == [15, 39]
    assert all(abs(o["confidence"] - 0.4) < 1e-4 for o in objs)
