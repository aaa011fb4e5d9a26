"""`edgegrasp data check` / `data convert` through Typer's CliRunner."""

from __future__ import annotations

import json
import shutil

from typer.testing import CliRunner

from edgegrasp.cli import app
from edgegrasp.samples import tableware_yaml

runner = CliRunner()
GOOD = "0 0.5 0.5 0.25 0.5\n"


def test_check_clean_dataset_exits_0(make_yolo):
    data = make_yolo({"train": {"a.jpg": GOOD, "bg.jpg": None}, "val": {"b.jpg": "1 0.2 0.2 0.1 0.1\n"}})
    res = runner.invoke(app, ["data", "check", str(data)])
    assert res.exit_code == 0, res.output
    assert "train" in res.output and "1 background" in res.output and "usable" in res.output


def test_check_reports_dropped_rows_with_file_line_and_exits_1(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": GOOD + "7 0.5 0.5 0.1 0.1\n" + "0 0.5 0.5 0.2 0.2 0.3 0.3 0.2 0.4\n"}})
    (tmp_path / "ds/train/images/b.jpg").write_bytes(b"\xff\xd8\xff\xe0 cut")
    res = runner.invoke(app, ["data", "check", str(data), "--split", "train"])
    assert res.exit_code == 1, res.output
    out = " ".join(res.output.split())
    assert "train/labels/a.txt:2 [class]" in out and "class_out_of_range" in out
    assert "polygon_converted" in out and "truncated_image" in out
    assert "1 image(s) and 1 label row(s) dropped" in out

    res = runner.invoke(app, ["data", "check", str(data), "--json"])
    assert res.exit_code == 1
    report = json.loads(res.output)
    split = report["splits"]["train"]
    assert report["usable"] is False and report["dropped_rows"] == 1 and report["dropped_images"] == 1
    assert split["issues_by_kind"] == {"class_out_of_range": 1, "polygon_converted": 1, "truncated_image": 1}
    assert {(i["line"], i["field"]) for i in split["issues"] if i["kind"] == "class_out_of_range"} == {(2, "class")}
    assert split["classes"][0] == {"id": 0, "name": "plate", "shape": "circle", "boxes": 2, "images": 1}


def test_check_warnings_only_exits_0_unless_strict(make_yolo):
    data = make_yolo({"train": {"a.jpg": GOOD + GOOD}})  # a duplicate box: warning
    assert runner.invoke(app, ["data", "check", str(data)]).exit_code == 0
    assert runner.invoke(app, ["data", "check", str(data), "--strict"]).exit_code == 1


def test_check_finds_image_in_two_splits(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": GOOD}, "val": {"b.jpg": GOOD}})
    shutil.copy(tmp_path / "ds/train/images/a.jpg", tmp_path / "ds/val/images/b.jpg")
    res = runner.invoke(app, ["data", "check", str(data), "--json"])
    assert res.exit_code == 0
    (leak,) = json.loads(res.output)["splits"]["val"]["issues"]
    assert leak["kind"] == "split_leak" and "identical to train image a.jpg" in leak["message"]
    res = runner.invoke(app, ["data", "check", str(data), "--json", "--no-leaks"])
    assert json.loads(res.output)["warnings"] == 0


def test_check_unreadable_dataset_exits_2(tmp_path):
    res = runner.invoke(app, ["data", "check", str(tmp_path / "missing.yaml")])
    assert res.exit_code == 2 and "no such file" in res.output


def test_check_tableware_sample():
    res = runner.invoke(app, ["data", "check", str(tableware_yaml()), "--split", "val", "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.output)
    val = report["splits"]["val"]
    assert val["images"] == 6 and val["boxes"] == 43 and val["issues"] == []
    assert report["names"] == ["bowl", "fork", "glass", "knife", "plate", "spoon", "cup", "pot"]
    res = runner.invoke(app, ["data", "check", str(tableware_yaml()), "--split", "val"])
    assert res.exit_code == 0 and "knife" in res.output


def test_convert_cli(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": GOOD}})
    res = runner.invoke(app, ["data", "convert", str(data), str(tmp_path / "out"), "--to", "coco", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["splits"]["train"] == {"images": 1, "boxes": 1, "skipped_images": 0,
                                                          "skipped_rows": 0}
    assert (tmp_path / "out/train/annotations.json").is_file()
    res = runner.invoke(app, ["data", "convert", str(data), str(tmp_path / "o2"), "--to", "tfrecord"])
    assert res.exit_code == 2 and "expected one of" in res.output
