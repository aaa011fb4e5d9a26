"""The errors an export raises: bad input (exit code 2 in the CLI) and failed verification."""

from __future__ import annotations


class ExportError(ValueError):
    """Bad input to an export: checkpoint, image size, calibration data, output path or options.

    The message names the offending file or option. `edgegrasp export` turns
    it into exit code 2.
    """


class VerificationError(RuntimeError):
    """An exported model that does not reproduce the PyTorch model, or loses more mAP than allowed
    (not bad input: exit code 1). `report` is the ExportReport (the files are written)."""

    def __init__(self, message: str, report=None):
        super().__init__(message)
        self.report = report
