"""Command line entry point.

Each subcommand lives in its own module in this package and registers itself
on `app` when imported; modules import their heavy dependencies (torch,
onnxruntime) inside the command functions so that `edgegrasp --help` stays
fast and the robot install, which has no torch, can run every command that
does not train or export.
"""

from __future__ import annotations

import importlib
import pkgutil

from edgegrasp.cli.app import app

for _info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
    if _info.name != "app":
        importlib.import_module(f"{__name__}.{_info.name}")


def main() -> None:
    app()


__all__ = ["app", "main"]
