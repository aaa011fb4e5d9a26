"""`edgegrasp data check DATA` and `edgegrasp data convert SRC DST --to coco|yolo|voc`.

Exit codes of `check`: 0 usable (warnings allowed), 1 some rows or images
were dropped (each listed with file:line and why; training would go on
without them), 2 the dataset cannot be read at all.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from edgegrasp.cli.app import app, fail

data_app = typer.Typer(help="Check and convert datasets (YOLO data.yaml, COCO json, Pascal VOC).", no_args_is_help=True)
app.add_typer(data_app, name="data")

_SHOW_ISSUES = 15


def _short(path: str, root) -> str:
    try:
        return str(Path(path).relative_to(root))
    except (TypeError, ValueError):
        return path


def _print_split(console, split: str, report: dict, issues, root=None) -> None:
    from rich.markup import escape
    from rich.table import Table

    title = (
        f"[bold]{split}[/]  {report['images']} images ({report['labelled_images']} with label files, "
        f"{report['background_images']} background)  {report['boxes']} boxes"
    )
    console.print(title)
    table = Table()
    for col, just in (("id", "right"), ("class", "left"), ("shape", "left"), ("boxes", "right"), ("images", "right")):
        table.add_column(col, justify=just)
    for c in report["classes"]:
        style = "yellow" if c["boxes"] == 0 else None
        table.add_row(str(c["id"]), escape(c["name"]), c["shape"], str(c["boxes"]), str(c["images"]), style=style)
    console.print(table)
    if not issues:
        console.print("  no issues")
        return
    console.print(f"{split}: issues by kind")
    kinds = Table()
    kinds.add_column("kind")
    kinds.add_column("severity")
    kinds.add_column("count", justify="right")
    by_kind: dict[tuple[str, str], int] = {}
    for i in issues:
        key = (i.kind.value, i.severity.value)
        by_kind[key] = by_kind.get(key, 0) + 1
    for (kind, sev), n in sorted(by_kind.items()):
        kinds.add_row(kind, f"[red]{sev}[/]" if sev == "error" else f"[yellow]{sev}[/]", str(n))
    console.print(kinds)
    for i in issues[:_SHOW_ISSUES]:
        colour = "red" if i.severity.value == "error" else "yellow"
        where = _short(i.file, root) + (f":{i.line}" if i.line is not None else "") + (f" [{i.field}]" if i.field else "")
        console.print(f"  [{colour}]{i.severity.value}[/] {escape(where)}: {escape(i.message)}", highlight=False,
                      soft_wrap=True)
    if len(issues) > _SHOW_ISSUES:
        console.print(f"  ... and {len(issues) - _SHOW_ISSUES} more (--json lists all)")


@data_app.command("check")
def check(
    data: Path = typer.Argument(..., help="data.yaml, COCO json, or a folder (YOLO, COCO or VOC)."),
    split: Optional[str] = typer.Option(None, "--split", help="Comma-separated splits (default: all the dataset has)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
    fast: bool = typer.Option(False, "--fast", help="Read image sizes from headers instead of decoding every image."),
    leaks: bool = typer.Option(True, "--leaks/--no-leaks", help="Look for the same image in two splits."),
    strict: bool = typer.Option(False, "--strict", help="Exit 1 on warnings too."),
) -> None:
    """Validate a dataset: counts per class, background images, and every problem with file:line."""
    from edgegrasp.datasets import DatasetError, available_splits, load_dataset

    try:
        splits = [s.strip() for s in split.split(",") if s.strip()] if split else available_splits(data)
        if not splits:
            raise fail(f"{data}: defines no train/val/test split")
        datasets = {s: load_dataset(data, s, verify_images=not fast) for s in splits}
    except DatasetError as exc:
        raise fail(str(exc)) from None

    cross = []
    if leaks and len(datasets) > 1:
        from edgegrasp.datasets.check import split_leaks

        cross = split_leaks(datasets)
    issues = {}
    for s, ds in datasets.items():
        files = {str(x.image) for x in ds.samples}
        issues[s] = list(ds.issues) + [i for i in cross if i.file in files]
    reports = {s: ds.summary() for s, ds in datasets.items()}
    for s in reports:
        reports[s]["issues"] = [i.to_dict() for i in issues[s]]
        reports[s]["issues_by_kind"] = _count_kinds(issues[s])
    dropped_images = sum(r["dropped_images"] for r in reports.values())
    dropped_rows = sum(r["dropped_rows"] for r in reports.values())
    n_warn = sum(1 for v in issues.values() for i in v if i.severity.value == "warning")
    code = 1 if (dropped_images or dropped_rows or (strict and n_warn)) else 0
    first = next(iter(datasets.values()))

    if as_json:
        typer.echo(json.dumps({
            "data": str(data), "format": first.format, "names": first.names,
            "shapes": [s.value for s in first.shapes], "splits": reports,
            "dropped_images": dropped_images, "dropped_rows": dropped_rows, "warnings": n_warn,
            "usable": code == 0, "exit_code": code,
        }, indent=2))
        raise typer.Exit(code)

    from rich.console import Console

    console = Console(width=max(100, Console().width))
    from rich.markup import escape

    console.print(f"[bold]{escape(str(data))}[/]  format {first.format}  {first.num_classes} classes  splits: {', '.join(splits)}")
    for s, ds in datasets.items():
        _print_split(console, s, reports[s], issues[s], ds.root)
    if code:
        why = []
        if dropped_images:
            why.append(f"{dropped_images} image(s)")
        if dropped_rows:
            why.append(f"{dropped_rows} label row(s)")
        reason = " and ".join(why) + " dropped (see the errors above)" if why else f"{n_warn} warning(s) with --strict"
        console.print(f"[red]not clean:[/] {reason}; training would run without them.")
    else:
        console.print(f"[green]usable[/]: nothing dropped{f', {n_warn} warning(s)' if n_warn else ''}.")
    raise typer.Exit(code)


def _count_kinds(issues) -> dict[str, int]:
    out: dict[str, int] = {}
    for i in issues:
        out[i.kind.value] = out.get(i.kind.value, 0) + 1
    return dict(sorted(out.items()))


@data_app.command("convert")
def convert(
    src: Path = typer.Argument(..., help="Source dataset: data.yaml, COCO json, or a YOLO/COCO/VOC folder."),
    dst: Path = typer.Argument(..., help="Output folder."),
    to: str = typer.Option(..., "--to", help="Target format: coco, yolo or voc."),
    split: Optional[str] = typer.Option(None, "--split", help="Comma-separated splits (default: all)."),
    link: bool = typer.Option(False, "--link", help="Symlink images instead of copying them."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary."),
) -> None:
    """Convert between YOLO, COCO and Pascal VOC (boxes are kept to 1e-4 px)."""
    from edgegrasp.datasets import FORMATS, DatasetError
    from edgegrasp.datasets import convert as do_convert

    if to.lower() not in FORMATS:
        raise fail(f"--to {to!r}: expected one of {', '.join(FORMATS)}")
    splits = [s.strip() for s in split.split(",") if s.strip()] if split else None
    try:
        out, data = do_convert(src, dst, to, splits=splits, link_images=link)
    except (DatasetError, ValueError) as exc:
        raise fail(str(exc)) from None
    summary = {
        "output": str(out), "format": to.lower(),
        "splits": {s: {"images": len(ds), "boxes": ds.num_boxes, "skipped_images": ds.dropped_images,
                       "skipped_rows": ds.dropped_rows} for s, ds in data.items()},
    }
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    for s, v in summary["splits"].items():
        skipped = f" (skipped {v['skipped_images']} images, {v['skipped_rows']} rows: run `edgegrasp data check`)" \
            if v["skipped_images"] or v["skipped_rows"] else ""
        typer.echo(f"{s}: {v['images']} images, {v['boxes']} boxes{skipped}")
    typer.echo(f"wrote {to.lower()} dataset: {out}")
