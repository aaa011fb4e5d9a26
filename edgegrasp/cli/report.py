"""`edgegrasp report --models ... --data data.yaml --out DIR`: accuracy-vs-latency comparison report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

from edgegrasp.cli.app import app, fail


@app.command()
def report(
    extra: Optional[List[str]] = typer.Argument(
        None, metavar="MODELS", help="More models (so that `--models weights/*.onnx` works with a shell glob); PATH.onnx:ADAPTER "
                   "entries are peers."
    ),
    models: Optional[List[str]] = typer.Option(
        None, "--models", "-m", help="Model: exported .onnx or checkpoint .pt (repeat, or comma-separate). The first "
                                     "is the main model (per-class table, PR curves, robustness)."
    ),
    data: Path = typer.Option(..., "--data", "-d", help="data.yaml (or COCO json / VOC folder) to evaluate on."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder for report.md/.html, results.json/.csv, plots/."),
    split: str = typer.Option("val", "--split", help="Dataset split to evaluate."),
    precisions: str = typer.Option("fp32,fp16,int8", "--precisions", "-p",
                                   help="Precisions per model: files beside the model, or exported with --export."),
    export: bool = typer.Option(False, "--export", help="Export missing precisions from a checkpoint (needs the "
                                                       "training extra; INT8 calibrates on the train split)."),
    peers: Optional[List[str]] = typer.Option(
        None, "--peers", help="Other detectors' ONNX as PATH.onnx:ADAPTER, ADAPTER one of yolov8, yolox, "
                              "yolox-decoded (repeat, or comma-separate). Their classes must be the dataset's."
    ),
    robustness: int = typer.Option(0, "--robustness", min=0, help="Synthetic scenes per robustness condition "
                                                                  "(0: no sweep)."),
    robustness_all: bool = typer.Option(False, "--robustness-all", help="Sweep every model row, not only the main "
                                                                        "model's precisions."),
    threads: str = typer.Option("1,2", "--threads", "-t", help="Comma list of onnxruntime thread counts (platforms)."),
    runs: int = typer.Option(50, "--runs", min=1, help="Timed benchmark rounds."),
    warmup: int = typer.Option(5, "--warmup", min=0, help="Untimed warm-up rounds."),
    frames: int = typer.Option(8, "--frames", min=1, help="Distinct frames the benchmark cycles through."),
    memory: bool = typer.Option(True, "--memory/--no-memory", help="Measure peak memory and load time per model "
                                                                  "in fresh subprocesses."),
    max_images: Optional[int] = typer.Option(None, "--max-images", min=1, help="Evaluate on the first N images only."),
    calib_images: int = typer.Option(100, "--calib-images", min=1, help="INT8 calibration images with --export."),
    title: Optional[str] = typer.Option(None, "--title", help="Report title."),
    streams: int = typer.Option(0, "--streams", min=0, help="Also measure the main model's pipeline throughput "
                                                            "with N pipelines side by side (0: off)."),
    ablation: Optional[str] = typer.Option(
        None, "--ablation", help="The three model families (file stems without the precision) for the neck "
                                 "ablation, Table III: one yolo-gs, one yolo-gs-ghost, one yolo-gs-conv, trained "
                                 "the same way. Needed when a variant comes in several families."
    ),
    tta: bool = typer.Option(False, "--tta", help="Also score and time the main model's files with the detector's "
                                                  "test-time augmentation (rows '<precision>+tta')."),
    as_json: bool = typer.Option(False, "--json", help="Print results.json to stdout (progress goes to stderr)."),
) -> None:
    """Evaluate and time every model at every precision; write report.md, report.html, results.json/.csv and plots."""
    from edgegrasp.bench.benchmark import parse_threads
    from edgegrasp.bench.models import BenchError
    from edgegrasp.bench.peers import is_peer_spec
    from edgegrasp.bench.report import build_report

    def split_list(values) -> list[str]:
        return [v.strip() for item in (values or []) for v in str(item).split(",") if v.strip()]

    model_args = split_list(models)
    peer_args = split_list(peers)
    for e in split_list(extra):
        (peer_args if is_peer_spec(e) else model_args).append(e)
    if not model_args and not peer_args:
        raise fail("no models: pass --models MODEL.onnx|MODEL.pt (and/or --peers PATH.onnx:ADAPTER)")

    def log(msg: str) -> None:
        typer.echo(msg, err=True)

    try:
        results = build_report(
            model_args, data, out, precisions=split_list([precisions]), export=export, peers=peer_args,
            robustness=robustness, robustness_all=robustness_all, threads=parse_threads(threads), runs=runs,
            warmup=warmup, frames=frames, memory=memory, split=split, max_images=max_images,
            calib_images=calib_images, title=title,
            ablation_families=split_list([ablation]) if ablation else None, streams=streams, tta=tta, log=log,
        )
    except (BenchError, FileNotFoundError) as e:
        raise fail(str(e))
    if as_json:
        typer.echo(json.dumps(results, indent=2, default=str))
        return
    typer.echo(f"report: {out / 'report.html'}")
    typer.echo(f"        {out / 'report.md'}, {out / 'results.json'}, {out / 'results.csv'}, {out / 'plots'}/")
    for m in results["models"]:
        acc = m["accuracy"]
        lat = next(iter(reversed(list(m["latency"].values()))), {})
        ms = (lat.get("inference") or {}).get("p50_ms")
        typer.echo(f"  {m['label']:32s} mAP@0.5 {_pct(acc.get('map50'))}  mAP@0.5:0.95 {_pct(acc.get('map50_95'))}  "
                   f"{'-' if ms is None else f'{ms:.2f}'} ms ({lat.get('platform', '')})")
    for n in results["notes"]:
        typer.echo(f"note: {n}", err=True)


def _pct(v) -> str:
    return "  -  " if v is None else f"{100 * v:5.2f}"
