"""`edgegrasp export WEIGHTS`: checkpoint -> ONNX FP32 / FP16 / INT8, checks, verification and a benchmark table."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from edgegrasp.cli.app import app, fail


@app.command()
def export(
    weights: Path = typer.Argument(..., help="edgegrasp checkpoint (.pt) from `edgegrasp train`."),
    precision: str = typer.Option("fp32,fp16,int8", "--precision", "-p", help="Comma list of fp32, fp16, int8."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output folder (default: the checkpoint's folder)."),
    imgsz: Optional[str] = typer.Option(None, "--imgsz", help="Input size N or HxW, multiples of 32 (default: the checkpoint's)."),
    dynamic_batch: bool = typer.Option(False, "--dynamic-batch", help="Symbolic batch axis (default: batch 1)."),
    calib: Optional[str] = typer.Option(
        None, "--calib", help="INT8 calibration images: a folder, or a data.yaml[:split] (default: the checkpoint's training split)."
    ),
    calib_images: int = typer.Option(300, "--calib-images", min=1, help="Calibration images to use (spread over the source)."),
    calib_method: str = typer.Option("minmax", "--calib-method", help="minmax, percentile or entropy."),
    calib_batch: int = typer.Option(1, "--calib-batch", min=1, help="Calibration batch size (> 1 needs --dynamic-batch)."),
    cpu_weight_bits: int = typer.Option(
        7, "--cpu-weight-bits", min=7, max=8,
        help="Weight range of the CPU INT8 file: 7 (safe on x86 CPUs without VNNI, whose int8 kernels saturate) "
             "or 8 (full range, for CPUs whose int8 kernels do not saturate, e.g. x86 with VNNI). The TensorRT file always has 8.",
    ),
    opset: int = typer.Option(18, "--opset", help="ONNX opset (13-21; the dynamo exporter needs >= 18)."),
    exporter: str = typer.Option("torchscript", "--exporter", help="torch.onnx exporter: torchscript (fast) or dynamo."),
    simplify: bool = typer.Option(True, "--simplify/--no-simplify", help="Simplify the FP32 graph with onnxslim."),
    tensorrt: bool = typer.Option(
        True, "--tensorrt/--no-tensorrt", help="Also write the TensorRT INT8 (QDQ, S8) model and trtexec.txt."
    ),
    verify: bool = typer.Option(True, "--verify/--no-verify", help="Compare with PyTorch, evaluate (--val) and time every model."),
    val: Optional[str] = typer.Option(None, "--val", help="data.yaml[:split] (default split val) for the mAP columns."),
    max_map_drop: Optional[float] = typer.Option(
        None, "--max-map-drop", min=0.0,
        help="With --val: exit 1 if FP16 / INT8 mAP (0.5:0.95 or 0.5) is more than this many points below FP32's.",
    ),
    threads: int = typer.Option(2, "--threads", min=1, help="onnxruntime threads for verification and latency."),
    bench_seconds: float = typer.Option(8.0, "--bench-seconds", min=0.0, help="Time budget of the latency benchmark."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON (progress goes to stderr)."),
) -> None:
    """Export a checkpoint to ONNX (FP32 / FP16 / INT8), check it for TensorRT, verify and benchmark it."""
    try:
        from edgegrasp.export import CALIB_METHODS, ExportError, VerificationError, export_all
    except ImportError as e:  # the robot install has no torch / onnx
        raise fail(f"`edgegrasp export` needs the training extra (pip install 'edgegrasp[train]'): {e}")
    precisions = [p.strip().lower() for p in precision.split(",") if p.strip()]
    if calib_method not in CALIB_METHODS:
        raise fail(f"--calib-method {calib_method!r}: choose from {', '.join(CALIB_METHODS)}")
    if not weights.is_file():
        raise fail(f"{weights}: no such checkpoint file")

    def log(msg: str) -> None:
        typer.echo(msg, err=True)

    failure = None
    try:
        report = export_all(
            weights,
            out if out is not None else weights.parent,
            precisions=precisions,
            imgsz=imgsz,
            dynamic_batch=dynamic_batch,
            opset=opset,
            calib=calib,
            calib_images=calib_images,
            calib_method=calib_method,
            calib_batch=calib_batch,
            cpu_weight_bits=cpu_weight_bits,
            tensorrt=tensorrt,
            verify=verify,
            val=val,
            threads=threads,
            bench_seconds=bench_seconds,
            max_map_drop=max_map_drop,
            exporter=exporter,
            simplify=simplify,
            log=log,
        )
    except ExportError as e:
        raise fail(str(e))
    except VerificationError as e:
        if e.report is None:
            raise fail(f"verification failed: {e}", code=1)
        report, failure = e.report, e
    _print_report(report, threads, as_json)
    if failure is not None:
        raise fail(f"verification failed: {failure}", code=1)


def _print_report(report, threads: int, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(report.to_dict(), indent=2))
        return
    for w in report.warnings:
        typer.echo(f"warning: {w}", err=True)
    for f in report.files:
        typer.echo(f"{f.key:9s} {f.path}  ({f.size_mb:.2f} MB, {f.export_s:.1f} s)  TensorRT: {f.tensorrt[:160]}")
    if report.trtexec:
        typer.echo(f"trtexec   {report.trtexec}")
    if report.rows:
        from rich.console import Console
        from rich.table import Table

        h, w = report.imgsz
        title = f"{report.model} {h}x{w}, onnxruntime CPU, {threads} threads (median latency, batch 1)"
        table = Table(title=title)
        for col in report.HEADERS:
            table.add_column(col, justify="left" if col in ("precision", "note") else "right")
        for row in report.table_rows():
            table.add_row(*row)
        Console(file=sys.stdout, width=None if sys.stdout.isatty() else 120).print(table)
    if report.verify:
        v = report.verify["fp32_vs_torch"]
        verdict = "ok" if v["ok"] else "FAILED"
        typer.echo(f"FP32 ONNX vs PyTorch: max |d| {v['max_abs_diff']:.2e} on {v['images']} images ({v['tolerance']}): {verdict}")
    if report.accuracy_check:
        c = report.accuracy_check
        for key, ms in c["precisions"].items():
            parts = [f"{m} {100 * d['fp32']:.2f} -> {100 * d[key]:.2f} (drop {d['drop_points']:.2f} pt)"
                     for m, d in ms.items()]
            verdict = "ok" if all(d["ok"] for d in ms.values()) else "OVER THE LIMIT"
            typer.echo(f"mAP drop {key} vs fp32: {', '.join(parts)} (limit {c['limit_points']} pt): {verdict}")
    for n in report.notes:
        typer.echo(f"note: {n}")
