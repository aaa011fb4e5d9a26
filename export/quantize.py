"""INT8 static post-training quantization with onnxruntime (QDQ format).

Pipeline: `quant_pre_process` (symbolic shape inference, `auto_merge` for a
dynamic batch) -> calibration ranges collected here, in chunks -> the
ranges handed to `quantize_static` through its calibration cache ->
QDQ model.

Why the ranges are collected here rather than inside `quantize_static`:

- memory: onnxruntime's calibrators keep every intermediate output of every
  image until the end; 300 images at 416x416 would need tens of GB. Feeding
  `collect_data` a chunk at a time folds each chunk into the running
  min/max or histogram and frees it;
- Entropy: `quantize_static` does not pass `num_bins` / `num_quantized_bins`
  on to the calibrator, whose defaults (128 / 128) leave exactly one
  threshold candidate, the full range: Entropy silently equals MinMax.
  Here the histogram has 512 bins and 128 quantized bins (193 candidates);
  the KL search itself (`entropy_range`) is a numpy version of the same
  TensorRT / MXNet algorithm (onnxruntime's is pure Python, ~30 s for this
  small net) and clips the threshold to the observed min/max, so a SiLU
  output's range is not (-t, t) with half an unsigned activation's codes
  spent on negatives that never occur.

Two targets: "cpu" (U8 asymmetric activations, S8 symmetric per-channel
weights: fuses fully into QLinearConv on onnxruntime's CPU provider, the
fastest here) and "tensorrt" (S8 symmetric activations, zero points 0, as
TensorRT's explicit quantization requires).

The head's prediction convolutions, sigmoids and decode arithmetic stay in
float (nodes_to_exclude, found by graph position in `graph.find_head_tail`).

Where a CPU INT8 model's time goes (onnxruntime's profiler, one thread, this
AVX2 EPYC, 2026-12-18): yolo-gs-synth 33.4 ms per frame, of which QLinearConv
55 %, its SiLUs 19 % (QLinearSigmoid 10.8 %, QLinearMul 8.3 %), the float
head's convolutions 9.5 % and SiLUs (fused to QuickGelu) 4.5 %;
yolo-gs-relu-synth 20.3 ms, QLinearConv 72 % (ReLU folds into its output
range). Leaving the body's SiLUs in float between DequantizeLinear and
QuantizeLinear is no way out: that is 1.7-2.1x the time of the QLinear pair
on the same tensors (measured on 32 x 208 x 208 to 96 x 26 x 26).
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np
import onnx

from edgegrasp.export.errors import ExportError
from edgegrasp.export.graph import HeadTail, find_head_tail, with_float_head

CALIB_METHODS = ("minmax", "percentile", "entropy")
TARGETS = ("cpu", "tensorrt")


@dataclass(frozen=True)
class CalibrationOptions:
    method: str = "minmax"
    percentile: float = 99.999
    #: histogram bins (entropy: 512 -> 193 threshold candidates; percentile: 2048)
    num_bins: int | None = None
    num_quantized_bins: int = 128
    #: images per collect_data call: bounds the calibrator's memory
    chunk: int = 8
    #: keep the whole detection head (stems, branches, predictors, decode) in float, not only its
    #: predictors and decode: measured on yolo-gs-synth, INT8 mAP@0.5:0.95 went from -4.0 to -0.6
    #: points of FP32 and latency did not suffer (the head is depthwise convs, which gain nothing
    #: from INT8 here, and its Q/DQ pairs cost time)
    float_head: bool = True
    #: the CPU target's weight range: 7 bits (the default) on x86 CPUs without VNNI, where onnxruntime's
    #: u8 x s8 kernels saturate (see `quantize`); 8 where they do not (x86 with VNNI, measured here), which then keep
    #: the full range (yolo-gs-tableware with box voting, AVX-512 VNNI EPYC: 0.2875 against 0.2841 mAP@0.5:0.95).
    #: TensorRT files always have 8-bit weights.
    cpu_weight_bits: int = 7

    def __post_init__(self) -> None:
        if self.method not in CALIB_METHODS:
            raise ExportError(f"calibration method must be one of {', '.join(CALIB_METHODS)}, got {self.method!r}")
        if self.cpu_weight_bits not in (7, 8):
            raise ExportError(f"CPU INT8 weight bits must be 7 or 8, got {self.cpu_weight_bits!r}")
        if not 0 < self.percentile <= 100:
            raise ExportError(f"calibration percentile must be in (0, 100], got {self.percentile}")

    def calibrator_options(self) -> dict[str, Any]:
        if self.method == "minmax":
            return {"symmetric": False}
        if self.method == "percentile":
            return {"num_bins": self.num_bins or 2048, "percentile": self.percentile, "symmetric": True}
        bins = self.num_bins or 512
        if bins < 2 * self.num_quantized_bins:
            raise ExportError(
                f"entropy calibration needs num_bins >= 2 x num_quantized_bins ({2 * self.num_quantized_bins}), got {bins}"
            )
        return {"num_bins": bins, "num_quantized_bins": self.num_quantized_bins, "symmetric": False}


@dataclass
class QuantizationInfo:
    method: str
    target: str
    images: int
    excluded: tuple[str, ...]
    quantize_nodes: int = 0
    dequantize_nodes: int = 0
    float_convs: tuple[str, ...] = ()
    warnings: list[str] = field(default_factory=list)
    weight_bits: int = 8

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "target": self.target,
            "images": self.images,
            "activations": "int8 symmetric" if self.target == "tensorrt" else "uint8 asymmetric",
            "weights": "int8 symmetric per-channel" + (", 7-bit range" if self.weight_bits == 7 else ""),
            "excluded_nodes": len(self.excluded),
            "float_convs": list(self.float_convs),
            "quantize_nodes": self.quantize_nodes,
            "dequantize_nodes": self.dequantize_nodes,
        }


def _ort_method(method: str):
    from onnxruntime.quantization import CalibrationMethod

    return {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile,
            "entropy": CalibrationMethod.Entropy}[method]


@contextlib.contextmanager
def _quiet():
    """onnxruntime's calibrators print per-tensor progress on stdout; keep --json output clean."""
    root = logging.getLogger()
    level = root.level
    root.setLevel(max(level, logging.ERROR))
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        root.setLevel(level)


def pre_process(model: onnx.ModelProto, out_path: Path, dynamic_batch: bool) -> onnx.ModelProto:
    """onnxruntime's quant_pre_process; `auto_merge` is needed for a dynamic batch (DESIGN.md)."""
    from onnxruntime.quantization.shape_inference import quant_pre_process

    src = out_path.with_name(out_path.stem + ".in.onnx")
    onnx.save(model, str(src))
    try:
        with _quiet():
            quant_pre_process(str(src), str(out_path), auto_merge=dynamic_batch)
    except Exception as e:
        raise ExportError(f"INT8: onnxruntime quant_pre_process failed: {str(e).strip().splitlines()[0][:300]}") from e
    return onnx.load(str(out_path))


def _robust_collector(calibrator):
    """onnxruntime's HistogramCollector, safe for near-constant tensors.

    np.histogram refuses 2048 bins over a range below float32 resolution
    ("Too many bins for data range"), which a nearly constant tensor (an
    untrained net's activations, a saturated branch) produces; such a
    tensor's samples get two sentinels at +-0.1 % of its magnitude so the
    histogram has a valid range. Other tensors are untouched.
    """
    from onnxruntime.quantization.calibrate import HistogramCollector

    class RobustHistogramCollector(HistogramCollector):
        def collect(self, name_to_arr):
            fixed = {}
            for name, value in name_to_arr.items():
                arr = np.asarray(value).ravel() if not isinstance(value, list) else np.concatenate(
                    [np.asarray(a).ravel() for a in value])
                if arr.size:
                    lo, hi = float(np.nanmin(arr)), float(np.nanmax(arr))
                    scale = max(abs(lo), abs(hi))
                    if hi - lo <= 1e-3 * scale:
                        d = 1e-3 * scale + 1e-12
                        arr = np.concatenate([arr, np.array([lo - d, hi + d], dtype=arr.dtype)])
                fixed[name] = arr
            return super().collect(fixed)

    return RobustHistogramCollector(
        method=calibrator.method, symmetric=calibrator.symmetric, num_bins=calibrator.num_bins,
        num_quantized_bins=calibrator.num_quantized_bins, percentile=calibrator.percentile,
        scenario=getattr(calibrator, "scenario", "same"),
    )


def collect_ranges(
    model_path: Path,
    batches: Callable[[], Iterator[np.ndarray]],
    options: CalibrationOptions,
    workdir: Path,
    input_name: str = "images",
    skip_tensors: Sequence[str] = (),
):
    """Calibration ranges (onnxruntime TensorsData) and the number of images seen.

    skip_tensors: tensors not to measure (the outputs of the float tail, which
    are not quantized).
    """
    from onnxruntime.quantization.calibrate import TensorData, TensorsData, create_calibrator

    with _quiet():
        calibrator = create_calibrator(
            Path(model_path),
            None,
            augmented_model_path=str(workdir / "augmented.onnx"),
            calibrate_method=_ort_method(options.method),
            extra_options=options.calibrator_options(),
        )
        skip = set(skip_tensors)
        if getattr(calibrator, "tensors_to_calibrate", None) is not None:  # histogram calibrators
            calibrator.tensors_to_calibrate = set(calibrator.tensors_to_calibrate) - skip
            calibrator.collector = _robust_collector(calibrator)
    seen = 0

    class _Chunk:
        def __init__(self, items):
            self.items = iter(items)

        def get_next(self):
            b = next(self.items, None)
            return None if b is None else {input_name: b}

    chunk: list[np.ndarray] = []
    with _quiet():
        for b in batches():
            chunk.append(b)
            seen += len(b)
            if sum(len(c) for c in chunk) >= options.chunk:
                calibrator.collect_data(_Chunk(chunk))
                chunk = []
        if chunk:
            calibrator.collect_data(_Chunk(chunk))
        if seen == 0:
            raise ExportError("INT8: no calibration image could be used")
        if options.method == "entropy":
            # onnxruntime's own KL search is pure Python (about 0.1 s per tensor and candidate set);
            # this one is the same TensorRT / MXNet algorithm with numpy segment sums.
            ranges = TensorsData(
                _ort_method("entropy"),
                {name: TensorData(**dict(zip(("lowest", "highest"),
                                             entropy_range(h[0], h[1], h[2], h[3], options.num_quantized_bins))))
                 for name, h in calibrator.collector.histogram_dict.items()},
            )
        else:
            ranges = calibrator.compute_data()
    # Only the ranges are needed from here on (the histograms would bloat the cache file).
    ranges = TensorsData(
        ranges.calibration_method,
        {name: TensorData(lowest=td.range_value[0], highest=td.range_value[1])
         for name, td in ranges.items() if name not in skip},
    )
    with contextlib.suppress(OSError):
        os.remove(workdir / "augmented.onnx")
    return ranges, seen


def entropy_range(hist: np.ndarray, edges: np.ndarray, lo: Any, hi: Any, num_quantized_bins: int = 128):
    """KL-optimal (TensorRT-style) clipping range of one tensor from its symmetric histogram.

    For each candidate width 2i+1 bins around zero (i from num_quantized_bins/2 to
    the half-width), the clipped distribution p (outliers folded into the end
    bins) is compared with q: the clipped bins merged into num_quantized_bins
    bins (the last takes the remainder) and spread back evenly over p's
    non-zero bins. Both are smoothed as onnxruntime does (zeros get 1e-4);
    the candidate with the smallest KL(p || q) wins, clipped to the observed
    [lo, hi]. All candidates are evaluated at once with numpy. Returns
    (lowest, highest) as float32 arrays.
    """
    dtype = np.float32
    hist = np.asarray(hist, dtype=np.float64)
    lo, hi = np.asarray(lo, dtype), np.asarray(hi, dtype)
    n = hist.size
    nq = int(num_quantized_bins)
    zero, half = n // 2, nq // 2
    if n < nq or zero < half or hist.sum() == 0:
        return lo, hi
    i = np.arange(half, zero + 1)
    start = zero - i
    end = np.minimum(zero + i + 1, n)
    length = end - start
    c = len(i)
    j = np.arange(n)[None, :]
    valid = j < length[:, None]
    sliced = np.where(valid, hist[np.clip(start[:, None] + j, 0, n - 1)], 0.0)
    cum = np.concatenate([[0.0], np.cumsum(hist)])
    rows = np.arange(c)
    p = sliced.copy()
    p[rows, 0] += cum[start]
    p[rows, length - 1] += cum[n] - cum[end]
    nz = valid & (p != 0)
    m = length // nq
    seg = np.minimum(j // m[:, None], nq - 1)
    key = (rows[:, None] * nq + seg)[valid]
    merged = np.bincount(key, weights=sliced[valid], minlength=c * nq).reshape(c, nq)
    counts = np.bincount(key, weights=nz[valid].astype(np.float64), minlength=c * nq).reshape(c, nq)
    per = np.divide(merged, counts, out=np.zeros_like(merged), where=counts > 0)
    q = np.take_along_axis(per, np.where(valid, seg, 0), axis=1) * nz
    eps = 1e-4

    def smooth(d):
        z = valid & (d == 0)
        nzn = length - z.sum(1)
        e1 = np.divide(eps * z.sum(1), nzn, out=np.zeros(c), where=nzn > 0)
        out = np.where(z, eps, d - e1[:, None] * (valid & ~z))
        out = np.where(valid, out, 0.0)
        return out / out.sum(1, keepdims=True), nzn > 0

    ps, okp = smooth(p)
    qs, okq = smooth(q)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(valid, ps * np.log(ps / qs), 0.0)
    kl = terms.sum(1)
    bad = ~okp | ~okq | ((qs <= 0) & valid).any(1) | ((ps <= 0) & valid).any(1) | ~np.isfinite(kl)
    kl[bad] = np.inf
    k = int(np.argmin(kl))
    t_lo, t_hi = dtype(edges[start[k]]), dtype(edges[end[k]])
    return np.asarray(max(t_lo, lo), dtype), np.asarray(min(t_hi, hi), dtype)


def quantize(
    pre_model_path: Path,
    ranges,
    tail: HeadTail,
    target: str,
    workdir: Path,
    cpu_weight_bits: int = 7,
) -> onnx.ModelProto:
    """QDQ-quantize `pre_model_path` with precomputed ranges, leaving `tail` in float."""
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.calibrate import save_tensors_data

    if target not in TARGETS:
        raise ExportError(f"INT8 target must be one of {TARGETS}, got {target!r}")
    cache = workdir / "ranges.json"
    if not cache.exists():
        save_tensors_data(ranges, cache)
    trt = target == "tensorrt"
    out = workdir / f"int8_{target}{'' if trt else cpu_weight_bits}.onnx"
    with _quiet():
        quantize_static(
            str(pre_model_path),
            str(out),
            calibration_data_reader=None,
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            # 7-bit weights on the CPU target: on x86 CPUs without VNNI (AVX2, AVX-512F) onnxruntime's
            # u8 x s8 kernels add pairs of products in int16 and saturate. Measured on an AVX2 EPYC,
            # yolo-gs-synth INT8 mAP@0.5:0.95 71.97 (full range) against 74.74 (FP32 75.38); the file
            # made on an AVX-512 VNNI Xeon had scored 75.24 there. TensorRT's S8S8 is not affected.
            reduce_range=not trt and cpu_weight_bits == 7,
            activation_type=QuantType.QInt8 if trt else QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=list(tail.nodes),
            calibrate_method=ranges.calibration_method,
            calibration_cache_path=str(cache),
            extra_options={
                "ActivationSymmetric": trt,
                "WeightSymmetric": True,
                "QDQKeepRemovableActivations": False,
                # TensorRT takes int8 Q/DQ only: biases stay float there (it folds them itself).
                "QuantizeBias": not trt,
            },
        )
    return onnx.load(str(out))


def check_float_tail(model: onnx.ModelProto, tail: HeadTail) -> list[str]:
    """Violations of 'the head tail stays float' in a quantized model (empty list: all good)."""
    nodes = {n.name: n for n in model.graph.node}
    producers = {o: n for n in model.graph.node for o in n.output}
    inits = {i.name: i for i in model.graph.initializer}
    problems = []
    for name in tail.pred_convs:
        n = nodes.get(name)
        if n is None:
            problems.append(f"prediction conv {name} is missing from the quantized graph")
            continue
        if n.op_type != "Conv":
            problems.append(f"prediction conv {name} became {n.op_type}")
            continue
        w = n.input[1]
        if w not in inits or inits[w].data_type not in (onnx.TensorProto.FLOAT, onnx.TensorProto.FLOAT16):
            p = producers.get(w)
            problems.append(f"prediction conv {name} reads quantized weights ({p.op_type if p else 'non-float'})")
    tail_outputs = {o for name in tail.nodes if name in nodes for o in nodes[name].output}
    for n in model.graph.node:
        if n.op_type == "QuantizeLinear" and n.input[0] in tail_outputs:
            problems.append(f"output of float node {producers[n.input[0]].name} is quantized")
    for name in tail.decode_nodes:
        if name not in nodes:
            problems.append(f"decode node {name} is missing from the quantized graph")
    return problems


def quantize_int8(
    model: onnx.ModelProto,
    batches: Callable[[], Iterator[np.ndarray]],
    *,
    options: CalibrationOptions = CalibrationOptions(),
    targets: Sequence[str] = ("cpu",),
    dynamic_batch: bool = False,
    num_classes: int | None = None,
    levels: int | None = None,
    log: Callable[[str], None] = lambda s: None,
) -> dict[str, tuple[onnx.ModelProto, QuantizationInfo]]:
    """FP32 model -> {target: (QDQ model, info)}; one calibration pass serves every target."""
    with tempfile.TemporaryDirectory(prefix="edgegrasp-int8-") as tmp:
        work = Path(tmp)
        pre_path = work / "pre.onnx"
        pre = pre_process(model, pre_path, dynamic_batch)
        tail = find_head_tail(pre, num_classes, levels)
        if options.float_head:
            tail = with_float_head(pre, tail)
        onnx.save(pre, str(pre_path))  # with the node names find_head_tail may have added
        log(f"INT8: calibrating ({options.method}) ...")
        nodes = {n.name: n for n in pre.graph.node}
        tail_outputs = [o for name in tail.nodes for o in nodes[name].output]
        ranges, seen = collect_ranges(pre_path, batches, options, work, skip_tensors=tail_outputs)
        out = {}
        for target in targets:
            q = quantize(pre_path, ranges, tail, target, work, options.cpu_weight_bits)
            problems = check_float_tail(q, tail)
            if problems:
                raise ExportError("INT8: the head's float tail was quantized: " + "; ".join(problems[:5]))
            counts = {t: sum(1 for n in q.graph.node if n.op_type == t) for t in ("QuantizeLinear", "DequantizeLinear")}
            if counts["QuantizeLinear"] == 0:
                raise ExportError("INT8: quantize_static produced no QuantizeLinear node")
            info = QuantizationInfo(
                method=options.method,
                target=target,
                images=seen,
                excluded=tail.nodes,
                quantize_nodes=counts["QuantizeLinear"],
                dequantize_nodes=counts["DequantizeLinear"],
                float_convs=tail.pred_convs,
                weight_bits=8 if target == "tensorrt" else options.cpu_weight_bits,
            )
            out[target] = (q, info)
        return out
