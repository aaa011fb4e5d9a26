"""The one `edgegrasp` Typer application that every subcommand module registers on."""

from __future__ import annotations

import typer

from edgegrasp import __version__

app = typer.Typer(
    name="edgegrasp",
    help="Train, export and run YOLO-GS detectors with grasp points on robot computers.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"edgegrasp {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """edgegrasp command line."""


def fail(message: str, code: int = 2) -> "typer.Exit":
    """Print a one-line error on stderr and return the Exit to raise (exit code 2 = bad input)."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


GRASP_PARAMS_HELP = (
    "GraspParams overrides: a JSON object or a .json file of them, e.g. "
    '\'{"square_box_refiner_model": ""}\' (README, "Box refiners").'
)


def grasp_params(spec: "str | None", min_quality: float):
    """The GraspParams of --grasp-params (a JSON object, or the path of a file holding one) and
    --min-grasp-quality (which wins when > 0); None when neither is given (the defaults)."""
    import json
    from pathlib import Path

    from edgegrasp.grasp.params import GraspParams

    if not spec and min_quality <= 0:
        return None
    d: dict = {}
    where = "--grasp-params"
    if spec:
        text = spec
        if not spec.lstrip().startswith(("{", "[")):  # else the path of a JSON file
            where = f"--grasp-params {spec}"
            try:
                text = Path(spec).read_text()
            except OSError as e:
                raise fail(f"{where}: cannot read it ({e.strerror or e})")
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise fail(f"{where}: not JSON ({e.msg} at line {e.lineno}, column {e.colno})")
        if not isinstance(d, dict):
            raise fail(f"{where}: expected a JSON object of GraspParams fields, got {type(d).__name__}")
    if min_quality > 0:
        d["min_quality"] = min_quality
    try:
        return GraspParams.from_dict(d)
    except ValueError as e:
        raise fail(f"{where}: {e}")
