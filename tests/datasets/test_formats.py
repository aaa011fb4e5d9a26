"""Format round trips (YOLO -> COCO -> VOC -> YOLO), format detection, shapes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edgegrasp.datasets import (
    DatasetError,
    infer_shape,
    available_splits,
    convert,
    detect_format,
    load_dataset,
    load_splits,
)
from edgegrasp.datasets.shapes import resolve_shapes
from edgegrasp.results import ShapeType
from edgegrasp.samples import tableware_yaml

ROWS_A = "0 0.5 0.5 0.25 0.5\n2 0.123457 0.31 0.2 0.3\n1 0.9 0.9 0.2 0.2\n"
ROWS_B = "1 0.33333333 0.66666667 0.1 0.1\n"


def _boxes(splits):
    return {s: [(x.image.stem, x.boxes.copy(), x.class_ids.copy()) for x in ds] for s, ds in splits.items()}


def _assert_same(a, b, atol=1e-3):
    assert a.keys() == b.keys()
    for split in a:
        assert len(a[split]) == len(b[split])
        for (sa, ba, ca), (sb, bb, cb) in zip(a[split], b[split]):
            assert sa == sb
            np.testing.assert_array_equal(ca, cb)
            np.testing.assert_allclose(ba, bb, atol=atol, rtol=0)


def test_round_trip_yolo_coco_voc_yolo(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": ROWS_A, "bg.png": None}, "val": {"b.jpg": ROWS_B}},
                     extra={"shapes": {2: "square"}})
    original = load_splits(data)
    assert original["train"].shapes[2] is ShapeType.SQUARE

    coco_dir, _ = convert(data, tmp_path / "coco", "coco")
    assert detect_format(coco_dir)[0] == "coco" and available_splits(coco_dir) == ["train", "val"]
    as_coco = load_splits(coco_dir)
    assert as_coco["train"].shapes == original["train"].shapes  # the writer keeps shapes in the categories

    voc_dir, _ = convert(coco_dir, tmp_path / "voc", "voc")
    assert detect_format(voc_dir)[0] == "voc" and available_splits(voc_dir) == ["train", "val"]
    as_voc = load_splits(voc_dir)

    yolo_yaml, _ = convert(voc_dir, tmp_path / "yolo", "yolo")
    back = load_splits(yolo_yaml)

    for ds in (as_coco, as_voc, back):
        assert ds["train"].names == original["train"].names
        assert not any(d.issues for d in ds.values())
        _assert_same(_boxes(original), _boxes(ds))
    assert back["train"].num_background == 1
    # YOLO labels written with 8 decimals: far inside the 1e-3 px budget
    _assert_same(_boxes(original), _boxes(back), atol=1e-4)


def test_voc_coordinates_are_one_based(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": "0 0.5 0.5 0.25 0.5\n"}})  # edges 30, 15, 50, 45 in 80x60
    voc_dir, _ = convert(data, tmp_path / "voc", "voc")
    xml = (voc_dir / "Annotations/a.xml").read_text()
    assert "<xmin>31</xmin><ymin>16</ymin><xmax>50</xmax><ymax>45</ymax>" in xml
    assert (voc_dir / "classes.txt").read_text().split() == ["plate", "bowl", "fork"]


def test_voc_prefixes_names_that_repeat_across_splits(make_yolo, tmp_path):
    data = make_yolo({"train": {"0.jpg": ROWS_B}, "val": {"0.jpg": ROWS_B}})
    voc_dir, _ = convert(data, tmp_path / "voc", "voc")
    assert sorted(p.name for p in (voc_dir / "JPEGImages").iterdir()) == ["train_0.jpg", "val_0.jpg"]
    assert len(load_dataset(voc_dir, "val")) == 1


def test_tableware_sample_round_trip(tmp_path):
    ds = load_dataset(tableware_yaml(), "val")
    assert len(ds) == 6 and ds.num_boxes == 43 and not ds.issues
    assert all(b > 0 for b in ds.box_counts())  # all 8 classes present
    assert all((s.width, s.height) == (640, 640) for s in ds)
    coco_dir, _ = convert(tableware_yaml(), tmp_path / "coco", "coco", splits=["val"], link_images=True)
    ann = json.loads((coco_dir / "val/annotations.json").read_text())
    assert len(ann["images"]) == 6 and len(ann["annotations"]) == 43
    assert [c["id"] for c in ann["categories"]] == list(range(1, 9))
    back = load_dataset(coco_dir, "val")
    _assert_same(_boxes({"val": ds}), _boxes({"val": back}))


def test_detect_format_errors(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        detect_format(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no data.yaml"):
        load_dataset(tmp_path / "empty")
    with pytest.raises(ValueError, match="unknown format"):
        convert(tableware_yaml(), tmp_path / "x", "tfrecord")


@pytest.mark.parametrize(
    "name, shape",
    [
        ("bowl", "circle"), ("Soup_Bowls", "circle"), ("plate", "circle"), ("wine glass", "circle"),
        ("teacup", "circle"), ("mug", "circle"), ("saucer", "circle"), ("pot", "circle"),
        ("oval_plate", "ellipse"), ("ovalDish", "ellipse"), ("square plate", "square"), ("tray", "square"),
        ("hexagon-plate", "polygon"), ("octagonal bowl", "polygon"), ("fork", "irregular"),
        ("chopsticks", "irregular"), ("fish plate", "irregular"), ("leaf_dish", "irregular"),
        ("knife", "irregular"), ("spoon", "irregular"), ("widget", "irregular"), ("soupbowl", "circle"),
        ("japan", "irregular"),
    ],
)
def test_infer_shape(name, shape):
    assert infer_shape(name) is ShapeType(shape)


def test_resolve_shapes():
    names = ["bowl", "fork", "thing"]
    assert [s.value for s in resolve_shapes(names, {2: "square", "fork": "polygon"})] == ["circle", "polygon", "square"]
    assert [s.value for s in resolve_shapes(names, ["ellipse"])] == ["ellipse", "irregular", "irregular"]
    with pytest.raises(ValueError, match="class id 5"):
        resolve_shapes(names, {5: "circle"})
