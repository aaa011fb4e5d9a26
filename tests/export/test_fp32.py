"""FP32 export: every zoo variant matches PyTorch, one self-contained file, contract metadata, dynamic batch."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import onnx
import onnx.numpy_helper
import pytest

from edgegrasp.export import check_single_file, export_fp32, read_metadata, save_model
from edgegrasp.export.verify import compare, run_onnx, run_torch
from edgegrasp.model_zoo import VARIANTS
from edgegrasp.model_zoo.checkpoint import file_sha256, load_checkpoint

from .conftest import IMGSZ, NAMES, SHAPES, make_checkpoint, one_thread, scenes


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_variant_exports_with_matching_outputs(tmp_path, variant, ckpt_path, fp32_path):
    if variant == "yolo-gs":  # exported by the session's full CLI run
        ckpt, path = ckpt_path, fp32_path
    else:
        ckpt = make_checkpoint(tmp_path / f"{variant}.pt", variant)
        path = save_model(export_fp32(ckpt), tmp_path / f"{variant}.onnx")
    x = scenes(2)
    ref = run_torch(load_checkpoint(ckpt).build(), x)
    out = run_onnx(path, x)
    assert out.shape == (2, sum((64 // s) ** 2 for s in (8, 16, 32)), 5 + len(NAMES))
    assert np.abs(ref).max() > 1.0 and ref[..., 4:].std() > 1e-3  # a live network, not just biases
    cmp = compare(ref, out)
    assert cmp.ok, cmp.to_dict()



def test_verification_catches_a_slightly_wrong_graph(tmp_path, ckpt_path, fp32_path):
    """One conv's weights 2 % off (a wrong fold, a dropped bias would be worse) fails the comparison."""
    model = onnx.load(str(fp32_path))
    conv = next(n for n in model.graph.node if n.op_type == "Conv")
    init = next(t for t in model.graph.initializer if t.name == conv.input[1])
    w = onnx.numpy_helper.to_array(init) * 1.02
    init.CopyFrom(onnx.numpy_helper.from_array(w.astype(np.float32), init.name))
    bad = tmp_path / "bad.onnx"
    onnx.save(model, str(bad))
    x = scenes(2)
    ref = run_torch(load_checkpoint(ckpt_path).build(), x)
    assert compare(ref, run_onnx(fp32_path, x)).ok
    assert not compare(ref, run_onnx(bad, x)).ok

def test_single_self_contained_file(fp32_path):
    assert [p.name for p in fp32_path.parent.iterdir() if p.name.startswith("tiny_fp32")] == ["tiny_fp32.onnx"]
    assert not list(fp32_path.parent.glob("*.data"))
    check_single_file(fp32_path)
    onnx.checker.check_model(str(fp32_path), full_check=True)
    model = onnx.load(str(fp32_path))
    assert [i.name for i in model.graph.input] == ["images"]
    assert [o.name for o in model.graph.output] == ["predictions"]
    assert model.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    assert not any(n.op_type in ("Identity", "BatchNormalization") for n in model.graph.node)  # simplified


def test_metadata_round_trip(fp32_path, ckpt_path):
    from edgegrasp import __version__
    from edgegrasp.runtime.model_info import CONTRACT_KEYS, read_model_info

    meta = read_metadata(fp32_path)
    assert set(CONTRACT_KEYS) <= set(meta)
    assert json.loads(meta["names"]) == NAMES
    assert json.loads(meta["imgsz"]) == list(IMGSZ)
    assert json.loads(meta["strides"]) == [8, 16, 32]
    assert json.loads(meta["shapes"]) == SHAPES
    assert json.loads(meta["preprocess"]) == {"letterbox_pad": 114, "channel_order": "RGB", "scale": 1 / 255, "center": True}
    assert meta["precision"] == "fp32" and meta["model"] == "yolo-gs" and meta["dynamic_batch"] == "false"
    assert meta["source_sha256"] == file_sha256(ckpt_path)
    assert meta["edgegrasp_version"] == __version__
    info = read_model_info(fp32_path)  # the runtime's reader agrees
    assert info.names == tuple(NAMES) and info.imgsz == IMGSZ and info.missing == ()
    assert [s.value for s in info.shapes] == SHAPES and not info.dynamic_batch


def test_dynamic_batch_n1_n3(tmp_path, ckpt_path, calib_dir):
    """FP32 and INT8 (quant_pre_process with auto_merge, calibrated in batches of 2) take N = 1 and N = 3."""
    import onnxruntime as ort

    from edgegrasp.export import export_all

    export_all(ckpt_path, tmp_path, precisions=("fp32", "int8"), dynamic_batch=True, calib=calib_dir,
               calib_batch=2, tensorrt=False, verify=False)
    x = scenes(3)
    ref = run_torch(load_checkpoint(ckpt_path).build(), x)
    for name in ("tiny_fp32.onnx", "tiny_int8.onnx"):
        path = tmp_path / name
        assert read_metadata(path)["dynamic_batch"] == "true"
        dim0 = onnx.load(str(path)).graph.input[0].type.tensor_type.shape.dim[0]
        assert dim0.dim_param and not dim0.dim_value
        sess = ort.InferenceSession(str(path), one_thread(), providers=["CPUExecutionProvider"])
        one = sess.run(None, {"images": x[:1]})[0]
        three = sess.run(None, {"images": x})[0]
        assert one.shape[0] == 1 and three.shape[0] == 3
        np.testing.assert_allclose(three[:1], one, rtol=1e-4, atol=1e-4)
        if name == "tiny_fp32.onnx":
            assert compare(ref[:1], one).ok and compare(ref, three).ok


def test_loads_without_torch(fp32_path):
    """The robot install has no torch: the model runs through onnxruntime (and the runtime) alone."""
    code = textwrap.dedent(f"""
        import sys
        sys.modules["torch"] = None  # any import of torch now raises ImportError
        import numpy as np, onnxruntime as ort
        sess = ort.InferenceSession({str(fp32_path)!r}, providers=["CPUExecutionProvider"])
        out = sess.run(None, {{"images": np.zeros((1, 3, 64, 64), np.float32)}})[0]
        assert out.shape == (1, 84, 8), out.shape
        from edgegrasp.runtime.detector import Detector
        det = Detector({str(fp32_path)!r}, threads=1, conf=0.0)
        d = det.detect(np.full((50, 70, 3), 128, np.uint8))
        assert "torch" not in [m for m in sys.modules if sys.modules[m] is not None and m.split(".")[0] == "torch"]
        print("ok", len(d.xyxy))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("ok")


def test_exporter_and_opset_errors(ckpt_path):
    from edgegrasp.export import ExportError

    with pytest.raises(ExportError, match="opset 17: the dynamo exporter"):
        export_fp32(ckpt_path, opset=17, exporter="dynamo")
    with pytest.raises(ExportError, match="opset 12"):
        export_fp32(ckpt_path, opset=12)
    with pytest.raises(ExportError, match="exporter must be one of"):
        export_fp32(ckpt_path, exporter="tflite")
    try:
        import onnxscript  # noqa: F401
    except ImportError:
        with pytest.raises(ExportError, match="onnxscript"):
            export_fp32(ckpt_path, exporter="dynamo")
