"""Checks after an export: FP32 ONNX against PyTorch, the other precisions against FP32, mAP, latency.

- `compare_with_torch`: decoded outputs on real (or generated) images;
  passes when |onnx - torch| <= tol * max(1, |torch|) everywhere (absolute
  for probabilities and small values, relative for box pixels).
- `evaluate_model`: mAP through the runtime `Detector` (conf 0.001, IoU 0.6,
  the usual mAP setting) and `edgegrasp.evaluation.evaluate`, the evaluator
  behind `edgegrasp eval`. The TensorRT QDQ file is scored as written, its
  quantization simulated in float (`Detector(simulate_qdq=True)`): through
  onnxruntime's int8 kernels it saturates on CPUs without VNNI, where
  yolo-gs-relu-synth's (run 3's file, on an AVX2 EPYC) scored 0.525 against 0.754 simulated.
- `benchmark`: onnxruntime CPU latency with the runtime's session options
  (threads, no spinning between runs), warm-up, then precisions interleaved
  run by run so that load from other processes hits them all alike; the
  median is reported.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from edgegrasp.export.calibration import CalibrationSet, load_bgr, preprocess_image, synthetic_images
from edgegrasp.export.errors import ExportError
from edgegrasp.runtime.nms import MAP_CONF, MAP_IOU

# Relative to max(1, |ref|): float noise through ~100 layers, not export bugs (those are O(1) wrong).
# 1e-4 held on the AVX-512 Xeon the models were first shipped from; on an AVX2 EPYC the same
# yolo-gs-relu-synth export differed from PyTorch by 3.1e-3 at |ref| ~ 27 (1.14x that bound).
TOLERANCE = 3e-4


@dataclass
class Comparison:
    max_abs: float
    #: max over elements of |d| / (tol * max(1, |ref|)); <= 1 passes
    worst: float
    images: int
    tol: float

    @property
    def ok(self) -> bool:
        return bool(self.worst <= 1.0)

    def to_dict(self) -> dict:
        return {"ok": self.ok, "max_abs_diff": float(self.max_abs), "worst_ratio": float(self.worst),
                "images": self.images, "tolerance": f"|d| <= {self.tol:g} * max(1, |ref|)"}


def verification_inputs(imgsz: tuple[int, int], cset: CalibrationSet | None, n: int = 4) -> np.ndarray:
    """[n, 3, H, W] float32 preprocessed like the runtime: calibration images, else generated scenes."""
    chws = []
    if cset is not None:
        for p in cset.images:
            try:
                chws.append(preprocess_image(load_bgr(p), imgsz))
            except ExportError:
                continue
            if len(chws) == n:
                break
    for img in synthetic_images(n - len(chws), imgsz):
        chws.append(preprocess_image(img, imgsz))
    return np.stack(chws).astype(np.float32)


def _session(path: str | os.PathLike, threads: int = 1):
    from edgegrasp.runtime.detector import session_options
    from edgegrasp.runtime.model_info import create_session

    return create_session(path, session_options(threads))


def run_onnx(path_or_session: Any, x: np.ndarray, dynamic_batch: bool | None = None) -> np.ndarray:
    """Predictions for a batch (one onnxruntime thread); a fixed-batch model is run image by image."""
    sess = path_or_session if hasattr(path_or_session, "run") else _session(path_or_session)
    inp = sess.get_inputs()[0]
    fixed = isinstance(inp.shape[0], int) if dynamic_batch is None else not dynamic_batch
    if fixed and len(x) > 1:
        return np.concatenate([sess.run(None, {inp.name: x[i : i + 1]})[0] for i in range(len(x))])
    return sess.run(None, {inp.name: x})[0]


def run_torch(model, x: np.ndarray) -> np.ndarray:
    import torch

    from edgegrasp.export.exporter import torch_threads

    with torch.no_grad(), torch_threads(1):
        return model.eval()(torch.from_numpy(x)).numpy()


def compare(ref: np.ndarray, out: np.ndarray, tol: float = TOLERANCE) -> Comparison:
    if ref.shape != out.shape:
        raise ExportError(f"output shape {list(out.shape)} differs from the reference {list(ref.shape)}")
    d = np.abs(out.astype(np.float64) - ref.astype(np.float64))
    worst = float((d / (tol * np.maximum(1.0, np.abs(ref)))).max()) if d.size else 0.0
    return Comparison(float(d.max()) if d.size else 0.0, worst, len(ref), tol)


def compare_with_torch(model, onnx_path: str | os.PathLike, x: np.ndarray, tol: float = TOLERANCE) -> Comparison:
    return compare(run_torch(model, x), run_onnx(onnx_path, x), tol)


def output_drift(ref: np.ndarray, out: np.ndarray) -> dict:
    """How far a reduced-precision model's predictions are from FP32's (informational)."""
    box = np.abs(out[..., :4] - ref[..., :4]) / np.maximum(1.0, np.abs(ref[..., :4]))
    score_ref = ref[..., 4:5] * ref[..., 5:]
    score = out[..., 4:5] * out[..., 5:]
    return {"box_rel_max": float(box.max()), "box_rel_mean": float(box.mean()),
            "score_abs_max": float(np.abs(score - score_ref).max()), "score_abs_mean": float(np.abs(score - score_ref).mean())}


# -- accuracy -------------------------------------------------------------------------------------


def evaluate_model(model_path: str | os.PathLike, val: str | os.PathLike | None = None, threads: int = 2,
                   conf: float = MAP_CONF, iou: float = MAP_IOU, dataset: Any = None, simulate_qdq: bool = False) -> dict:
    """EvalResult.to_dict() ('map50_95', 'map50', per class ...) of an exported model on a split (default val).

    The same path as `edgegrasp eval MODEL.onnx` (with `--simulate-qdq` when simulate_qdq):
    runtime.evaluate.evaluate_onnx (the runtime's Detector: letterbox, multi-label NMS at conf 0.001 /
    IoU 0.6) and edgegrasp.evaluation.
    """
    from edgegrasp.runtime.evaluate import NameMismatchError, evaluate_onnx

    if dataset is None:
        dataset = load_val(val)
    try:
        result, _ = evaluate_onnx(model_path, dataset, conf=conf, iou=iou, threads=threads, simulate_qdq=simulate_qdq)
    except NameMismatchError as e:
        raise ExportError(str(e)) from None
    return result.to_dict()


def load_val(val: str | os.PathLike):
    from edgegrasp.datasets import load_dataset
    from edgegrasp.export.calibration import _split_spec

    path, split = _split_spec(os.fspath(val))
    try:
        ds = load_dataset(path, split or "val")
    except Exception as e:
        raise ExportError(f"--val {val}: {e}") from None
    if not ds.samples:
        raise ExportError(f"--val {val}: no images in split {split or 'val'}")
    return ds


# -- latency --------------------------------------------------------------------------------------


def benchmark(
    models: Mapping[str, str | os.PathLike],
    x: np.ndarray,
    threads: int = 2,
    warmup: int = 10,
    min_runs: int = 30,
    max_runs: int = 1000,
    seconds: float = 8.0,
) -> dict[str, dict]:
    """{key: {"ms": median, "p90_ms", "runs"}} for one image; models interleaved run by run."""
    sessions = {k: _session(p, threads) for k, p in models.items()}
    names = {k: s.get_inputs()[0].name for k, s in sessions.items()}
    x = x[:1]
    for _ in range(warmup):
        for k, s in sessions.items():
            s.run(None, {names[k]: x})
    t = time.perf_counter()
    for k, s in sessions.items():
        s.run(None, {names[k]: x})
    per_round = max(time.perf_counter() - t, 1e-4)
    runs = int(min(max_runs, max(min_runs, seconds / per_round)))
    times: dict[str, list[float]] = {k: [] for k in sessions}
    for _ in range(runs):
        for k, s in sessions.items():
            t = time.perf_counter()
            s.run(None, {names[k]: x})
            times[k].append((time.perf_counter() - t) * 1e3)
    return {k: {"ms": float(np.median(v)), "p90_ms": float(np.percentile(v, 90)), "runs": len(v)} for k, v in times.items()}


# -- all of it, for export_all --------------------------------------------------------------------


def run_verification(report, src, paths: Mapping[str, Path], cset: CalibrationSet | None, *, val=None,
                     threads: int = 2, bench_seconds: float = 8.0, log: Callable[[str], None] = lambda s: None) -> None:
    """Fill report.verify, report.rows and report.benchmark (see module docstring)."""
    from edgegrasp.export.report import Row

    size = tuple(report.imgsz)
    x = verification_inputs(size, cset)
    model = src.ckpt.build()
    ref = run_torch(model, x)
    fp32 = run_onnx(paths["fp32"], x)
    cmp = compare(ref, fp32)
    verify: dict[str, Any] = {"fp32_vs_torch": cmp.to_dict()}
    if report.dynamic_batch:
        sess = _session(paths["fp32"])
        batched = sess.run(None, {"images": x[:3]})[0]
        verify["fp32_batch3_vs_torch"] = compare(ref[:3], batched).to_dict()
    log(f"verify: FP32 ONNX vs PyTorch on {len(x)} images: max |d| = {cmp.max_abs:.2e} ({'ok' if cmp.ok else 'FAILED'})")
    for key in paths:
        if key != "fp32":
            verify[f"{key}_vs_fp32"] = output_drift(fp32, run_onnx(paths[key], x))
    report.verify = verify

    maps: dict[str, dict] = {}
    if val is not None:
        try:
            dataset = load_val(val)
        except ImportError as e:
            report.warnings.append(f"mAP not measured: {e}")
            dataset = None
        if dataset is not None:
            for key, p in paths.items():
                log(f"eval: {key} on {val} ({len(dataset.samples)} images) ...")
                # The TensorRT file is scored with its quantization simulated in float: onnxruntime's
                # int8 kernels saturate on CPUs without VNNI, which TensorRT's do not.
                maps[key] = evaluate_model(p, val, threads, dataset=dataset, simulate_qdq=key == "int8_trt")
            report.accuracy = {k: {"map50_95": v["map50_95"], "map50": v["map50"]} for k, v in maps.items()}
    # The TensorRT QDQ model (S8 activations) is not meant for onnxruntime's CPU provider, where it
    # runs 3-5x slower than the U8 model: it is scored for accuracy but not timed.
    timed = {k: p for k, p in paths.items() if k != "int8_trt"}
    log(f"latency: onnxruntime CPU, {threads} threads, {', '.join(timed)} interleaved ...")
    bench = benchmark(timed, x, threads=threads, seconds=bench_seconds)
    report.benchmark = {"threads": threads, "provider": "CPUExecutionProvider", "input": [1, 3, *size],
                        "stat": "median", **{k: v for k, v in bench.items()}}
    for f in report.files:
        b = bench.get(f.key, {})
        m = maps.get(f.key, {})
        note = ""
        if f.key == "fp16":
            note = "CPU: fp32 compute + casts (for GPU/Jetson)"
        elif f.key == "int8_trt":
            note = "TensorRT QDQ model (S8 act.): quantization simulated in float, not timed"
        report.rows.append(Row(
            key=f.key, size_mb=f.size_mb, map50_95=m.get("map50_95"), map50=m.get("map50"),
            ms=b.get("ms"), fps=1e3 / b["ms"] if b.get("ms") else None, note=note,
        ))
