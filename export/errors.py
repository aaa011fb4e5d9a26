"""The errors an export raises: bad input (exit code 2 in the CLI) and failed verification."""

from __future__ import annotations


class ExportError(ValueError):
    """Bad input to an export: checkpoint, image size, calibration data, output path or options.

    The message names the offending file or option. `edgegrasp export` turns
    it into exit code 2.
    """


class VerificationError(RuntimeError):
    """An exported model that does not reproduce the PyTorch model (a bug, not bad input: exit code 1)."""
