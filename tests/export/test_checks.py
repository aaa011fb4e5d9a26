"""TensorRT checks and trtexec commands."""

from __future__ import annotations

import onnx
from onnx import TensorProto, helper

from edgegrasp.export.tensorrt import BATCH_TRANSPOSE, QDQ_TYPE, QDQ_ZERO_POINT, check_tensorrt, trtexec_commands


def _transpose_model(perm):
    node = helper.make_node("Transpose", ["images"], ["predictions"], perm=perm, name="shuffle")
    graph = helper.make_graph(
        [node], "g",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, ["N", 2, 3, 4])],
        [helper.make_tensor_value_info("predictions", TensorProto.FLOAT, [None, None, None, None])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    onnx.checker.check_model(model)
    return model


def test_batch_axis_transpose_is_caught():
    issues = check_tensorrt(_transpose_model([1, 0, 2, 3]))  # the GSConv reference's shuffle does this
    assert [(i.kind, i.node, i.severity) for i in issues] == [(BATCH_TRANSPOSE, "shuffle", "error")]
    assert check_tensorrt(_transpose_model([0, 2, 1, 3])) == []


def test_exported_fp32_is_tensorrt_clean(fp32_path):
    assert check_tensorrt(fp32_path) == []


def test_cpu_int8_flagged_for_tensorrt(int8_path):
    kinds = {i.kind for i in check_tensorrt(int8_path)}
    assert kinds and kinds <= {QDQ_TYPE, QDQ_ZERO_POINT}  # uint8 activations / int32 biases


def test_unsupported_op_is_reported():
    node = helper.make_node("QLinearSigmoid", ["x", "s", "z", "s", "z"], ["y"], domain="com.microsoft", name="qs")
    graph = helper.make_graph([node], "g", [helper.make_tensor_value_info("x", TensorProto.UINT8, [1])],
                              [helper.make_tensor_value_info("y", TensorProto.UINT8, [1])])
    issues = check_tensorrt(helper.make_model(graph))
    assert issues and issues[0].severity == "error" and "com.microsoft" in issues[0].message


def test_trtexec_commands():
    txt = trtexec_commands({"fp32": "out/m_fp32.onnx", "int8_trt": "out/m_int8_trt.onnx"}, (416, 416), dynamic_batch=True)
    lines = [l for l in txt.splitlines() if l.startswith("/usr/src/tensorrt/bin/trtexec --onnx")]
    assert len(lines) == 2
    assert "--onnx=m_fp32.onnx" in lines[0] and "--fp16" in lines[0] and "--int8" not in lines[0]
    assert "--onnx=m_int8_trt.onnx" in lines[1] and "--int8 --fp16" in lines[1]
    assert all("--maxShapes=images:8x3x416x416" in l for l in lines)
    static = trtexec_commands({"fp32": "m_fp32.onnx"}, (320, 640))
    assert "Shapes" not in static
