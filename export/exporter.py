"""Checkpoint -> ONNX: one entry point, one function per precision (in the style of Ultralytics' exporter).

    export_onnx(ckpt_or_path, out_path, precision="fp32" | "fp16" | "int8", ...) -> Path
    export_all(weights, out_dir, precisions=("fp32", "fp16", "int8"), ...) -> ExportReport

`export_fp32`, `export_fp16` and `export_int8` build ONNX models in memory;
`save_model` writes one atomically (a temporary file beside the target,
renamed into place), so a killed export never leaves a truncated model at
the final path.

FP32 uses the TorchScript-based exporter (`dynamo=False`) by default: on
this machine it exports yolo-gs in about 1 s against about 13 s for the
dynamo exporter, which also needs onnxscript (not a dependency of
edgegrasp) and is invalid at opset 17. The two graphs run equally fast
after onnxruntime's optimisations. `exporter="dynamo"` is available where
onnxscript is installed (opset >= 18, one file via external_data=False).
After onnxslim, the GSConv channel shuffles are folded into the conv weights
(`export.channel_shuffle`: exact, and every later precision inherits it).
"""

from __future__ import annotations

import contextlib
import copy
import io
import os
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import onnx

from edgegrasp.export.calibration import (
    RECOMMENDED_IMAGES,
    CalibrationSet,
    calibration_set,
    iter_batches,
)
from edgegrasp.export.channel_shuffle import fold_channel_shuffles
from edgegrasp.export.errors import ExportError
from edgegrasp.export.graph import check_model, ensure_node_names, find_head_tail, topological_sort
from edgegrasp.export.metadata import PRECISIONS, contract_metadata, get_metadata, set_metadata, with_precision
from edgegrasp.export.quantize import CalibrationOptions, QuantizationInfo, quantize_int8
from edgegrasp.fileio import atomic_path

EXPORTERS = ("torchscript", "dynamo")
DEFAULT_OPSET = 18
Log = Callable[[str], None]


def _nolog(msg: str) -> None:
    pass


# -- inputs ---------------------------------------------------------------------------------------


@dataclass
class Source:
    """A loaded checkpoint and the hash of its file."""

    ckpt: Any  # edgegrasp.model_zoo.checkpoint.Checkpoint
    sha256: str
    path: Path | None

    @property
    def stem(self) -> str:
        return self.path.stem if self.path else self.ckpt.model


def load_source(ckpt_or_path: Any) -> Source:
    """A Checkpoint or a checkpoint path -> Source; ExportError naming the file when it is unusable."""
    from edgegrasp.model_zoo.checkpoint import Checkpoint, CheckpointError, file_sha256, load_checkpoint

    if isinstance(ckpt_or_path, Source):
        return ckpt_or_path
    if isinstance(ckpt_or_path, Checkpoint):
        p = ckpt_or_path.path
        sha = file_sha256(p) if p is not None and Path(p).is_file() else ""
        return Source(ckpt_or_path, sha, Path(p) if p else None)
    path = Path(ckpt_or_path)
    try:
        ckpt = load_checkpoint(path)
    except CheckpointError as e:
        raise ExportError(str(e)) from None
    return Source(ckpt, file_sha256(path), path)


def parse_imgsz(value: Any, default: Sequence[int] | None = None) -> tuple[int, int]:
    """None -> default; 416 / "416" -> (416, 416); "320x640" / (320, 640) -> (H, W); multiples of 32."""
    if value is None or value == "":
        if default is None:
            raise ExportError("no image size given and the checkpoint records none")
        value = tuple(default)
    if isinstance(value, str):
        try:
            parts = [int(p) for p in value.lower().replace(",", "x").split("x")]
        except ValueError:
            raise ExportError(f"image size {value!r} is not N or HxW") from None
    elif isinstance(value, (int, np.integer)):
        parts = [int(value)]
    else:
        parts = [int(v) for v in value]
    if len(parts) == 1:
        parts *= 2
    if len(parts) != 2 or any(p <= 0 or p % 32 for p in parts):
        raise ExportError(f"image size {value!r} must be N or HxW with positive multiples of 32")
    return parts[0], parts[1]


def _build(src: Source):
    try:
        return src.ckpt.build()
    except Exception as e:  # state_dict / config mismatch
        where = src.path or src.ckpt.model
        raise ExportError(f"{where}: checkpoint weights do not fit model {src.ckpt.model!r}: {str(e).splitlines()[0][:300]}") from None


def default_calib(src: Source) -> str | None:
    """The training split recorded in the checkpoint (train_args.data), if any."""
    args = src.ckpt.extra.get("train_args") or {}
    data = args.get("data") if isinstance(args, dict) else None
    if not data:
        return None
    p = Path(str(data))
    if not p.is_absolute() and src.path is not None and not p.exists():
        p = src.path.parent / p
    return f"{p}:train"


# -- FP32 -----------------------------------------------------------------------------------------


@contextlib.contextmanager
def torch_threads(n: int = 1):
    """Run torch with n intra-op threads (restored after). The export's torch work is one trace and a
    few forward passes; with the cores shared (a training run beside it) torch's default OpenMP
    threads spin against the other processes and the same work took 10-50x longer here."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def _torch_export(model, imgsz: tuple[int, int], dynamic_batch: bool, opset: int, exporter: str, path: Path) -> None:
    with torch_threads(1):
        _torch_export_impl(model, imgsz, dynamic_batch, opset, exporter, path)


def _torch_export_impl(model, imgsz: tuple[int, int], dynamic_batch: bool, opset: int, exporter: str, path: Path) -> None:
    import torch

    x = torch.zeros(1, 3, *imgsz)
    if exporter == "dynamo":
        try:
            import onnxscript  # noqa: F401
        except ImportError:
            raise ExportError("exporter 'dynamo' needs the onnxscript package (pip install onnxscript)") from None
        kw: dict[str, Any] = {}
        if dynamic_batch:
            kw["dynamic_shapes"] = ({0: torch.export.Dim("batch", min=1, max=1024)},)
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                model, (x,), str(path), dynamo=True, external_data=False, opset_version=opset,
                input_names=["images"], output_names=["predictions"], verbose=False, **kw,
            )
        return
    axes = {"images": {0: "batch"}, "predictions": {0: "batch"}} if dynamic_batch else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model, (x,), str(path), dynamo=False, opset_version=opset, do_constant_folding=True,
            input_names=["images"], output_names=["predictions"], dynamic_axes=axes,
        )


def _simplify(model: onnx.ModelProto, log: Log) -> onnx.ModelProto:
    """onnxslim where it helps (fewer nodes); the unsimplified graph otherwise."""
    try:
        import onnxslim
    except ImportError:
        log("onnxslim not installed: graph left unsimplified")
        return model
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            slim = onnxslim.slim(copy.deepcopy(model))
    except Exception as e:  # a simplifier bug must not break the export
        log(f"onnxslim failed ({type(e).__name__}: {str(e)[:200]}): graph left unsimplified")
        return model
    if slim is None or len(slim.graph.node) > len(model.graph.node):
        return model
    return slim


def export_fp32(
    ckpt_or_path: Any,
    imgsz: Any = None,
    dynamic_batch: bool = False,
    opset: int = DEFAULT_OPSET,
    exporter: str = "torchscript",
    simplify: bool = True,
    fold_shuffles: bool = True,
    log: Log = _nolog,
) -> onnx.ModelProto:
    """FP32 ONNX model (in memory) with the contract's input/output names and metadata.

    `fold_shuffles`: fold the GSConv channel shuffles into the conv weights
    (`export.channel_shuffle`; exact, and faster: False only to measure that).
    """
    src = load_source(ckpt_or_path)
    size = parse_imgsz(imgsz, src.ckpt.imgsz)
    if exporter not in EXPORTERS:
        raise ExportError(f"exporter must be one of {', '.join(EXPORTERS)}, got {exporter!r}")
    if exporter == "dynamo" and opset < 18:
        raise ExportError(f"opset {opset}: the dynamo exporter writes invalid models below opset 18")
    if not 13 <= opset <= 21:
        raise ExportError(f"opset {opset}: supported opsets are 13 to 21 (per-channel Q/DQ needs 13)")
    model = _build(src)
    with tempfile.TemporaryDirectory(prefix="edgegrasp-fp32-") as tmp:
        path = Path(tmp) / "model.onnx"
        try:
            _torch_export(model, size, dynamic_batch, opset, exporter, path)
        except ExportError:
            raise
        except Exception as e:
            raise ExportError(f"torch.onnx.export ({exporter}) failed: {type(e).__name__}: {str(e).splitlines()[0][:300]}") from e
        onnx_model = onnx.load(str(path))  # pulls in external data, should an exporter have written any
    if simplify:
        onnx_model = _simplify(onnx_model, log)
    onnx_model, folded = fold_channel_shuffles(onnx_model) if fold_shuffles else (onnx_model, 0)
    if folded:
        log(f"FP32: {folded} channel shuffles folded into the conv weights")
    ensure_node_names(onnx_model)
    ck = src.ckpt
    meta = contract_metadata(
        names=ck.names, shapes=ck.shapes, imgsz=size, strides=list(model.strides), precision="fp32",
        model=ck.model, source_sha256=src.sha256, dynamic_batch=dynamic_batch,
        extra={"exporter": f"torch {_torch_version()} {exporter}", "opset": str(opset), "folded_shuffles": str(folded)},
    )
    set_metadata(onnx_model, meta)
    onnx_model.doc_string = f"edgegrasp {ck.model} {size[0]}x{size[1]} fp32"
    check_model(onnx_model, "FP32 model")
    return onnx_model


def _torch_version() -> str:
    import torch

    return torch.__version__.split("+")[0]


# -- FP16 -----------------------------------------------------------------------------------------


def export_fp16(fp32: onnx.ModelProto, log: Log = _nolog) -> onnx.ModelProto:
    """Half-precision weights and compute, float32 input and output (keep_io_types).

    The decode arithmetic after the prediction convs stays float32: box
    centres up to the input size would get 0.25 px steps in half precision and
    exp() of a large logit overflows it. On onnxruntime's CPU provider the
    model runs as float32 compute with Cast nodes (no speed-up): FP16 is
    for GPU / Jetson targets.
    """
    try:
        from onnxruntime.transformers.float16 import convert_float_to_float16
    except ImportError as e:  # part of every onnxruntime wheel; guard for stripped installs
        raise ExportError(f"FP16 needs onnxruntime.transformers.float16 ({e})") from None
    model = copy.deepcopy(fp32)
    meta = get_metadata(model)
    names = meta.get("names")
    num_classes = len(__import__("json").loads(names)) if names else None
    levels = len(__import__("json").loads(meta["strides"])) if "strides" in meta else None
    tail = find_head_tail(model, num_classes, levels)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        half = convert_float_to_float16(model, keep_io_types=True, node_block_list=list(tail.decode_nodes))
    topological_sort(half)
    set_metadata(half, with_precision(meta, "fp16", {"fp16_float32_nodes": str(len(tail.decode_nodes))}))
    half.doc_string = fp32.doc_string.replace("fp32", "fp16")
    check_model(half, "FP16 model")
    return half


# -- INT8 -----------------------------------------------------------------------------------------


def export_int8(
    fp32: onnx.ModelProto,
    calib: CalibrationSet,
    *,
    method: str = "minmax",
    calib_batch: int = 1,
    targets: Sequence[str] = ("cpu",),
    options: CalibrationOptions | None = None,
    log: Log = _nolog,
) -> dict[str, tuple[onnx.ModelProto, QuantizationInfo]]:
    """Static PTQ (QDQ) of the FP32 model: {"cpu": (model, info), "tensorrt": (model, info)}.

    cpu: U8 activations / S8 per-channel weights (the fastest on onnxruntime CPU);
    tensorrt: S8 symmetric activations, as TensorRT's explicit quantization requires.
    """
    import json

    meta = get_metadata(fp32)
    imgsz = tuple(json.loads(meta["imgsz"]))
    dynamic = meta.get("dynamic_batch") == "true"
    if calib_batch < 1:
        raise ExportError(f"calibration batch size must be >= 1, got {calib_batch}")
    if calib_batch > 1 and not dynamic:
        raise ExportError(f"calibration batch size {calib_batch} needs a dynamic-batch model (--dynamic-batch)")
    if len(calib) < calib_batch:
        raise ExportError(f"calibration source {calib.source}: {len(calib)} image(s), fewer than the batch size {calib_batch}")
    options = options or CalibrationOptions(method=method)
    names = json.loads(meta["names"])
    levels = len(json.loads(meta.get("strides", "[8, 16, 32]")))
    results = quantize_int8(
        fp32,
        lambda: iter_batches(calib.images, imgsz, calib_batch, on_skip=log),
        options=options,
        targets=targets,
        dynamic_batch=dynamic,
        num_classes=len(names),
        levels=levels,
        log=log,
    )
    out = {}
    for target, (q, info) in results.items():
        extra = {"quantization": info.to_dict() | {"calibration_source": calib.source}}
        set_metadata(q, with_precision(meta, "int8", extra))
        q.doc_string = fp32.doc_string.replace("fp32", f"int8 ({target})")
        check_model(q, f"INT8 model ({target})")
        out[target] = (q, info)
    return out


# -- writing --------------------------------------------------------------------------------------


def check_output_dir(out_dir: str | os.PathLike) -> Path:
    """Create out_dir and prove it is writable (a probe file); ExportError naming it otherwise."""
    d = Path(out_dir)
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=d, prefix=".edgegrasp-probe-"):
            pass
    except OSError as e:
        raise ExportError(f"output folder {d} is not writable: {e.strerror or e}") from None
    return d


def save_model(model: onnx.ModelProto, path: str | os.PathLike) -> Path:
    """One self-contained .onnx file, written atomically."""
    path = Path(path)
    check_output_dir(path.parent)
    if model.ByteSize() > 2_000_000_000:
        raise ExportError(f"{path}: model over 2 GB cannot be one self-contained ONNX file")
    with atomic_path(path) as tmp:
        onnx.save_model(model, str(tmp), save_as_external_data=False)
    return path


def export_onnx(
    ckpt_or_path: Any,
    out_path: str | os.PathLike,
    precision: str = "fp32",
    imgsz: Any = None,
    dynamic_batch: bool = False,
    opset: int = DEFAULT_OPSET,
    calib: str | os.PathLike | CalibrationSet | None = None,
    calib_images: int = RECOMMENDED_IMAGES,
    calib_method: str = "minmax",
    calib_batch: int = 1,
    int8_target: str = "cpu",
    exporter: str = "torchscript",
    simplify: bool = True,
    cpu_weight_bits: int = 7,
    log: Log = _nolog,
) -> Path:
    """Export one precision to `out_path` (atomically) and return the path."""
    if precision not in PRECISIONS:
        raise ExportError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    out_path = Path(out_path)
    check_output_dir(out_path.parent)
    src = load_source(ckpt_or_path)
    cset = None
    if precision == "int8":
        cset = _calibration(src, calib, calib_images, calib_batch, log)
    fp32 = export_fp32(src, imgsz, dynamic_batch, opset, exporter, simplify, log)
    if precision == "fp32":
        model = fp32
    elif precision == "fp16":
        model = export_fp16(fp32, log)
    else:
        options = CalibrationOptions(method=calib_method, cpu_weight_bits=cpu_weight_bits)
        model = export_int8(fp32, cset, calib_batch=calib_batch, targets=(int8_target,), options=options,
                            log=log)[int8_target][0]
    return save_model(model, out_path)


def _calibration(src: Source, calib, n: int, batch: int, log: Log) -> CalibrationSet:
    if isinstance(calib, CalibrationSet):
        return calib
    spec = calib if calib is not None else default_calib(src)
    if spec is None:
        raise ExportError(
            "INT8 needs calibration images: pass --calib (a folder of images or a data.yaml[:split]); "
            f"{src.path or 'the checkpoint'} records no training data"
        )
    if n < 1:
        raise ExportError(f"calibration image count must be >= 1, got {n}")
    cset = calibration_set(spec, n, batch)
    if len(cset) < RECOMMENDED_IMAGES:
        log(f"warning: {len(cset)} calibration image(s) from {cset.source}; {RECOMMENDED_IMAGES} or more give stabler INT8 ranges")
    return cset


# -- everything at once ---------------------------------------------------------------------------


def export_all(
    weights: Any,
    out_dir: str | os.PathLike,
    precisions: Sequence[str] = PRECISIONS,
    imgsz: Any = None,
    dynamic_batch: bool = False,
    opset: int = DEFAULT_OPSET,
    calib: str | os.PathLike | None = None,
    calib_images: int = RECOMMENDED_IMAGES,
    calib_method: str = "minmax",
    calib_batch: int = 1,
    tensorrt: bool = True,
    verify: bool = True,
    val: str | os.PathLike | None = None,
    threads: int = 2,
    bench_seconds: float = 8.0,
    max_map_drop: float | None = None,
    exporter: str = "torchscript",
    simplify: bool = True,
    cpu_weight_bits: int = 7,
    log: Log = _nolog,
):
    """Export every precision asked for into out_dir, check, verify and benchmark them.

    cpu_weight_bits: the CPU INT8 file's weight range (`CalibrationOptions.cpu_weight_bits`).

    max_map_drop (mAP points, e.g. 1.0): with val, fail (VerificationError, after the
    files and export.json are written) when a reduced precision's mAP@0.5:0.95 or
    mAP@0.5 falls more than this below FP32's.

    Files: <stem>_fp32.onnx (always: the reference the others are made from), <stem>_fp16.onnx, <stem>_int8.onnx (onnxruntime CPU),
    <stem>_int8_trt.onnx (TensorRT explicit quantization, with tensorrt=True),
    trtexec.txt and export.json (the report). Returns the ExportReport.
    """
    from edgegrasp.export.report import ExportReport, ModelFile
    from edgegrasp.export.tensorrt import check_tensorrt, summarize, trtexec_commands

    precisions = list(dict.fromkeys(precisions))
    bad = [p for p in precisions if p not in PRECISIONS]
    if bad or not precisions:
        raise ExportError(f"precision must be a comma list of {', '.join(PRECISIONS)}, got {','.join(precisions) or 'nothing'}")
    # checked before any export work (CalibrationOptions validates the method and the weight bits)
    int8_options = CalibrationOptions(method=calib_method, cpu_weight_bits=cpu_weight_bits) if "int8" in precisions else None
    if max_map_drop is not None and (val is None or not verify):
        raise ExportError("max_map_drop (--max-map-drop) needs val data (--val) and verification (--verify)")
    out = check_output_dir(out_dir)
    src = load_source(weights)
    size = parse_imgsz(imgsz, src.ckpt.imgsz)
    cset = _calibration(src, calib, calib_images, calib_batch, log) if "int8" in precisions else None
    report = ExportReport(
        weights=str(src.path) if src.path else src.ckpt.model, model=src.ckpt.model, imgsz=size,
        dynamic_batch=dynamic_batch, opset=opset, exporter=exporter, out_dir=str(out),
    )
    if cset is not None:
        report.calibration = {"source": cset.source, "images": len(cset), "available": cset.available,
                              "method": calib_method, "batch": calib_batch}
        if len(cset) < RECOMMENDED_IMAGES:
            report.warnings.append(f"only {len(cset)} calibration images (< {RECOMMENDED_IMAGES})")
    stem = src.stem
    models: dict[str, onnx.ModelProto] = {}

    t0 = time.perf_counter()
    log(f"FP32: exporting {src.ckpt.model} at {size[0]}x{size[1]} (opset {opset}, {exporter}) ...")
    fp32 = export_fp32(src, size, dynamic_batch, opset, exporter, simplify, log)
    fp32_s = time.perf_counter() - t0
    models["fp32"] = fp32
    times = {"fp32": fp32_s}
    if "fp16" in precisions:
        t = time.perf_counter()
        log("FP16: converting ...")
        models["fp16"] = export_fp16(fp32, log)
        times["fp16"] = time.perf_counter() - t
    if "int8" in precisions:
        t = time.perf_counter()
        targets = ("cpu", "tensorrt") if tensorrt else ("cpu",)
        log(f"INT8: {len(cset)} calibration images from {cset.source}, {calib_method}, QDQ U8/S8 per-channel ...")
        q = export_int8(fp32, cset, calib_batch=calib_batch, targets=targets, options=int8_options, log=log)
        times["int8"] = time.perf_counter() - t
        models["int8"] = q["cpu"][0]
        report.quantization = q["cpu"][1].to_dict()
        if "tensorrt" in q:
            models["int8_trt"] = q["tensorrt"][0]

    paths: dict[str, Path] = {}
    for key, m in models.items():
        paths[key] = save_model(m, out / f"{stem}_{key}.onnx")
        trt = check_tensorrt(m)
        verdict = summarize(trt)
        if trt and key == "int8":
            verdict = "not for TensorRT (uint8 / int32 Q/DQ: onnxruntime CPU model" + (
                f"; use {stem}_int8_trt.onnx" if tensorrt else "; export with --tensorrt for a TensorRT model") + "): " + verdict
        report.files.append(ModelFile(
            key=key, precision=key.split("_")[0], path=str(paths[key]),
            size_mb=paths[key].stat().st_size / 1e6, export_s=times.get(key.split("_")[0], 0.0),
            tensorrt=verdict, tensorrt_issues=[i.to_dict() for i in trt],
        ))
        log(f"wrote {paths[key]} ({paths[key].stat().st_size / 1e6:.2f} MB); TensorRT check: {verdict[:200]}")
    if tensorrt:
        from edgegrasp.fileio import atomic_write_text

        trt_models = {k: v for k, v in paths.items() if k in ("fp32", "int8_trt")}
        txt = out / "trtexec.txt"
        atomic_write_text(txt, trtexec_commands(trt_models, size, dynamic_batch))
        report.trtexec = str(txt)
    if "fp16" in paths:
        report.notes.append(
            "FP16 on onnxruntime's CPU provider runs as FP32 compute with Cast nodes: no faster than FP32 here; "
            "it is meant for GPU / Jetson (TensorRT) targets"
        )

    if verify:
        from edgegrasp.export.verify import run_verification

        run_verification(report, src, paths, cset, val=val, threads=threads, bench_seconds=bench_seconds, log=log)
        if max_map_drop is not None and report.accuracy:
            report.accuracy_check = accuracy_check(report.accuracy, max_map_drop)
    from edgegrasp.fileio import atomic_write_text
    import json

    atomic_write_text(out / "export.json", json.dumps(report.to_dict(), indent=2) + "\n")
    from edgegrasp.export.errors import VerificationError

    failed = [k for k, v in (report.verify or {}).items() if isinstance(v, dict) and v.get("ok") is False]
    if failed:
        raise VerificationError(f"{', '.join(failed)}: exported model differs from PyTorch ({report.verify[failed[0]]})", report)
    if report.accuracy_check and not report.accuracy_check["ok"]:
        bad = [f"{k} {m} {d['fp32']:.4f} -> {d[k]:.4f} (-{d['drop_points']:.2f} points)"
               for k, ms in report.accuracy_check["precisions"].items() for m, d in ms.items() if not d["ok"]]
        raise VerificationError(f"mAP drop over {max_map_drop} points: " + "; ".join(bad), report)
    return report


def accuracy_check(accuracy: dict, limit_points: float) -> dict:
    """Each reduced precision's mAP drop from FP32, in points (100 x), against the limit."""
    ref = accuracy.get("fp32")
    out: dict[str, Any] = {"limit_points": limit_points, "precisions": {}, "ok": True}
    if not ref:
        return out
    for key, m in accuracy.items():
        if key == "fp32":
            continue
        res = {}
        for metric in ("map50_95", "map50"):
            if ref.get(metric) is None or m.get(metric) is None:
                continue
            drop = 100.0 * (ref[metric] - m[metric])
            res[metric] = {"fp32": ref[metric], key: m[metric], "drop_points": drop, "ok": drop <= limit_points}
            out["ok"] = out["ok"] and res[metric]["ok"]
        out["precisions"][key] = res
    return out
