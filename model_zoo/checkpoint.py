"""Checkpoints: one torch.save'd dict of plain types, loadable with weights_only=True.

Layout (format "edgegrasp-checkpoint", version 1):
  model, config (YoloGSConfig dict), num_classes, names, shapes, imgsz [H, W],
  state_dict (the weights to deploy: EMA when training used it),
  and for resuming: epoch, raw_state_dict, optimizer, ema_updates, scheduler
  state, rng states, train_args, metrics, best_fitness.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from edgegrasp.fileio import atomic_path
from edgegrasp.model_zoo.yolo_gs import YoloGS, YoloGSConfig

FORMAT = "edgegrasp-checkpoint"
VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, truncated or not an edgegrasp checkpoint."""


@dataclass
class Checkpoint:
    model: str
    config: YoloGSConfig
    names: list[str]
    shapes: list[str]
    imgsz: tuple[int, int]
    state_dict: dict[str, torch.Tensor]
    extra: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    @property
    def num_classes(self) -> int:
        return len(self.names)

    def build(self) -> YoloGS:
        """The model with the deployable weights loaded, in eval mode."""
        model = YoloGS(self.config, self.num_classes, name=self.model)
        model.load_state_dict(self.state_dict)
        return model.eval()


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> Path:
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "model": ckpt.model,
        "config": ckpt.config.to_dict(),
        "num_classes": ckpt.num_classes,
        "names": list(ckpt.names),
        "shapes": list(ckpt.shapes),
        "imgsz": list(ckpt.imgsz),
        "state_dict": ckpt.state_dict,
        **ckpt.extra,
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_checkpoint(path: str | Path) -> Checkpoint:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for truncated / foreign files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e).splitlines()[0][:200]})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an edgegrasp checkpoint (no format={FORMAT!r} key)")
    if payload.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {payload.get('version')} is not supported (expected {VERSION})")
    missing = [k for k in ("model", "config", "names", "shapes", "imgsz", "state_dict") if k not in payload]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}")
    known = {"format", "version", "model", "config", "num_classes", "names", "shapes", "imgsz", "state_dict"}
    return Checkpoint(
        model=payload["model"],
        config=YoloGSConfig.from_dict(payload["config"]),
        names=list(payload["names"]),
        shapes=list(payload["shapes"]),
        imgsz=tuple(payload["imgsz"]),
        state_dict=payload["state_dict"],
        extra={k: v for k, v in payload.items() if k not in known},
        path=path,
    )


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


#: what a deployed checkpoint keeps besides the weights: provenance, not resumable state
PROVENANCE_KEYS = ("epoch", "metrics", "history", "train_args", "best_fitness")


def strip_training_state(ckpt: Checkpoint) -> Checkpoint:
    """A copy without the optimiser, raw (non-EMA) weights and RNG state: a quarter of the size, not resumable."""
    return Checkpoint(
        model=ckpt.model, config=ckpt.config, names=list(ckpt.names), shapes=list(ckpt.shapes), imgsz=ckpt.imgsz,
        state_dict=ckpt.state_dict, extra={k: ckpt.extra[k] for k in PROVENANCE_KEYS if k in ckpt.extra},
    )
