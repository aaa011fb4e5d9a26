"""TensorRT readiness: a static check of the ONNX graph and the trtexec command lines for a Jetson.

There is no TensorRT on this machine, so the check is what can be known
from the graph alone:

- a Transpose whose permutation moves the batch axis (perm[0] != 0): the
  GSConv reference's channel shuffle does this and TensorRT rejects or
  mis-handles it with a dynamic batch;
- op types TensorRT's ONNX parser does not take (onnxruntime contrib ops,
  QOperator-format integer ops, sequences and the like), and ops outside the
  list checked here (a warning: review them);
- Q/DQ nodes TensorRT's explicit quantization refuses: non-int8 types or
  non-zero zero points (the CPU INT8 model's uint8 asymmetric activations).
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import onnx
from onnx import numpy_helper

#: Ops of the default ONNX domain that TensorRT 8.5+ (JetPack 5/6) parses, as far as detectors use them.
SUPPORTED_OPS = frozenset(
    """Abs Add ArgMax ArgMin AveragePool BatchNormalization Cast Ceil Clip Concat Constant ConstantOfShape Conv
    ConvTranspose DepthToSpace DequantizeLinear Div Einsum Elu Equal Erf Exp Expand Flatten Floor Gather GatherElements
    GatherND Gemm GlobalAveragePool GlobalMaxPool Greater GreaterOrEqual HardSigmoid HardSwish Identity
    InstanceNormalization LayerNormalization LeakyRelu Less LessOrEqual Log MatMul Max MaxPool Mean Min Mod Mul Neg
    NonMaxSuppression Not Or Pad Pow PRelu QuantizeLinear Range Reciprocal ReduceL2 ReduceMax ReduceMean ReduceMin
    ReduceProd ReduceSum Relu Reshape Resize Round ScatterElements ScatterND Selu Shape Sigmoid Sign Sin Size Slice
    Softmax Softplus SpaceToDepth Split Sqrt Squeeze Sub Sum Tanh Tile TopK Transpose Unsqueeze Upsample Where Xor
    Cos Tan Atan Asin Acos Sinh Cosh Asinh Acosh Atanh IsInf IsNaN Trilu CumSum OneHot GridSample Mish""".split()
)
#: Ops TensorRT refuses outright.
REFUSED_OPS = frozenset(
    """QLinearConv QLinearMatMul QLinearAdd QLinearMul QLinearSigmoid QLinearConcat QLinearLeakyRelu
    QLinearAveragePool QLinearGlobalAveragePool ConvInteger MatMulInteger DynamicQuantizeLinear
    SequenceAt SequenceConstruct SequenceEmpty SequenceInsert SequenceErase SequenceLength SplitToSequence
    ConcatFromSequence Optional OptionalGetElement OptionalHasElement StringNormalizer TfIdfVectorizer
    Unique Bernoulli RandomNormal RandomUniform RandomNormalLike RandomUniformLike Multinomial""".split()
)


#: issue kinds
BATCH_TRANSPOSE = "batch_transpose"
FOREIGN_DOMAIN = "foreign_domain"
REFUSED_OP = "refused_op"
QDQ_TYPE = "qdq_type"
QDQ_ZERO_POINT = "qdq_zero_point"
UNCHECKED_OP = "unchecked_op"


@dataclass(frozen=True)
class TrtIssue:
    severity: str  # "error": TensorRT refuses it; "warning": review
    kind: str
    node: str
    op: str
    message: str

    def __str__(self) -> str:
        return f"{self.severity}: {self.node} ({self.op}): {self.message}"

    def to_dict(self) -> dict:
        return {"severity": self.severity, "kind": self.kind, "node": self.node, "op": self.op, "message": self.message}


def check_tensorrt(model: onnx.ModelProto | str | Path) -> list[TrtIssue]:
    """Everything in the graph that TensorRT would refuse (errors) or that was not checked (warnings)."""
    if not isinstance(model, onnx.ModelProto):
        model = onnx.load(str(model))
    inits = {i.name: i for i in model.graph.initializer}
    consts = {}
    for n in model.graph.node:
        if n.op_type == "Constant":
            for a in n.attribute:
                if a.name == "value":
                    consts[n.output[0]] = a.t
    issues: list[TrtIssue] = []
    for i, n in enumerate(model.graph.node):
        name = n.name or f"{n.op_type}_{i}"
        if n.domain not in ("", "ai.onnx"):
            issues.append(TrtIssue("error", FOREIGN_DOMAIN, name, n.op_type, f"op of domain {n.domain!r} (not standard ONNX)"))
            continue
        if n.op_type == "Transpose":
            perm = next((list(a.ints) for a in n.attribute if a.name == "perm"), None)
            if perm is None:
                issues.append(TrtIssue("error", BATCH_TRANSPOSE, name, n.op_type, "Transpose without perm reverses all axes, moving the batch axis"))
            elif perm and perm[0] != 0:
                issues.append(TrtIssue("error", BATCH_TRANSPOSE, name, n.op_type, f"perm {perm} moves the batch axis (perm[0] != 0)"))
        elif n.op_type in REFUSED_OPS:
            issues.append(TrtIssue("error", REFUSED_OP, name, n.op_type, "not supported by TensorRT's ONNX parser"))
        elif n.op_type in ("QuantizeLinear", "DequantizeLinear"):
            zp = n.input[2] if len(n.input) > 2 else ""
            t = inits.get(zp) or consts.get(zp)
            if t is not None:
                arr = numpy_helper.to_array(t)
                if t.data_type != onnx.TensorProto.INT8:
                    issues.append(TrtIssue("error", QDQ_TYPE, name, n.op_type,
                                           f"zero point of type {onnx.TensorProto.DataType.Name(t.data_type)}: TensorRT takes int8 Q/DQ only"))
                elif arr.size and (arr != 0).any():
                    issues.append(TrtIssue("error", QDQ_ZERO_POINT, name, n.op_type, "non-zero zero point: TensorRT needs symmetric quantization"))
        elif n.op_type not in SUPPORTED_OPS:
            issues.append(TrtIssue("warning", UNCHECKED_OP, name, n.op_type, "op not in the list checked for TensorRT; review"))
    return issues


def summarize(issues: list[TrtIssue]) -> str:
    """One line: 'ok', or per kind the count and the first example."""
    if not issues:
        return "ok"
    groups: dict[tuple[str, str, str], list[TrtIssue]] = {}
    for i in issues:
        groups.setdefault((i.severity, i.kind, i.op + i.message), []).append(i)
    parts = []
    for (sev, kind, _), items in sorted(groups.items()):
        first = items[0]
        parts.append(f"{sev}: {len(items)} x {first.op} {first.message} (e.g. {first.node})")
    return "; ".join(parts)


def trtexec_commands(
    models: Mapping[str, str | Path],
    imgsz: tuple[int, int],
    dynamic_batch: bool = False,
    max_batch: int = 8,
    trtexec: str = "/usr/src/tensorrt/bin/trtexec",
) -> str:
    """The trtexec.txt beside the models: commands that build FP16 and INT8 engines on a Jetson.

    models: {"fp32": path, "int8_trt": path, ...}. FP16 engines are built from
    the FP32 ONNX with --fp16 (TensorRT picks half kernels itself); INT8 from
    the explicit-quantization (QDQ, symmetric int8) model with --int8 --fp16,
    so the layers left in float (the head's tail) run in FP16, not FP32.
    """
    h, w = imgsz
    shapes = []
    if dynamic_batch:
        shapes = [f"--minShapes=images:1x3x{h}x{w}", f"--optShapes=images:1x3x{h}x{w}",
                  f"--maxShapes=images:{max_batch}x3x{h}x{w}"]
    lines = [
        "# TensorRT engines for a Jetson (JetPack 5/6). Run on the Jetson itself: engines are not portable",
        "# between GPUs or TensorRT versions. Add --useDLACore=0 --allowGPUFallback to use the DLA (Xavier NX / Orin).",
        "# Older TensorRT (< 8.4): replace --memPoolSize=workspace:1024 with --workspace=1024.",
        "",
    ]

    def cmd(onnx_path: str | Path, engine: str, flags: list[str]) -> str:
        parts = [trtexec, f"--onnx={Path(onnx_path).name}", f"--saveEngine={engine}", *flags,
                 "--memPoolSize=workspace:1024", *shapes]
        return " ".join(shlex.quote(p) for p in parts)

    if "fp32" in models:
        stem = Path(models["fp32"]).stem.removesuffix("_fp32")
        lines += ["# FP16 engine (from the FP32 model)", cmd(models["fp32"], f"{stem}_fp16.engine", ["--fp16"]), ""]
    if "int8_trt" in models:
        stem = Path(models["int8_trt"]).stem.removesuffix("_int8_trt")
        lines += [
            "# INT8 engine from the explicit-quantization (QDQ, symmetric int8) model; float layers run in FP16",
            cmd(models["int8_trt"], f"{stem}_int8.engine", ["--int8", "--fp16"]),
            "",
        ]
    if "fp32" in models:
        stem = Path(models["fp32"]).stem.removesuffix("_fp32")
        lines += ["# Measure an engine", f"{trtexec} --loadEngine={stem}_fp16.engine --iterations=500 --avgRuns=100", ""]
    return "\n".join(lines)
