"""FP16 and INT8: float32 I/O, outputs close to FP32, QDQ present, the head's tail left in float."""

from __future__ import annotations

import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from edgegrasp.export import find_head_tail, read_metadata
from edgegrasp.export.graph import HEAD_SCOPE
from edgegrasp.export.calibration import calibration_set, iter_batches
from edgegrasp.export.quantize import CalibrationOptions, check_float_tail, collect_ranges, pre_process
from edgegrasp.export.verify import run_onnx

from .conftest import IMGSZ, NAMES, one_thread, scenes


def _scores(p):
    return p[..., 4:5] * p[..., 5:]


def test_fp16_float_io_and_close_to_fp32(fp32_path, fp16_path):
    path = fp16_path
    half = onnx.load(str(path))
    assert half.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    assert half.graph.output[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    conv_w = [i for i in half.graph.initializer if len(i.dims) == 4]
    assert conv_w and all(i.data_type == onnx.TensorProto.FLOAT16 for i in conv_w)
    assert read_metadata(path)["precision"] == "fp16"
    x = scenes(3)
    ref, out = run_onnx(fp32_path, x), run_onnx(path, x)
    assert np.abs(_scores(out) - _scores(ref)).max() < 5e-3
    assert (np.abs(out[..., :4] - ref[..., :4]) / np.maximum(1, np.abs(ref[..., :4]))).max() < 2e-2


def test_int8_qdq_and_float_head(tmp_path, fp32_path, int8_path):
    q = onnx.load(str(int8_path))
    ops = {n.op_type for n in q.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    meta = read_metadata(int8_path)
    assert meta["precision"] == "int8"
    quant = json.loads(meta["quantization"])
    assert quant["activations"] == "uint8 asymmetric" and quant["float_convs"]

    # the excluded nodes are the head's 9 prediction convs (box 4, obj 1, cls C per level) and the decode
    tail = find_head_tail(onnx.load(str(fp32_path)), len(NAMES), 3)
    assert sorted(tail.pred_channels) == sorted([4, 1, len(NAMES)] * 3)
    assert all("preds" in n for n in tail.pred_convs)  # the TorchScript exporter's names agree
    assert {"Sigmoid", "Exp"} <= {n.op_type for n in q.graph.node if n.name in set(quant_nodes(q, quant))}
    convs = {n.name: n for n in q.graph.node if n.op_type == "Conv"}
    inits = {i.name: i for i in q.graph.initializer}
    for name in quant["float_convs"]:
        w = inits[convs[name].input[1]]
        assert w.data_type == onnx.TensorProto.FLOAT  # float weights, no DequantizeLinear in front
    # the rest of the head stays float too (float_head, the default); every body conv reads
    # dequantized int8 weights
    producers = {o: n for n in q.graph.node for o in n.output}
    head = [c for n, c in convs.items() if n.startswith(HEAD_SCOPE) and n not in quant["float_convs"]]
    assert head and all(inits[c.input[1]].data_type == onnx.TensorProto.FLOAT for c in head if c.input[1] in inits)
    assert all(c.input[1] in inits for c in head)
    body = [c for n, c in convs.items() if n not in quant["float_convs"] and not n.startswith(HEAD_SCOPE)]
    assert body and all(producers[c.input[1]].op_type == "DequantizeLinear" for c in body)

    # onnxruntime fuses the QDQ pattern into QLinearConv
    so = one_thread()
    so.optimized_model_filepath = str(tmp_path / "optimized.onnx")
    ort.InferenceSession(str(int8_path), so, providers=["CPUExecutionProvider"])
    opt_ops = [n.op_type for n in onnx.load(so.optimized_model_filepath).graph.node]
    assert "QLinearConv" in opt_ops

    x = scenes(3)
    ref, out = run_onnx(fp32_path, x), run_onnx(int8_path, x)
    assert out.dtype == np.float32 and out.shape == ref.shape
    assert np.abs(_scores(out) - _scores(ref)).mean() < 0.05


def quant_nodes(q, quant):
    """Names of the decode nodes, read back from the graph: everything after the float convs."""
    consumers = {}
    for n in q.graph.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    start = [n for n in q.graph.node if n.name in quant["float_convs"]]
    seen, stack = set(), [c for s in start for o in s.output for c in consumers.get(o, [])]
    while stack:
        n = stack.pop()
        if n.name in seen:
            continue
        seen.add(n.name)
        assert n.op_type not in ("QuantizeLinear", "DequantizeLinear"), f"{n.name} after the head convs is quantized"
        stack.extend(c for o in n.output for c in consumers.get(o, []))
    return seen


def test_entropy_calibration_is_not_minmax(tmp_path, fp32_path, calib_dir):
    pre_path = tmp_path / "pre.onnx"
    pre = pre_process(onnx.load(str(fp32_path)), pre_path, dynamic_batch=False)
    cset = calibration_set(calib_dir, 6)
    batches = lambda: iter_batches(cset.images, IMGSZ)  # noqa: E731
    ranges = {}
    for method in ("minmax", "entropy", "percentile"):
        opts = CalibrationOptions(method=method, num_bins=256 if method == "entropy" else None)
        r, seen = collect_ranges(pre_path, batches, opts, tmp_path)
        assert seen == 6
        ranges[method] = {k: tuple(float(np.ravel(v)[0]) for v in r[k].range_value) for k in r.keys()}
    common = set(ranges["minmax"]) & set(ranges["entropy"])
    assert len(common) > 50
    narrower = [k for k in common if ranges["entropy"][k][1] < ranges["minmax"][k][1] - 1e-6]
    assert len(narrower) > len(common) // 4, "entropy thresholds should clip many tensors below their max"
    for k in common:  # clipped to the observed range: never wider than min/max
        lo, hi = ranges["entropy"][k]
        assert lo >= ranges["minmax"][k][0] - 1e-6 and hi <= ranges["minmax"][k][1] + 1e-6
    assert any(ranges["percentile"][k] != ranges["minmax"][k] for k in common)
    assert find_head_tail(pre, len(NAMES), 3).pred_convs


def test_float_tail_check_catches_a_quantized_head(fp32_path):
    model = onnx.load(str(fp32_path))
    tail = find_head_tail(model, len(NAMES), 3)
    assert check_float_tail(model, tail) == []
    # drop one prediction conv from the graph: the check must notice
    victim = tail.pred_convs[0]
    for n in model.graph.node:
        if n.name == victim:
            n.op_type = "QLinearConv"
    assert any(victim in p for p in check_float_tail(model, tail))


def test_histogram_calibration_survives_constant_tensors():
    """np.histogram refuses 2048 bins over a near-constant tensor (an untrained net's sigmoids)."""
    from types import SimpleNamespace

    from edgegrasp.export.quantize import _robust_collector

    cal = SimpleNamespace(method="percentile", symmetric=True, num_bins=2048, num_quantized_bins=128,
                          percentile=99.999, scenario="same")
    col = _robust_collector(cal)
    flat = np.full((2, 50), 0.01, np.float32) + np.float32(1e-9) * np.arange(100, dtype=np.float32).reshape(2, 50)
    col.collect({"flat": [flat[0], flat[1]], "normal": [np.random.default_rng(0).normal(size=100).astype(np.float32)]})
    lo, hi = col.compute_collection_result()["flat"][:2]
    assert lo <= 0.01 <= hi and hi - lo < 1e-4


def test_entropy_range_matches_a_loop_reference():
    """The vectorised KL search equals a plain per-candidate loop (the TensorRT / MXNet algorithm)."""
    from edgegrasp.export.quantize import entropy_range

    def reference(hist, edges, lo, hi, nq=128, eps=1e-4):
        hist = hist.astype(np.float64)
        n = hist.size
        zero, half = n // 2, nq // 2
        best = (np.inf, None)
        for i in range(half, zero + 1):
            s, e = zero - i, min(zero + i + 1, n)
            sl = hist[s:e]
            p = sl.copy()
            p[0] += hist[:s].sum()
            p[-1] += hist[e:].sum()
            nz = p != 0
            m = sl.size // nq
            q = np.zeros(p.size)
            for b in range(nq):
                a, z = b * m, ((b + 1) * m if b < nq - 1 else sl.size)
                if nz[a:z].sum():
                    q[a:z] = np.where(nz[a:z], sl[a:z].sum() / nz[a:z].sum(), 0)

            def smooth(d):
                zz = d == 0
                return d + eps * zz - eps * zz.sum() / (d.size - zz.sum()) * ~zz

            ps, qs = smooth(p), smooth(q)
            ps, qs = ps / ps.sum(), qs / qs.sum()
            kl = np.sum(ps * np.log(ps / qs))
            if kl < best[0]:
                best = (kl, (s, e))
        s, e = best[1]
        return max(np.float32(edges[s]), lo), min(np.float32(edges[e]), hi)

    rng = np.random.default_rng(0)
    for relu_like in (False, True):
        x = np.concatenate([rng.normal(0.5, 1, 20000), rng.normal(0, 20, 20)]).astype(np.float32)
        if relu_like:
            x = np.maximum(x, -0.2)
        t = max(abs(x.min()), abs(x.max()))
        hist, edges = np.histogram(x, 512, range=(-t, t))
        got = entropy_range(hist, edges.astype(np.float32), x.min(), x.max())
        want = reference(hist, edges.astype(np.float32), np.float32(x.min()), np.float32(x.max()))
        assert np.allclose([float(v) for v in got], [float(v) for v in want])
        assert got[1] < 0.6 * x.max()  # clipped well below the outliers
        if relu_like:
            assert float(got[0]) == np.float32(-0.2)  # clipped to the observed minimum


def test_cpu_weight_bits_sets_the_int8_weight_range(fp32_path, calib_dir):
    """7 bits (the default) keeps every CPU INT8 weight in [-64, 63] (x86 CPUs without VNNI saturate
    beyond); 8 uses the full range; the TensorRT file always has 8; the metadata says which."""
    from edgegrasp.export import ExportError
    from edgegrasp.export.exporter import export_int8

    cset = calibration_set(calib_dir, 6)
    fp32 = onnx.load(str(fp32_path))

    def weight_peak(q):
        inits = {i.name: i for i in q.graph.initializer}
        deq = [n for n in q.graph.node if n.op_type == "DequantizeLinear" and n.input[0] in inits]
        vals = [onnx.numpy_helper.to_array(inits[n.input[0]]) for n in deq]
        return max(int(np.abs(v.astype(np.int32)).max()) for v in vals if v.dtype == np.int8)

    peaks = {}
    for bits in (7, 8):
        out = export_int8(fp32, cset, targets=("cpu", "tensorrt"), options=CalibrationOptions(cpu_weight_bits=bits))
        q, info = out["cpu"]
        peaks[bits] = weight_peak(q)
        assert json.loads(get_meta(q)["quantization"])["weights"] == (
            "int8 symmetric per-channel, 7-bit range" if bits == 7 else "int8 symmetric per-channel")
        assert weight_peak(out["tensorrt"][0]) == 127 and out["tensorrt"][1].weight_bits == 8
    assert peaks[7] <= 64 and peaks[8] == 127
    with pytest.raises(ExportError, match="7 or 8"):
        CalibrationOptions(cpu_weight_bits=6)


def get_meta(model):
    return {p.key: p.value for p in model.metadata_props}
