"""Bad rows, bad images and bad configs: each gives the right issue and the rest still loads."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edgegrasp.datasets import DatasetError, IssueKind, Severity, load_dataset, load_image
from edgegrasp.datasets.formats import coco, voc

GOOD = "0 0.5 0.5 0.25 0.5\n"
W, H = 80, 60  # conftest image size


@pytest.mark.parametrize(
    "row, kind, field",
    [
        ("0 0.5 0.5 0.2", IssueKind.FIELD_COUNT, None),
        ("0 0.5 0.5 0.2 0.2 0.3", IssueKind.FIELD_COUNT, None),  # 6 fields: neither box nor polygon
        ("x 0.5 0.5 0.2 0.2", IssueKind.NOT_A_NUMBER, "class"),
        ("1.5 0.5 0.5 0.2 0.2", IssueKind.NOT_A_NUMBER, "class"),
        ("0 0.5 abc 0.2 0.2", IssueKind.NOT_A_NUMBER, "cy"),
        ("0 0.5 0.5 nan 0.2", IssueKind.NOT_A_NUMBER, "w"),
        ("3 0.5 0.5 0.2 0.2", IssueKind.CLASS_OUT_OF_RANGE, "class"),
        ("-1 0.5 0.5 0.2 0.2", IssueKind.CLASS_OUT_OF_RANGE, "class"),
        ("0 1.2 0.5 0.2 0.2", IssueKind.OUT_OF_BOUNDS, "cx"),
        ("0 0.5 -0.05 0.2 0.2", IssueKind.OUT_OF_BOUNDS, "cy"),
        ("0 0.95 0.5 0.3 0.2", IssueKind.OUT_OF_BOUNDS, None),  # edge at 1.1
        ("0 0.5 0.5 0 0.2", IssueKind.NON_POSITIVE_SIZE, "w"),
        ("0 0.5 0.5 0.2 -0.1", IssueKind.NON_POSITIVE_SIZE, "h"),
        ("0 0.1 0.1 0.2 0.1 0.1 0.1", IssueKind.NON_POSITIVE_SIZE, None),  # flat polygon
    ],
)
def test_bad_row_gives_issue_with_line_and_rest_loads(make_yolo, row, kind, field):
    data = make_yolo({"train": {"a.jpg": GOOD + row + "\n" + "1 0.25 0.25 0.1 0.1\n", "b.jpg": GOOD}})
    ds = load_dataset(data, "train")
    assert len(ds) == 2
    assert [len(s) for s in ds] == [2, 1]  # the bad row is skipped, the rows around it are kept
    (issue,) = ds.issues
    assert issue.kind is kind and issue.severity is Severity.ERROR
    assert issue.line == 2 and issue.field == field
    assert issue.file.endswith("a.txt") and "skipped" in issue.message
    assert f"a.txt:2" in str(issue)
    assert ds.dropped_rows == 1 and ds.dropped_images == 0


def test_good_rows_become_pixel_boxes(make_yolo):
    data = make_yolo({"train": {"a.jpg": "2 0.5 0.5 0.25 0.5\n\n0 0.1 0.1 0.2 0.2\n"}})
    (s,) = load_dataset(data).samples
    assert (s.width, s.height) == (W, H)
    np.testing.assert_allclose(s.boxes, [[30, 15, 50, 45], [0, 0, 16, 12]], atol=1e-4)
    assert s.boxes.dtype == np.float32 and s.class_ids.dtype == np.int64
    assert s.class_ids.tolist() == [2, 0]


def test_small_overshoot_is_clipped_without_issue(make_yolo):
    data = make_yolo({"train": {"a.jpg": "0 0.1 0.5 0.205 0.2\n"}})  # x1 = -0.0025 (< 1 % tolerance)
    ds = load_dataset(data)
    assert not ds.issues
    assert ds[0].boxes[0, 0] == 0.0


def test_polygon_row_becomes_its_box_with_warning(make_yolo):
    data = make_yolo({"train": {"a.jpg": GOOD + "1 0.1 0.2 0.5 0.1 0.4 0.6 0.2 0.5\n"}})
    ds = load_dataset(data)
    (issue,) = ds.issues
    assert issue.kind is IssueKind.POLYGON_CONVERTED and issue.severity is Severity.WARNING and issue.line == 2
    np.testing.assert_allclose(ds[0].boxes[1], [0.1 * W, 0.1 * H, 0.5 * W, 0.6 * H], atol=1e-4)
    assert ds.dropped_rows == 0


def test_duplicate_box_dropped_with_warning(make_yolo):
    data = make_yolo({"train": {"a.jpg": GOOD + "1 0.5 0.5 0.25 0.5\n" + GOOD}})  # same box, other class: kept
    ds = load_dataset(data)
    assert len(ds[0]) == 2
    (issue,) = ds.issues
    assert issue.kind is IssueKind.DUPLICATE_BOX and issue.line == 3 and issue.severity is Severity.WARNING


def test_background_images_and_orphan_labels(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": GOOD, "bg.jpg": None, "empty.png": ""}})
    (tmp_path / "ds/train/labels/ghost.txt").write_text(GOOD)
    (tmp_path / "ds/train/labels/classes.txt").write_text("plate\nbowl\nfork\n")
    ds = load_dataset(data)
    assert len(ds) == 3 and ds.num_background == 2
    assert ds.summary()["images_without_label_file"] == 1
    assert [i.kind for i in ds.issues] == [IssueKind.ORPHAN_LABEL]
    assert ds.issues[0].file.endswith("ghost.txt")


def test_drop_image_on_bad_row(make_yolo):
    data = make_yolo({"train": {"a.jpg": GOOD + "9 0.5 0.5 0.1 0.1\n", "b.jpg": GOOD}})
    ds = load_dataset(data, drop_image_on_bad_row=True)
    assert [s.image.name for s in ds] == ["b.jpg"]
    assert {i.kind for i in ds.issues} == {IssueKind.CLASS_OUT_OF_RANGE, IssueKind.BAD_ROW_IMAGE_DROPPED}
    assert ds.dropped_images == 1


def test_unreadable_label_file(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": GOOD, "b.jpg": GOOD}})
    (tmp_path / "ds/train/labels/a.txt").write_bytes(b"\x00\xff\xfe\x80 binary")
    ds = load_dataset(data)
    assert [s.image.name for s in ds] == ["b.jpg"]
    assert ds.issues[0].kind is IssueKind.UNREADABLE_LABEL


# ------------------------------------------------------------------ images


def _jpeg(write_img, tmp_path, name="x.jpg"):
    return write_img(tmp_path / name, 64, 64)


def test_load_image_ok(tmp_path, write_img):
    img = load_image(_jpeg(write_img, tmp_path))
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    assert load_image(write_img(tmp_path / "y.png"), rgb=True).shape == (H, W, 3)


@pytest.mark.parametrize(
    "mutate, kind, words",
    [
        (lambda b: b[: len(b) // 2], IssueKind.TRUNCATED_IMAGE, "truncated"),  # cut mid-scan
        (lambda b: b[: len(b) // 2] + b"\x00" * (len(b) // 2), IssueKind.TRUNCATED_IMAGE, "truncated"),
        (lambda b: b[:200], IssueKind.TRUNCATED_IMAGE, "JPEG"),  # cut inside the headers
        (lambda b: b"", IssueKind.CORRUPT_IMAGE, "empty"),
        (lambda b: b"this is not an image at all" * 10, IssueKind.CORRUPT_IMAGE, "decodable"),
    ],
)
def test_load_image_raises_clear_error(tmp_path, mutate, kind, words, write_img):
    p = _jpeg(write_img, tmp_path)
    p.write_bytes(mutate(p.read_bytes()))
    with pytest.raises(DatasetError) as err:
        load_image(p)
    assert str(p) in str(err.value) and words in str(err.value)
    assert err.value.kind is kind and err.value.path == p


def test_trailing_bytes_after_jpeg_end_are_fine(tmp_path, write_img):
    p = _jpeg(write_img, tmp_path)
    p.write_bytes(p.read_bytes() + b"phone-metadata" * 5)
    assert load_image(p).shape == (64, 64, 3)


def test_truncated_png_and_missing_file(tmp_path, write_img):
    p = write_img(tmp_path / "x.png")
    p.write_bytes(p.read_bytes()[:-30])
    with pytest.raises(DatasetError, match="PNG is truncated"):
        load_image(p)
    with pytest.raises(DatasetError, match="not found") as err:
        load_image(tmp_path / "nope.jpg")
    assert err.value.kind is IssueKind.MISSING_IMAGE


def test_corrupt_truncated_and_missing_images_are_skipped(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": GOOD, "b.jpg": GOOD, "c.jpg": GOOD}})
    b = tmp_path / "ds/train/images/b.jpg"
    b.write_bytes(b.read_bytes()[:300])
    (tmp_path / "ds/train/images/c.jpg").write_bytes(b"garbage")
    lst = tmp_path / "ds/list.txt"
    lst.write_text("./train/images/a.jpg\n./train/images/b.jpg\n./train/images/c.jpg\n./train/images/gone.jpg\n")
    (tmp_path / "ds/data.yaml").write_text(data.read_text().replace("train/images", "list.txt"))
    ds = load_dataset(data)
    assert [s.image.name for s in ds] == ["a.jpg"]
    assert [i.kind for i in ds.issues] == [IssueKind.TRUNCATED_IMAGE, IssueKind.CORRUPT_IMAGE, IssueKind.MISSING_IMAGE]
    assert all(i.severity is Severity.ERROR and "image skipped" in i.message for i in ds.issues)
    assert ds.dropped_images == 3
    # header-only reading still notices files that are not images at all
    fast = load_dataset(data, verify_images=False)
    assert {i.kind for i in fast.issues} >= {IssueKind.MISSING_IMAGE, IssueKind.CORRUPT_IMAGE}


# ------------------------------------------------------------------ data.yaml


def test_yaml_variants(make_yolo, tmp_path):
    data = make_yolo({"train": {"a.jpg": GOOD}, "val": {"b.jpg": GOOD}}, names=["plate", "bowl"])
    text = data.read_text()
    (tmp_path / "ds/data.yaml").write_text(text.replace("train: train/images", "train: [train/images, val/images]"))
    ds = load_dataset(data, "train")
    assert [s.image.name for s in ds] == ["a.jpg", "b.jpg"]
    assert [s.value for s in ds.shapes] == ["circle", "circle"]


@pytest.mark.parametrize(
    "yaml_text, match",
    [
        ("path: .\ntrain: train/images\nnames: {0: a, 2: b}\n", "without gaps"),
        ("path: .\ntrain: train/images\nnames: [a, b]\nnc: 3\n", "nc is 3"),
        ("path: .\ntrain: nowhere/images\nnames: [a]\n", "does not exist"),
        ("path: .\ntrain: train/images\nnames: [a]\nshapes: {0: blob}\n", "unknown shape type"),
        ("path: .\ntrain: train/images\n", "names"),
        ("names: [a, b\ntrain: x\n", "YAML"),
    ],
)
def test_bad_yaml_raises(make_yolo, tmp_path, yaml_text, match):
    data = make_yolo({"train": {"a.jpg": GOOD}})
    data.write_text(yaml_text)
    with pytest.raises(DatasetError, match=match):
        load_dataset(data)


def test_unknown_split_raises(make_yolo):
    data = make_yolo({"train": {"a.jpg": GOOD}})
    with pytest.raises(DatasetError, match="no 'val' split"):
        load_dataset(data, "val")


# ------------------------------------------------------------------ COCO and VOC issues


def test_coco_bad_annotations(tmp_path, write_img):
    write_img(tmp_path / "images/a.jpg")
    ann = {
        "images": [{"id": 1, "file_name": "a.jpg", "width": W, "height": H},
                   {"id": 2, "file_name": "missing.jpg", "width": W, "height": H}],
        "categories": [{"id": 5, "name": "plate", "supercategory": "square"}, {"id": 9, "name": "oval dish"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 9, "bbox": [10, 10, 20, 20]},
            {"id": 2, "image_id": 1, "category_id": 7, "bbox": [10, 10, 20, 20]},
            {"id": 3, "image_id": 1, "category_id": 5, "bbox": [10, 10, 0, 20]},
            {"id": 4, "image_id": 1, "category_id": 5, "bbox": [10, 10, "x", 20]},
            {"id": 5, "image_id": 1, "category_id": 5, "bbox": [70, 10, 30, 20]},
            {"id": 6, "image_id": 1, "category_id": 5, "bbox": [1, 1, 5, 5], "iscrowd": 1},
            {"id": 7, "image_id": 3, "category_id": 5, "bbox": [1, 1, 5, 5]},
        ],
    }
    (tmp_path / "ann.json").write_text(json.dumps(ann))
    ds = coco.read(tmp_path / "ann.json")
    assert ds.names == ["plate", "oval dish"]
    assert [s.value for s in ds.shapes] == ["square", "ellipse"]  # supercategory naming a shape, else inferred
    (s,) = ds.samples
    assert s.class_ids.tolist() == [1]
    np.testing.assert_allclose(s.boxes, [[10, 10, 30, 30]])
    kinds = sorted(i.kind.value for i in ds.issues)
    assert kinds == sorted(["class_out_of_range", "non_positive_size", "not_a_number", "out_of_bounds",
                            "crowd_skipped", "field_count", "missing_image"])
    fields = {i.field for i in ds.issues}
    assert "annotations[2].bbox" in fields and "annotations[1].category_id" in fields


def test_voc_bad_xml_and_unknown_class(tmp_path, write_img):
    root = tmp_path / "voc"
    write_img(root / "JPEGImages/a.jpg")
    write_img(root / "JPEGImages/b.jpg")
    (root / "Annotations").mkdir()
    (root / "classes.txt").write_text("plate\n")
    (root / "Annotations/a.xml").write_text(
        "<annotation><filename>a.jpg</filename><size><width>80</width><height>60</height></size>"
        "<object><name>plate</name><bndbox><xmin>11</xmin><ymin>11</ymin><xmax>30</xmax><ymax>40</ymax></bndbox></object>"
        "<object><name>spork</name><bndbox><xmin>1</xmin><ymin>1</ymin><xmax>5</xmax><ymax>5</ymax></bndbox></object>"
        "<object><name>plate</name><bndbox><xmin>1</xmin><ymin>1</ymin><xmax>q</xmax><ymax>5</ymax></bndbox></object>"
        "</annotation>"
    )
    (root / "Annotations/b.xml").write_text("<annotation><filename>b.jpg</filename>")
    ds = voc.read(root)
    (s,) = ds.samples
    np.testing.assert_allclose(s.boxes, [[10, 10, 30, 40]])  # 1-based VOC pixels -> edges
    assert [(i.kind.value, i.field) for i in ds.issues] == [
        ("class_out_of_range", "object[1].name"), ("not_a_number", "object[2].bndbox.xmax"), ("unreadable_label", None)]
