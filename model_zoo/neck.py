"""The ultralight neck: FPN top-down then PAN bottom-up, nearest-neighbour upsampling.

`kind` picks the paper's neck ablation: GSConv2D + GS bottlenecks ("gs"),
Ghost modules ("ghost"), or plain convolutions ("conv").
"""

from __future__ import annotations

import torch
from torch import nn

from edgegrasp.model_zoo.layers import ConvBNAct, GhostConv, GSConv2D, GSCSPLayer

_CONV = {"gs": GSConv2D, "ghost": GhostConv, "conv": ConvBNAct}


class SlimNeck(nn.Module):
    def __init__(self, in_channels: tuple[int, int, int], widths: tuple[int, int, int], depth: int = 1, kind: str = "gs"):
        super().__init__()
        if kind not in _CONV:
            raise ValueError(f"unknown neck kind {kind!r}; expected one of {sorted(_CONV)}")
        conv = _CONV[kind]
        c3, c4, c5 = in_channels
        n3, n4, n5 = widths
        self.up = nn.Upsample(scale_factor=2.0, mode="nearest")
        # top-down
        self.lateral5 = conv(c5, n5, 1, 1)
        self.td4 = GSCSPLayer(n5 + c4, n4, n=depth, kind=kind)
        self.lateral4 = conv(n4, n3, 1, 1)
        self.td3 = GSCSPLayer(n3 + c3, n3, n=depth, kind=kind)
        # bottom-up
        self.down3 = conv(n3, n3, 3, 2)
        self.bu4 = GSCSPLayer(n3 + n3, n4, n=depth, kind=kind)
        self.down4 = conv(n4, n4, 3, 2)
        self.bu5 = GSCSPLayer(n4 + n5, n5, n=depth, kind=kind)
        self.out_channels = (n3, n4, n5)

    def forward(self, feats: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        c3, c4, c5 = feats
        p5 = self.lateral5(c5)
        f4 = self.td4(torch.cat((self.up(p5), c4), dim=1))
        p4 = self.lateral4(f4)
        out3 = self.td3(torch.cat((self.up(p4), c3), dim=1))
        out4 = self.bu4(torch.cat((self.down3(out3), p4), dim=1))
        out5 = self.bu5(torch.cat((self.down4(out4), p5), dim=1))
        return out3, out4, out5
