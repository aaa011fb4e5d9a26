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
