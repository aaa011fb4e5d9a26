"""`edgegrasp train`: train a zoo model on a dataset (data.yaml, COCO json or VOC folder)."""

from __future__ import annotations

import json
from typing import Optional

import typer

from edgegrasp.cli.app import app, fail


@app.command()
def train(
    data: Optional[str] = typer.Argument(None, help="data.yaml / COCO json / VOC folder (omit with --resume)."),
    model: str = typer.Option("yolo-gs", help="Zoo variant (see `edgegrasp models`)."),
    epochs: int = typer.Option(100, min=1),
    batch: int = typer.Option(16, min=1, help="Global batch size (split over torchrun processes)."),
    imgsz: int = typer.Option(416, help="Training size (multiple of 32)."),
    val_imgsz: Optional[int] = typer.Option(None, help="Validation / deployment size (default: --imgsz)."),
    lr0: float = typer.Option(1e-3, help="Peak learning rate (after warm-up)."),
    lr_min: float = typer.Option(1e-5, help="Final learning rate of the cosine decay."),
    warmup_epochs: float = typer.Option(1.0),
    close_mosaic: int = typer.Option(5, help="Final epochs without mosaic."),
    l1_epochs: int = typer.Option(0, min=0, help="Final epochs with YOLOX's L1 box term in the loss (0 = none)."),
    l1_weight: float = typer.Option(1.0, min=0.0, help="Weight of that L1 term."),
    class_box_weight: list[str] = typer.Option(
        [], "--class-box-weight", help="NAME=FACTOR: scale that class's box (CIoU) term, e.g. chopsticks=3 (repeatable)."
    ),
    mosaic: float = typer.Option(1.0, min=0.0, max=1.0, help="Mosaic probability."),
    degrees: float = typer.Option(10.0, help="Random rotation range (+-deg)."),
    scale: str = typer.Option("0.5,1.5", help="Random zoom range LO,HI (a fixed overhead camera sees dishes near true size)."),
    workers: int = typer.Option(1, min=0, help="Data-loading worker processes."),
    seed: int = typer.Option(0),
    out: str = typer.Option("runs/train", help="Output folder (last.pt, best.pt, results.csv)."),
    init: Optional[str] = typer.Option(None, help="Initialise from this checkpoint's matching weights."),
    resume: Optional[str] = typer.Option(None, help="Continue a run from its last.pt."),
    no_ema: bool = typer.Option(False, "--no-ema", help="Train without EMA weights."),
    threads: Optional[int] = typer.Option(None, help="torch threads per process."),
    max_steps: Optional[int] = typer.Option(None, help="Stop after this many optimiser steps."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Train a YOLO-GS detector (SimOTA, BCE + CIoU, EMA, cosine LR)."""
    for name, size in (("--imgsz", imgsz), ("--val-imgsz", val_imgsz)):
        if size is not None and size % 32:
            raise fail(f"{name} {size} is not a multiple of 32")
    try:
        lo, hi = (float(v) for v in scale.split(","))
    except ValueError:
        raise fail(f"--scale {scale!r}: expected LO,HI such as 0.75,1.25")
    if not 0 < lo <= hi:
        raise fail(f"--scale {scale!r}: need 0 < LO <= HI")
    box_weights: dict[str, float] = {}
    for item in class_box_weight:
        name, sep, value = item.rpartition("=")
        try:
            factor = float(value)
        except ValueError:
            factor = -1.0
        if not sep or not name or not factor >= 0:
            raise fail(f"--class-box-weight {item!r}: expected NAME=FACTOR with FACTOR >= 0, such as chopsticks=3")
        box_weights[name] = factor
    if data is None and resume is None:
        raise fail("give a dataset (data.yaml) or --resume runs/.../last.pt")
    try:
        from edgegrasp.datasets.dataset import DatasetError
        from edgegrasp.model_zoo.augment import AugmentConfig
        from edgegrasp.model_zoo.checkpoint import CheckpointError
        from edgegrasp.model_zoo.train import TrainConfig, train as run_train
    except ImportError as e:
        raise fail(f"training needs the training extra (pip install 'edgegrasp[train]'): {e}")
    cfg = TrainConfig(
        data=data or "", model=model, epochs=epochs, batch=batch, imgsz=imgsz, val_imgsz=val_imgsz, lr0=lr0, lr_min=lr_min,
        warmup_epochs=warmup_epochs, close_mosaic=close_mosaic, l1_epochs=l1_epochs,
        l1_weight=l1_weight, class_box_weights=box_weights, workers=workers, seed=seed, out=out, init=init,
        ema=not no_ema, threads=threads, max_steps=max_steps, augment=AugmentConfig(mosaic=mosaic, degrees=degrees, scale=(lo, hi)),
    )
    try:
        summary = run_train(cfg, resume=resume, verbose=not as_json)
    except (DatasetError, CheckpointError, KeyError, ValueError) as e:
        raise fail(str(e).strip("'\""))
    if as_json:
        typer.echo(json.dumps(summary, indent=2, default=str))
    else:
        typer.echo(f"best: {summary['best']}  last: {summary['last']}")
