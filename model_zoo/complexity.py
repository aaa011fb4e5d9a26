"""Parameter and FLOP counts from torch's own counter (2 FLOPs per multiply-add)."""

from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode


def count_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def count_flops(model: torch.nn.Module, imgsz: tuple[int, int]) -> int:
    """FLOPs of one eval-mode forward pass on a 1 x 3 x H x W input."""
    was_training = model.training
    model.eval()
    try:
        x = torch.zeros(1, 3, *imgsz)
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            model(x)
        return int(counter.get_total_flops())
    finally:
        model.train(was_training)
