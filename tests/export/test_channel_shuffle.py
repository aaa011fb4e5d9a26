"""Folding GSConv channel shuffles into conv weights: exact, and only where every neighbour can take it."""

from __future__ import annotations

import copy

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from edgegrasp.export.channel_shuffle import fold_channel_shuffles

from .conftest import one_thread

C, HW = 8, 5
rng = np.random.default_rng(0)


class GraphBuilder:
    def __init__(self):
        self.nodes, self.inits, self.k = [], [], 0

    def name(self, prefix):
        self.k += 1
        return f"{prefix}{self.k}"

    def init(self, array):
        n = self.name("w")
        self.inits.append(numpy_helper.from_array(np.asarray(array, np.float32) if np.asarray(array).dtype.kind == "f"
                                                  else np.asarray(array), n))
        return n

    def op(self, op_type, inputs, **attrs):
        out = self.name(op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], name=out, **attrs))
        return out

    def conv(self, x, c_in, c_out, k=1, group=1):
        w = self.init(rng.normal(0, 0.5, (c_out, c_in // group, k, k)))
        b = self.init(rng.normal(0, 0.1, c_out))
        return self.op("Conv", [x, w, b], kernel_shape=[k, k], pads=[k // 2] * 4, group=group)

    def silu(self, x):
        return self.op("Mul", [x, self.op("Sigmoid", [x])])

    def shuffle(self, x, c):
        r = self.op("Reshape", [x, self.init(np.array([1, 2, c // 2, HW, HW], np.int64))])
        t = self.op("Transpose", [r], perm=[0, 2, 1, 3, 4])
        return self.op("Reshape", [t, self.init(np.array([1, c, HW, HW], np.int64))])

    def gsconv(self, x, c_in, c_out):
        """The GSConv pattern: dense half, depthwise half, concat, shuffle."""
        a = self.silu(self.conv(x, c_in, c_out // 2))
        b = self.silu(self.conv(a, c_out // 2, c_out // 2, k=3, group=c_out // 2))
        return self.shuffle(self.op("Concat", [a, b], axis=1), c_out)

    def model(self, inputs, outputs):
        vi = lambda n, c: helper.make_tensor_value_info(n, TensorProto.FLOAT, [1, c, HW, HW])  # noqa: E731
        g = helper.make_graph(self.nodes, "g", [vi(n, c) for n, c in inputs], [vi(n, c) for n, c in outputs], self.inits)
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
        onnx.checker.check_model(m, full_check=True)
        return m


def run(model, feeds):
    s = ort.InferenceSession(model.SerializeToString(), one_thread(), providers=["CPUExecutionProvider"])
    return s.run(None, feeds)


def feeds_for(model):
    return {i.name: rng.normal(0, 1, [d.dim_value for d in i.type.tensor_type.shape.dim]).astype(np.float32)
            for i in model.graph.input}


def fold_and_compare(model):
    feeds = feeds_for(model)
    before = run(model, feeds)
    folded, n = fold_channel_shuffles(copy.deepcopy(model))
    onnx.checker.check_model(folded, full_check=True)
    after = run(folded, feeds)
    for a, b in zip(before, after):
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5)
    return folded, n


def five_d_transposes(model):
    return sum(1 for n in model.graph.node if n.op_type == "Transpose" and len(n.attribute[0].ints) == 5)


def test_shuffle_into_conv_is_folded_exactly():
    b = GraphBuilder()
    y = b.conv(b.gsconv("x", C, C), C, 6)
    folded, n = fold_and_compare(b.model([("x", C)], [(y, 6)]))
    assert n == 1 and five_d_transposes(folded) == 0
    assert not any(node.op_type == "Reshape" for node in folded.graph.node)


def test_residual_add_reorders_the_conv_that_feeds_the_bypass():
    """GS bottleneck: shuffle(GSConv(x)) + x, with x made by a conv that also feeds the next block."""
    b = GraphBuilder()
    x = b.silu(b.conv("inp", 4, C))
    z = b.op("Add", [b.gsconv(b.gsconv(x, C, C), C, C), x])
    side = b.silu(b.conv("inp", 4, C))
    up = b.op("Resize", [b.op("Concat", [z, side], axis=1), "", b.init(np.array([1, 1, 2, 2], np.float32))], mode="nearest")
    y = b.op("MaxPool", [b.conv(up, 2 * C, C)], kernel_shape=[3, 3], pads=[1, 1, 1, 1])
    model = b.model([("inp", 4)], [])
    model.graph.output.append(helper.make_tensor_value_info(y, TensorProto.FLOAT, [1, C, 2 * HW, 2 * HW]))
    folded, n = fold_and_compare(model)
    assert n == 2 and five_d_transposes(folded) == 0


@pytest.mark.parametrize("case", ["graph-output", "add-graph-input", "per-channel-constant"])
def test_shuffle_stays_where_its_order_cannot_be_absorbed(case):
    b = GraphBuilder()
    t = b.gsconv("x", C, C)
    if case == "graph-output":
        y = t
    elif case == "add-graph-input":  # nothing upstream of the second input can be reordered
        y = b.op("Add", [t, "x"])
    else:
        y = b.op("Mul", [t, b.init(rng.normal(0, 1, (1, C, 1, 1)))])
    folded, n = fold_and_compare(b.model([("x", C)], [(y, C)]))
    assert n == 0 and five_d_transposes(folded) == 1


def test_foldable_shuffles_go_when_another_must_stay():
    b = GraphBuilder()
    kept = b.op("Add", [b.gsconv("x", C, C), "x"])
    gone = b.conv(b.gsconv("x", C, C), C, C)
    folded, n = fold_and_compare(b.model([("x", C)], [(kept, C), (gone, C)]))
    assert n == 1 and five_d_transposes(folded) == 1


def test_exported_yolo_gs_has_no_shuffle_left(fp32_path, ckpt_path):
    from edgegrasp.export.metadata import get_metadata
    from edgegrasp.model_zoo import build_model
    from edgegrasp.model_zoo.layers import GSConv2D

    model = onnx.load(str(fp32_path))
    gsconvs = sum(isinstance(m, GSConv2D) for m in build_model("yolo-gs", 3).modules())
    assert gsconvs > 0
    assert get_metadata(model)["folded_shuffles"] == str(gsconvs)
    assert five_d_transposes(model) == 0


def test_int8_variants_script_writes_the_timing_variants(tmp_path, ckpt_path, calib_dir, load_script):
    mod = load_script("int8_variants")
    assert mod.main([str(ckpt_path), "--out", str(tmp_path), "--calib", str(calib_dir), "--calib-images", "4"]) == 0
    models = {p.stem: onnx.load(str(p)) for p in tmp_path.glob("*.onnx")}
    variants = ("shipped", "shuffles-kept", "head-int8", "relu", "relu-head-int8")
    assert sorted(models) == sorted(f"{v}_{p}" for v in variants for p in ("fp32", "int8"))
    assert five_d_transposes(models["shipped_fp32"]) == 0 and five_d_transposes(models["shuffles-kept_fp32"]) > 0

    # quantizing the head adds Q/DQ pairs around its stems and branches
    qdq = {k: sum(n.op_type == "DequantizeLinear" for n in m.graph.node) for k, m in models.items()}
    assert qdq["head-int8_int8"] > qdq["shipped_int8"] > 0
    # the ReLU copy has no SiLU left: only the decode's sigmoids, one per level
    ops = lambda m, t: sum(n.op_type == t for n in m.graph.node)  # noqa: E731
    assert ops(models["relu_fp32"], "Relu") == ops(models["shipped_fp32"], "Mul") - ops(models["relu_fp32"], "Mul") > 0
    assert ops(models["relu_fp32"], "Sigmoid") == ops(models["shipped_fp32"], "Sigmoid") - ops(models["relu_fp32"], "Relu")
