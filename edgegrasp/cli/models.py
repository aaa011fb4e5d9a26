"""`edgegrasp models`: the zoo's variants with parameter count and GFLOPs."""

from __future__ import annotations

import json

import typer

from edgegrasp.cli.app import app, fail


def parse_imgsz(value: str) -> tuple[int, int]:
    """'416' -> (416, 416); '320x640' -> (320, 640) (height x width), multiples of 32."""
    try:
        parts = [int(p) for p in value.lower().replace(",", "x").split("x")]
    except ValueError:
        raise ValueError(f"image size {value!r} is not N or HxW") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or any(p <= 0 or p % 32 for p in parts):
        raise ValueError(f"image size {value!r} must be N or HxW with positive multiples of 32")
    return parts[0], parts[1]


@app.command()
def models(
    imgsz: str = typer.Option("416", help="Input size N or HxW (multiples of 32)."),
    classes: int = typer.Option(20, min=1, help="Number of classes."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON."),
) -> None:
    """List the model zoo's variants with parameters and GFLOPs."""
    try:
        size = parse_imgsz(imgsz)
    except ValueError as e:
        raise fail(str(e))
    try:
        from edgegrasp.model_zoo import VARIANTS, build_model, count_flops, count_params
    except ImportError as e:  # the robot install has no torch
        raise fail(f"`edgegrasp models` needs the training extra (pip install 'edgegrasp[train]'): {e}")
    rows = []
    for name, variant in VARIANTS.items():
        model = build_model(name, classes)
        rows.append(
            {
                "name": name,
                "params": count_params(model),
                "gflops": round(count_flops(model, size) / 1e9, 3),
                "imgsz": list(size),
                "classes": classes,
                "description": variant.description,
            }
        )
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"edgegrasp model zoo at {size[0]}x{size[1]}, {classes} classes")
    for col in ("model", "params (M)", "GFLOPs", "description"):
        table.add_column(col, justify="right" if col in ("params (M)", "GFLOPs") else "left")
    for r in rows:
        table.add_row(r["name"], f"{r['params'] / 1e6:.3f}", f"{r['gflops']:.3f}", r["description"])
    Console().print(table)
