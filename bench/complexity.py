"""Parameters and GFLOPs of a model, for the report's tables and plots.

Sources, in order of preference:

- params: metadata keys ``params`` (an int) when the file has them; else the
  PyTorch model-zoo variant named by the metadata's ``model`` (torch's own
  count, BatchNorm weights included, the way the paper counts: 0.606 M), when
  torch is installed; else the ONNX graph (weights and biases of every Conv /
  Gemm / MatMul; BatchNorm is folded into the convolutions there, so this is
  slightly lower than torch's count).
- GFLOPs: metadata ``gflops``; else the ONNX graph at the model's input size,
  counted like torch's FlopCounterMode (2 FLOPs per multiply-add of Conv,
  Gemm, MatMul and their quantized forms; element-wise ops not counted), so
  peers and edgegrasp models are counted alike. Needs the ``onnx`` package;
  without it the number is None and the report says n/a.

Each result says where its numbers came from.
"""

from __future__ import annotations

import functools
import math
import os
from collections import Counter
from typing import Any

_CONV_OPS = {"Conv": 1, "ConvInteger": 1, "QLinearConv": 3, "ConvTranspose": 1}
_MATMUL_OPS = {"Gemm": 1, "MatMul": 1, "MatMulInteger": 1, "QLinearMatMul": 3}
_BIAS_INPUT = {"Conv": 2, "ConvTranspose": 2, "Gemm": 2, "QLinearConv": 8}
_PASS_THROUGH = {"DequantizeLinear", "Cast", "Identity", "QuantizeLinear", "Transpose", "Reshape"}
_QUANT_OPS = {"QuantizeLinear", "DequantizeLinear", "QLinearConv", "QLinearMatMul", "ConvInteger", "MatMulInteger",
              "DynamicQuantizeLinear", "QLinearAdd", "QLinearMul", "QLinearSigmoid"}


def _prod(xs) -> int:
    return int(math.prod(int(x) for x in xs))


@functools.lru_cache(maxsize=64)
def _onnx_stats_cached(path: str, mtime: float, size: int) -> dict:
    import onnx
    from onnx import numpy_helper, shape_inference

    model = onnx.load(path)
    g = model.graph
    # fix symbolic batch (and any other symbolic) dims of the inputs to 1 so shapes infer
    init_names = {i.name for i in g.initializer}
    for inp in g.input:
        if inp.name in init_names:
            continue
        for d in inp.type.tensor_type.shape.dim:
            if not d.HasField("dim_value"):
                d.dim_value = 1
    try:
        inferred = shape_inference.infer_shapes(model, data_prop=True)
    except Exception:
        inferred = model
    ig = inferred.graph
    shapes: dict[str, list[int]] = {}
    for vi in list(ig.value_info) + list(ig.input) + list(ig.output):
        dims = [d.dim_value if d.HasField("dim_value") else 0 for d in vi.type.tensor_type.shape.dim]
        shapes[vi.name] = dims
    inits = {i.name: i for i in g.initializer}
    consts: dict[str, Any] = {}
    for node in g.node:
        if node.op_type == "Constant" and node.attribute:
            for a in node.attribute:
                if a.name == "value":
                    consts[node.output[0]] = a.t
    producer = {o: n for n in g.node for o in n.output}

    def source(name: str, depth: int = 0):
        """The initializer (or Constant tensor) behind a weight input, through DQ / Cast / Identity."""
        if name in inits:
            return name, inits[name]
        if name in consts:
            return name, consts[name]
        node = producer.get(name)
        if node is None or depth > 6 or node.op_type not in _PASS_THROUGH or not node.input:
            return None, None
        return source(node.input[0], depth + 1)

    def dims_of(t) -> list[int]:
        return [int(d) for d in t.dims]

    flops = 0
    counted: set[str] = set()
    params = 0
    ops: Counter = Counter()
    unknown = 0
    for node in g.node:
        ops[node.op_type] += 1
        op = node.op_type
        if op in _CONV_OPS:
            wname, w = source(node.input[_CONV_OPS[op]]) if len(node.input) > _CONV_OPS[op] else (None, None)
            out = shapes.get(node.output[0])
            if w is not None and out and len(out) >= 3 and all(out):
                wd = dims_of(w)
                if op == "ConvTranspose":
                    inp = shapes.get(node.input[0])
                    flops += 2 * _prod(inp[2:]) * _prod(wd) if inp and all(inp) else 0
                else:
                    flops += 2 * out[0] * _prod(out[1:]) * _prod(wd[1:])
            else:
                unknown += 1
        elif op in _MATMUL_OPS:
            a_idx = 0
            b_idx = _MATMUL_OPS[op]
            a = shapes.get(node.input[a_idx])
            out = shapes.get(node.output[0])
            wname, w = source(node.input[b_idx]) if len(node.input) > b_idx else (None, None)
            k = None
            if op == "Gemm":
                trans_a = next((at.i for at in node.attribute if at.name == "transA"), 0)
                k = (a[0] if trans_a else a[-1]) if a else None
            elif a:
                k = a[-1]
            if out and k and all(out):
                flops += 2 * _prod(out) * int(k)
            else:
                unknown += 1
        else:
            continue
        # parameters: the weight and bias initializers of this op
        idxs = [(_CONV_OPS.get(op) if op in _CONV_OPS else _MATMUL_OPS.get(op))]
        if op in _BIAS_INPUT and len(node.input) > _BIAS_INPUT[op] and node.input[_BIAS_INPUT[op]]:
            idxs.append(_BIAS_INPUT[op])
        for i in idxs:
            if i is None or i >= len(node.input):
                continue
            name, t = source(node.input[i])
            if t is not None and name not in counted:
                counted.add(name)
                params += _prod(t.dims)
    quantized = any(o in _QUANT_OPS for o in ops)
    half = any(i.data_type == onnx.TensorProto.FLOAT16 for i in g.initializer)
    in_half = any(inp.type.tensor_type.elem_type == onnx.TensorProto.FLOAT16 for inp in g.input if inp.name not in init_names)
    return {
        "params": params or None,
        "flops": flops or None,
        "precision_guess": "int8" if quantized else ("fp16" if half or in_half else "fp32"),
        "ops": dict(ops),
        "uncounted_nodes": unknown,
        "nodes": sum(ops.values()),
    }


def onnx_stats(path: str | os.PathLike) -> dict | None:
    """{"params", "flops", "precision_guess", "ops", ...} from the graph; None without the onnx package."""
    try:
        import onnx  # noqa: F401
    except ImportError:
        return None
    p = os.fspath(path)
    st = os.stat(p)
    try:
        return dict(_onnx_stats_cached(p, st.st_mtime, st.st_size))
    except Exception as e:  # a graph this counter does not understand: say so, do not fail the report
        return {"params": None, "flops": None, "precision_guess": None, "ops": {}, "error": f"{type(e).__name__}: {e}"}


@functools.lru_cache(maxsize=32)
def zoo_params(model: str, num_classes: int) -> int | None:
    """torch's parameter count of a model-zoo variant (None when torch or the variant is missing)."""
    try:
        from edgegrasp.model_zoo import VARIANTS, build_model, count_params
    except Exception:
        return None
    if model not in VARIANTS:
        return None
    return int(count_params(build_model(model, num_classes)))


def model_complexity(path: str | os.PathLike, model: str | None = None, num_classes: int | None = None,
                     metadata: dict | None = None, use_zoo: bool = True) -> dict:
    """{"params", "gflops", "params_source", "gflops_source"} for one ONNX file (any precision)."""
    meta = dict(metadata or {})
    out: dict[str, Any] = {"params": None, "gflops": None, "params_source": None, "gflops_source": None}
    try:
        if "params" in meta:
            out["params"], out["params_source"] = int(float(meta["params"])), "metadata"
        if "gflops" in meta:
            out["gflops"], out["gflops_source"] = float(meta["gflops"]), "metadata"
    except ValueError:
        pass
    if out["params"] is None and use_zoo and model and num_classes:
        n = zoo_params(model, int(num_classes))
        if n is not None:
            out["params"], out["params_source"] = n, "model_zoo (torch count_params)"
    if out["params"] is None or out["gflops"] is None:
        st = onnx_stats(path)
        if st is not None:
            if out["params"] is None and st.get("params"):
                out["params"], out["params_source"] = int(st["params"]), "onnx graph (BatchNorm folded)"
            if out["gflops"] is None and st.get("flops"):
                out["gflops"], out["gflops_source"] = st["flops"] / 1e9, "onnx graph (2 x MACs of Conv/Gemm/MatMul)"
    return out


__all__ = ["model_complexity", "onnx_stats", "zoo_params"]
