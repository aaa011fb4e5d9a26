import json

import pytest

from edgegrasp.results import ShapeType
from edgegrasp.runtime import Detector, ModelLoadError, ModelMetadataError, ModelNotFoundError, read_model_info


def test_reads_contract_metadata(toy_model):
    info = read_model_info(toy_model)
    assert info.names == ("plate", "bowl", "cup")
    assert info.imgsz == (64, 64) and info.strides == (8, 16, 32)
    assert info.shapes == (ShapeType.CIRCLE, ShapeType.ELLIPSE, ShapeType.IRREGULAR)
    assert info.preprocess.letterbox_pad == 114 and info.preprocess.channel_order == "RGB"
    assert info.precision == "fp32" and info.model == "toy" and info.source_sha256 == "0" * 64
    assert info.edgegrasp_version == "0.1.0" and info.dynamic_batch is False and info.missing == ()
    assert info.num_anchors == 8 and info.input_name == "images" and info.output_name == "predictions"
    d = info.to_dict()
    json.dumps(d)
    assert d["names"] == ["plate", "bowl", "cup"] and d["shapes"][0] == "circle"


def test_dynamic_batch_from_graph(make_model):
    assert read_model_info(make_model(dynamic_batch=True)).dynamic_batch is True
    # metadata says true but the graph has a fixed batch of 1: the graph wins
    assert read_model_info(make_model(metadata={"dynamic_batch": "true"})).dynamic_batch is False


def test_missing_file(tmp_path):
    with pytest.raises(ModelNotFoundError, match="nope.onnx"):
        Detector(tmp_path / "nope.onnx")
    with pytest.raises(FileNotFoundError):
        read_model_info(tmp_path / "nope.onnx")


@pytest.mark.parametrize("cut", [0, 10, 0.5])
def test_truncated_or_corrupt_file(toy_model, tmp_path, cut):
    data = toy_model.read_bytes()
    bad = tmp_path / "broken model.onnx"
    bad.write_bytes(data[: int(len(data) * cut) if isinstance(cut, float) else cut])
    with pytest.raises(ModelLoadError, match="broken model.onnx"):
        Detector(bad)


def test_garbage_file(tmp_path):
    bad = tmp_path / "garbage.onnx"
    bad.write_bytes(b"this is not a protobuf" * 10)
    with pytest.raises(ModelLoadError, match="garbage.onnx"):
        read_model_info(bad)


@pytest.mark.parametrize("key", ["names", "imgsz"])
def test_missing_required_key_is_named(make_model, key):
    with pytest.raises(ModelMetadataError, match=f"lacks required key.*{key}"):
        read_model_info(make_model(drop=(key,)))


def test_optional_keys_default_and_are_listed(make_model):
    info = read_model_info(make_model(drop=("strides", "precision", "shapes", "dynamic_batch")))
    assert info.strides == (8, 16, 32) and info.precision == "fp32" and len(info.shapes) == 3
    assert set(info.missing) == {"strides", "precision", "shapes", "dynamic_batch"}


@pytest.mark.parametrize(
    "meta, match",
    [
        ({"names": "[plate"}, "'names' is not valid JSON"),
        ({"imgsz": "[32, 32]"}, "is 64x64 but metadata imgsz"),
        ({"shapes": json.dumps(["circle"])}, "one shape type per class"),
        ({"shapes": json.dumps(["circle", "blob", "ellipse"])}, "unknown shape type 'blob'"),
        ({"precision": "fp8"}, "precision"),
        ({"names": json.dumps(["a", "b"]), "shapes": json.dumps(["circle"] * 2)}, "expected 5 \\+ 2 classes"),
        ({"dynamic_batch": "yes"}, "dynamic_batch"),
    ],
)
def test_bad_metadata(make_model, meta, match):
    with pytest.raises(ModelMetadataError, match=match):
        read_model_info(make_model(metadata=meta))
