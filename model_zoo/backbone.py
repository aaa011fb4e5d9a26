"""Slimmed CSPDarknet backbone (as in YOLOX-tiny) with a Focus stem and SPP."""

from __future__ import annotations

import torch
from torch import nn

from edgegrasp.model_zoo.layers import SPP, ConvBNAct, CSPLayer, Focus


class CSPDarknet(nn.Module):
    """Focus stem, four downsampling stages; returns the stride 8, 16 and 32 maps.

    widths: channels of (stem, stage2, stage3, stage4, stage5);
    depths: bottlenecks in the CSP layers of stages 2..5.
    """

    def __init__(self, widths: tuple[int, int, int, int, int], depths: tuple[int, int, int, int]):
        super().__init__()
        c0, c2, c3, c4, c5 = widths
        n2, n3, n4, n5 = depths
        self.stem = Focus(3, c0, k=3)
        self.dark2 = nn.Sequential(ConvBNAct(c0, c2, 3, 2), CSPLayer(c2, c2, n=n2))
        self.dark3 = nn.Sequential(ConvBNAct(c2, c3, 3, 2), CSPLayer(c3, c3, n=n3))
        self.dark4 = nn.Sequential(ConvBNAct(c3, c4, 3, 2), CSPLayer(c4, c4, n=n4))
        self.dark5 = nn.Sequential(
            ConvBNAct(c4, c5, 3, 2), SPP(c5, c5), CSPLayer(c5, c5, n=n5, shortcut=False)
        )
        self.out_channels = (c3, c4, c5)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.dark2(self.stem(x))
        c3 = self.dark3(x)
        c4 = self.dark4(c3)
        c5 = self.dark5(c4)
        return c3, c4, c5
