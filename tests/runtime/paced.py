"""A detector for stream tests whose frames take a set extra time and which logs the worker that ran each.

Imported by the spawned worker processes (tests add this folder to sys.path, which spawn passes on)."""

from __future__ import annotations

import os
import time

from edgegrasp.runtime import Detector


class PacedDetector(Detector):
    """Sleeps image[0, 0, 0] milliseconds per frame, then appends "<pid> <image[0, 1, 0]>" to `log`; a frame
    with image[0, 0, 1] == 1 kills its worker process (exit code 3) instead."""

    def __init__(self, model, log: str, threads: int = 1) -> None:
        super().__init__(model, threads=threads)
        self._log = log

    def detect_with_timing(self, image, *args, **kwargs):
        if image.ndim == 3 and image[0, 0, 1] == 1:
            os._exit(3)
        time.sleep(float(image[0, 0, 0]) / 1000.0)
        with open(self._log, "a") as fh:
            fh.write(f"{os.getpid()} {int(image[0, 1, 0])}\n")
        return super().detect_with_timing(image, *args, **kwargs)


def make(model, log: str, threads: int) -> PacedDetector:
    return PacedDetector(model, log, threads=threads)
