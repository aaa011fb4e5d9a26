"""`edgegrasp export`: bad input exits 2 naming the file; atomic writes; the full run with --json."""

from __future__ import annotations

import json

import pytest
import torch
from typer.testing import CliRunner

from edgegrasp.cli import app
from edgegrasp.export import ExportError

runner = CliRunner()


def run(*args):
    return runner.invoke(app, ["export", *map(str, args)])


def test_truncated_checkpoint_exits_2(tmp_path, ckpt_path):
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(ckpt_path.read_bytes()[:5000])
    r = run(bad, "--out", tmp_path / "o", "--precision", "fp32")
    assert r.exit_code == 2, r.output
    assert "truncated.pt" in r.output and "error:" in r.output


def test_foreign_checkpoint_exits_2(tmp_path):
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": torch.nn.Linear(2, 2).state_dict()}, foreign)
    r = run(foreign, "--out", tmp_path / "o", "--precision", "fp32")
    assert r.exit_code == 2 and "foreign.pt" in r.output and "not an edgegrasp checkpoint" in r.output


def test_missing_checkpoint_exits_2(tmp_path):
    r = run(tmp_path / "nope.pt", "--precision", "fp32")
    assert r.exit_code == 2 and "nope.pt" in r.output


def test_empty_calibration_folder_exits_2(tmp_path, ckpt_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    r = run(ckpt_path, "--out", tmp_path / "o", "--precision", "int8", "--calib", empty)
    assert r.exit_code == 2 and "no images" in r.output and "empty" in r.output
    assert not (tmp_path / "o").exists() or not list((tmp_path / "o").glob("*.onnx"))


def test_fewer_images_than_batch_exits_2(tmp_path, ckpt_path, calib_dir):
    r = run(ckpt_path, "--out", tmp_path / "o", "-p", "int8", "--calib", calib_dir, "--calib-images", 2,
            "--calib-batch", 4, "--dynamic-batch")
    assert r.exit_code == 2 and "fewer than the calibration batch size 4" in r.output


def test_int8_without_calibration_source_exits_2(tmp_path, ckpt_path):
    r = run(ckpt_path, "--out", tmp_path / "o", "-p", "int8")
    assert r.exit_code == 2 and "--calib" in r.output


def test_cpu_weight_bits_other_than_7_or_8_exits_2(tmp_path, ckpt_path, calib_dir):
    r = run(ckpt_path, "--out", tmp_path / "o", "-p", "int8", "--calib", calib_dir, "--cpu-weight-bits", 6)
    assert r.exit_code == 2 and "--cpu-weight-bits" in r.output and not (tmp_path / "o").exists()


def test_unwritable_output_exits_2(tmp_path, ckpt_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = run(ckpt_path, "--out", blocker / "sub", "-p", "fp32")
    assert r.exit_code == 2 and "not writable" in r.output and "sub" in r.output


def test_bad_imgsz_exits_2(tmp_path, ckpt_path):
    r = run(ckpt_path, "--out", tmp_path / "o", "-p", "fp32", "--imgsz", "100")
    assert r.exit_code == 2 and "multiples of 32" in r.output


def test_killed_export_leaves_no_file(tmp_path, fp32_path, monkeypatch):
    """save_model (the one writer behind export_onnx / export_all) interrupted mid-write."""
    import onnx

    from edgegrasp.export import exporter, save_model

    model = onnx.load(str(fp32_path))
    target = tmp_path / "m.onnx"

    def dies_mid_write(model, path, **kw):
        with open(path, "wb") as fh:
            fh.write(model.SerializeToString()[:1000])  # a partial file ...
        raise KeyboardInterrupt("killed")  # ... then the process is interrupted

    monkeypatch.setattr(exporter.onnx, "save_model", dies_mid_write)
    with pytest.raises(KeyboardInterrupt):
        save_model(model, target)
    assert list(tmp_path.iterdir()) == []  # nothing at the final path, no temporary left behind
    monkeypatch.undo()
    save_model(model, target)
    assert onnx.load(str(target)).graph.output[0].name == "predictions"


def test_export_error_is_a_value_error():
    assert issubclass(ExportError, ValueError)


def test_full_cli_run_json(exported):
    out, report = exported
    names = sorted(p.name for p in out.iterdir())
    assert names == ["export.json", "tiny_fp16.onnx", "tiny_fp32.onnx", "tiny_int8.onnx", "tiny_int8_trt.onnx", "trtexec.txt"]
    assert [row["key"] for row in report["rows"]] == ["fp32", "fp16", "int8", "int8_trt"]
    rows = {row["key"]: row for row in report["rows"]}
    assert all(rows[k]["ms"] > 0 and rows[k]["fps"] > 0 for k in ("fp32", "fp16", "int8"))
    assert rows["int8_trt"]["ms"] is None
    assert report["verify"]["fp32_vs_torch"]["ok"]
    assert report["calibration"]["method"] == "minmax" and report["calibration"]["images"] == 6
    assert any("calibration images" in w for w in report["warnings"])  # < 300
    assert any("FP16" in n and "CPU" in n for n in report["notes"])
    files = {f["key"]: f for f in report["files"]}
    assert files["fp32"]["tensorrt"] == "ok" and files["int8_trt"]["tensorrt"] == "ok"
    assert files["int8"]["tensorrt"] != "ok"
    assert "--int8 --fp16" in (out / "trtexec.txt").read_text()
    assert json.loads((out / "export.json").read_text())["rows"] == report["rows"]
    # --val: every model evaluated through the runtime Detector; --max-map-drop checked
    for key in ("fp32", "fp16", "int8", "int8_trt"):
        assert 0.0 <= rows[key]["map50_95"] <= rows[key]["map50"] <= 1.0
    assert report["accuracy_check"]["ok"] and set(report["accuracy_check"]["precisions"]) == {"fp16", "int8", "int8_trt"}


def test_accuracy_check_flags_a_drop():
    from edgegrasp.export.exporter import accuracy_check

    c = accuracy_check({"fp32": {"map50_95": 0.70, "map50": 0.95}, "int8": {"map50_95": 0.685, "map50": 0.945}}, 1.0)
    assert not c["ok"]
    assert not c["precisions"]["int8"]["map50_95"]["ok"] and c["precisions"]["int8"]["map50"]["ok"]
    assert abs(c["precisions"]["int8"]["map50_95"]["drop_points"] - 1.5) < 1e-9


def test_map_drop_needs_val(tmp_path, ckpt_path):
    r = run(ckpt_path, "--out", tmp_path, "-p", "fp32", "--max-map-drop", "1")
    assert r.exit_code == 2 and "--val" in r.output


def test_calibration_sources(tmp_path, data_yaml, workdir):
    from edgegrasp.export import calibration_set, load_source
    from edgegrasp.export.exporter import default_calib

    assert len(calibration_set(f"{data_yaml}:val", 300)) == 3
    assert len(calibration_set(data_yaml, 300)) == 4  # default split: train
    assert len(calibration_set(data_yaml.parent / "images" / "val", 2)) == 2  # a folder; 2 of 3 spread
    with pytest.raises(ExportError, match="fewer than the calibration batch size 5"):
        calibration_set(f"{data_yaml}:val", 300, batch=5)
    # the checkpoint's recorded training data is the default source
    src = load_source(workdir / "tiny.pt")
    src.ckpt.extra["train_args"] = {"data": str(data_yaml), "epochs": 1}
    try:
        assert default_calib(src) == f"{data_yaml}:train"
    finally:
        del src.ckpt.extra["train_args"]


def test_bad_calibration_method_exits_2(tmp_path, ckpt_path):
    r = run(ckpt_path, "--out", tmp_path, "-p", "int8", "--calib-method", "kl")
    assert r.exit_code == 2 and "minmax, percentile, entropy" in r.output


def test_bad_precision_exits_2(tmp_path, ckpt_path):
    r = run(ckpt_path, "--out", tmp_path, "-p", "fp32,int4")
    assert r.exit_code == 2 and "int4" in r.output
