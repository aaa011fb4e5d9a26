"""`edgegrasp eval WEIGHTS --data data.yaml`: COCO mAP and per-class P / R / F1 of a checkpoint or an exported model.

A `.pt` checkpoint runs in PyTorch (`model_zoo.validate.predict_dataset`,
needs the training extra); an `.onnx` file runs through the runtime's
`Detector` (`runtime.evaluate.evaluate_onnx`, onnxruntime only). Both use the
same letterbox, NMS (multi-label, conf 0.001, IoU 0.6 by default) and mapping
back to the image, so FP32 / FP16 / INT8 and the checkpoint are measured the
same way. P / R / F1 are read at the paper's operating point (score >= 0.5,
matched at IoU >= 0.5).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Optional

import typer

from edgegrasp.cli.app import app, fail

ONNX_SUFFIXES = (".onnx",)
CHECKPOINT_SUFFIXES = (".pt", ".pth")


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.2f}"


def metrics_table(d: dict, title: str = ""):
    """Rich table of `EvalResult.to_dict()`: per class AP, AP50, P, R, F1, n_gt, then the 'all' row."""
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=title or None, title_justify="left")
    for col in ("class", "n_gt", "AP50-95", "AP50", "precision", "recall", "F1"):
        t.add_column(col, justify="left" if col == "class" else "right")
    for name, m in d["per_class"].items():
        t.add_row(escape(name), str(m["n_gt"]), _pct(m["ap50_95"]), _pct(m["ap50"]), _pct(m["precision"]),
                  _pct(m["recall"]), _pct(m["f1"]))
    n_gt = sum(m["n_gt"] for m in d["per_class"].values())
    t.add_section()
    t.add_row("all", str(n_gt), _pct(d["map50_95"]), _pct(d["map50"]), _pct(d["precision"]), _pct(d["recall"]),
              _pct(d["f1"]), style="bold")
    return t


def _progress_bar(total: int, enabled: bool):
    """(context manager, advance(n)) for a Rich progress bar over images on stderr."""
    import contextlib

    if not enabled:
        return contextlib.nullcontext(), None
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    bar = Progress(TextColumn("evaluating"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TimeRemainingColumn(), console=Console(stderr=True), transient=True)
    task = bar.add_task("images", total=total)
    return bar, lambda n: bar.advance(task, n)


def _load_checkpoint(weights: Path, ds, imgsz: Optional[tuple[int, int]], threads: Optional[int],
                     allow_mismatch: bool) -> tuple[Any, list[str], dict]:
    """(model, names to evaluate with, model info) of a .pt checkpoint; torch is imported here only."""
    try:
        import torch
    except ImportError:
        raise fail(
            f"{weights}: evaluating a PyTorch checkpoint needs torch (pip install 'edgegrasp[train]'); "
            "on the robot install evaluate an exported .onnx model instead"
        )
    from edgegrasp.model_zoo.checkpoint import CheckpointError, load_checkpoint
    from edgegrasp.runtime.evaluate import NameMismatchError, check_names

    try:
        ckpt = load_checkpoint(weights)
    except CheckpointError as e:
        raise fail(str(e))
    try:
        model = ckpt.build()
    except Exception as e:  # weights that do not fit the recorded config
        raise fail(f"{weights}: checkpoint weights do not fit model {ckpt.model!r}: {str(e).splitlines()[0][:300]}")
    try:
        names = check_names(ckpt.names, ds.names, allow_mismatch, f"checkpoint {weights}", f"dataset {ds.root}")
    except NameMismatchError as e:
        raise fail(str(e))
    if threads:
        torch.set_num_threads(threads)
    size = tuple(imgsz) if imgsz else tuple(ckpt.imgsz)
    info = {"path": str(weights), "type": "checkpoint", "model": ckpt.model, "precision": "pt",
            "imgsz": list(size), "names": list(ckpt.names)}
    return model, names, info


def _open_onnx(weights: Path, imgsz: Optional[tuple[int, int]], conf: float, iou: float, threads: Optional[int],
               simulate_qdq: bool, vote_iou: float, tta: bool = False):
    from edgegrasp.runtime.detector import Detector
    from edgegrasp.runtime.evaluate import MAP_MAX_DET, MAP_MULTI_LABEL
    from edgegrasp.runtime.model_info import ModelError

    try:
        det = Detector(weights, threads=threads, conf=conf, iou=iou, max_det=MAP_MAX_DET, multi_label=MAP_MULTI_LABEL,
                       simulate_qdq=simulate_qdq, vote_iou=vote_iou, tta=tta)
    except (ModelError, ValueError) as e:
        raise fail(str(e))
    if imgsz and tuple(imgsz) != tuple(det.info.imgsz):
        raise fail(
            f"{weights}: --imgsz {imgsz[0]}x{imgsz[1]} but the exported model's input is fixed at "
            f"{det.info.imgsz[0]}x{det.info.imgsz[1]} (export it again with --imgsz to evaluate another size)"
        )
    return det


@app.command("eval")
def eval_cmd(
    weights: Path = typer.Argument(..., help="Checkpoint (.pt, needs the training extra) or exported model (.onnx)."),
    data: Path = typer.Option(..., "--data", "-d", help="data.yaml (or COCO json / VOC folder) of the dataset."),
    split: str = typer.Option("val", "--split", help="Split to evaluate (train, val, test)."),
    imgsz: Optional[str] = typer.Option(
        None, "--imgsz", help="Input size N or HxW (checkpoints; default: the checkpoint's). An .onnx model's size is fixed."
    ),
    conf: Optional[float] = typer.Option(None, "--conf", min=0.0, max=1.0, help="Score threshold before NMS (default 0.001)."),
    iou: Optional[float] = typer.Option(None, "--iou", min=0.0, max=1.0, help="NMS IoU threshold (default 0.6)."),
    vote_iou: Optional[float] = typer.Option(
        None, "--vote-iou", min=0.0, max=1.0,
        help="Box voting after NMS: each kept box becomes the score-weighted mean of the candidates it overlaps by "
             "this IoU (default 0.65, as the runtime; 0 = the boxes of plain NMS).",
    ),
    tta: bool = typer.Option(
        False, "--tta", help="Test-time augmentation (.onnx models): each image also mirrored left to right, the two "
                             "passes' boxes fused (the runtime's Detector(tta=True)); twice the inference.",
    ),
    paper: bool = typer.Option(
        False, "--paper", help="The paper's detection thresholds (conf 0.5, NMS IoU 0.3) instead of the mAP ones."
    ),
    allow_name_mismatch: bool = typer.Option(
        False, "--allow-name-mismatch", help="Evaluate although the class names differ (paired by class id)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the metrics as JSON."),
    save_json: Optional[Path] = typer.Option(None, "--save-json", help="Write the detections in COCO results format."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="onnxruntime / torch threads (default: all cores)."),
    simulate_qdq: bool = typer.Option(
        False, "--simulate-qdq",
        help="Run an .onnx graph as written (onnxruntime's graph optimizations off): a QDQ model's quantization is "
             "simulated in float instead of running int8 kernels, which saturate on x86 CPUs without VNNI. "
             "How to score a TensorRT QDQ file (*_int8_trt.onnx) on a CPU; slower.",
    ),
) -> None:
    """Evaluate a detector: mAP@0.5:0.95, mAP@0.5, mAP@0.75 and per-class AP / P / R / F1."""
    from edgegrasp.cli.models import parse_imgsz
    from edgegrasp.datasets import load_dataset
    from edgegrasp.datasets.dataset import DatasetError
    from edgegrasp.evaluation import evaluate, write_coco_results
    from edgegrasp.runtime.detector import PRESETS
    from edgegrasp.runtime.evaluate import (
        BOX_VOTE_IOU,
        MAP_CONF,
        MAP_IOU,
        MAP_MULTI_LABEL,
        OPERATING_CONF,
        OPERATING_IOU,
        NameMismatchError,
        check_names,
        predict_onnx,
    )

    suffix = weights.suffix.lower()
    if suffix not in ONNX_SUFFIXES + CHECKPOINT_SUFFIXES:
        raise fail(f"{weights}: expected a checkpoint (.pt) or an exported model (.onnx)")
    if not weights.is_file():
        raise fail(f"{weights}: no such model file")
    if simulate_qdq and suffix not in ONNX_SUFFIXES:
        raise fail(f"{weights}: --simulate-qdq applies to exported .onnx models, not checkpoints")
    if tta and suffix not in ONNX_SUFFIXES:
        raise fail(f"{weights}: --tta applies to exported .onnx models (the runtime's Detector), not checkpoints")
    size = None
    if imgsz:
        try:
            size = parse_imgsz(imgsz)
        except ValueError as e:
            raise fail(f"--imgsz: {e}")
    base = PRESETS["paper"] if paper else None
    conf_ = conf if conf is not None else (base.conf if base else MAP_CONF)
    iou_ = iou if iou is not None else (base.iou if base else MAP_IOU)
    vote_ = vote_iou if vote_iou is not None else BOX_VOTE_IOU

    try:
        ds = load_dataset(data, split)
    except DatasetError as e:
        raise fail(str(e))
    if len(ds) == 0:
        raise fail(f"{data}: split {split!r} has no usable images")

    det = model = None
    if suffix in ONNX_SUFFIXES:
        det = _open_onnx(weights, size, conf_, iou_, threads, simulate_qdq, vote_, tta)
        try:
            names = check_names(det.names, ds.names, allow_name_mismatch, f"model {weights}", f"dataset {data}")
        except NameMismatchError as e:
            raise fail(str(e))
        info: dict[str, Any] = {"path": str(weights), "type": "onnx", "model": det.info.model,
                                "precision": det.info.precision, "imgsz": list(det.info.imgsz),
                                "names": list(det.names), "providers": det.active_providers,
                                "simulate_qdq": simulate_qdq, "tta": tta}
    else:
        model, names, info = _load_checkpoint(weights, ds, size, threads, allow_name_mismatch)

    bar, advance = _progress_bar(len(ds), enabled=True)
    t0 = time.perf_counter()
    with bar:
        if det is not None:
            preds = predict_onnx(det, ds, progress=advance)
        else:
            from edgegrasp.model_zoo.validate import predict_dataset

            preds = predict_dataset(model, ds, tuple(info["imgsz"]), conf=conf_, iou=iou_, progress=advance,
                                    vote_iou=vote_)
    seconds = time.perf_counter() - t0
    result = evaluate(ds, preds, names=names, conf=OPERATING_CONF, iou=OPERATING_IOU)

    saved = None
    if save_json is not None:
        try:
            saved = write_coco_results(save_json, preds)
        except OSError as e:
            raise fail(f"{save_json}: cannot write COCO results: {e}")

    out = {
        "model": info,
        "data": {"path": str(data), "split": split, "format": ds.format, "images": len(ds), "boxes": ds.num_boxes,
                 "skipped_images": ds.dropped_images, "issues": len(ds.issues)},
        **result.to_dict(),
        "nms": {"conf": conf_, "iou": iou_, "vote_iou": vote_, "multi_label": MAP_MULTI_LABEL,
                "preset": "paper" if paper else "map"},
        "seconds": round(seconds, 3),
        "ms_per_image": round(1e3 * seconds / len(ds), 3),
    }
    if saved is not None:
        out["saved"] = str(saved)
    if as_json:
        typer.echo(json.dumps(out, indent=2))
        return

    from rich.console import Console
    from rich.markup import escape

    con = Console()
    con.print(
        f"[bold]{escape(weights.name)}[/] ({info['type']}, {info['precision']}, {info['imgsz'][0]}x{info['imgsz'][1]}) "
        f"on {escape(str(data))} (split {escape(split)}): {len(ds)} images, {ds.num_boxes} boxes, "
        f"{1e3 * seconds / len(ds):.1f} ms/image"
    )
    if ds.issues:
        con.print(f"[yellow]{len(ds.issues)} dataset issue(s); run `edgegrasp data check {escape(str(data))}`[/]")
    con.print(f"mAP@0.5:0.95 {_pct(out['map50_95'])}   mAP@0.5 {_pct(out['map50'])}   mAP@0.75 {_pct(out['map75'])}")
    con.print(metrics_table(out))
    con.print(
        f"AP (%) over IoU 0.5:0.95 and at 0.5; precision, recall, F1 at score >= {OPERATING_CONF}, matched at "
        f"IoU >= {OPERATING_IOU}; detections: NMS conf {conf_:g}, IoU {iou_:g}, multi-label"
        + (" (the paper's thresholds)" if paper else ""),
        style="dim",
    )
    if saved is not None:
        con.print(f"COCO results: {escape(str(saved))}")
