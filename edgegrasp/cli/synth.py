"""`edgegrasp synth OUT`: render the synthetic dish-scene dataset."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from edgegrasp.cli.app import app, fail


@app.command()
def synth(
    out: Path = typer.Argument(..., help="Output folder (data.yaml is written last)."),
    images: int = typer.Option(2000, "--images", "-n", help="Training scenes."),
    val: int = typer.Option(200, "--val", help="Validation scenes."),
    test: int = typer.Option(0, "--test", help="Test scenes (optional split)."),
    seed: int = typer.Option(0, "--seed", help="Seed; scene i of a split depends only on (seed, split, i)."),
    imgsz: int = typer.Option(416, "--imgsz", help="Square image size in pixels."),
    workers: int = typer.Option(2, "--workers", "-w", help="Worker processes (does not change the output)."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
) -> None:
    """Render top-down tabletop dish scenes: images, depth, YOLO labels, COCO json and grasp truth."""
    if images < 0 or val < 0 or test < 0:
        raise fail("--images, --val and --test must be >= 0")
    if imgsz < 64 or imgsz > 4096 or imgsz % 32:
        raise fail(f"--imgsz {imgsz}: expected a multiple of 32 between 64 and 4096")
    if workers < 1:
        raise fail("--workers must be >= 1")
    if out.exists() and not out.is_dir():
        raise fail(f"{out} exists and is not a folder")

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from edgegrasp.synth.dataset import generate_dataset

    bar = Progress(TextColumn("synth {task.description}"), BarColumn(), MofNCompleteColumn(),
                   TimeRemainingColumn(), console=Console(stderr=True))
    tasks: dict = {}

    def progress(split: str, done: int, total: int) -> None:
        if split not in tasks:
            tasks[split] = bar.add_task(split, total=total)
        bar.update(tasks[split], completed=done)

    summary: dict = {}
    with bar:
        data_yaml = generate_dataset(out, images, val, seed=seed, imgsz=imgsz, workers=workers, n_test=test,
                                     progress=progress, summary=summary)
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        typer.echo(f"wrote {data_yaml}: {summary['images']} scenes, {summary['objects']} objects, "
                   f"{summary['fully_visible_fraction']:.0%} fully visible, {summary['seconds']:.1f} s "
                   f"({summary['scenes_per_s']:.1f} scenes/s)")
