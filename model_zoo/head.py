"""Anchor-free decoupled head (YOLOX style): per level a class branch and a box + objectness branch.

Training mode returns the raw maps the loss needs: per level [N, 4 + 1 + C, H, W]
(box offsets tx, ty, log w, log h in grid units; objectness logit; class logits).
Inference mode returns decoded predictions [N, A, 4 + 1 + C]: cx, cy, w, h
in input pixels and sigmoid probabilities, the exported-model contract.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from edgegrasp.model_zoo.layers import ConvBNAct, DWConv


class DecoupledHead(nn.Module):
    def __init__(
        self,
        num_classes: int,
        in_channels: tuple[int, ...],
        width: int,
        strides: tuple[int, ...] = (8, 16, 32),
        depthwise: bool = True,
    ):
        super().__init__()
        self.num_classes = num_classes
        self.strides = tuple(strides)
        block = DWConv if depthwise else ConvBNAct
        self.stems = nn.ModuleList(ConvBNAct(c, width, 1, 1) for c in in_channels)
        self.cls_convs = nn.ModuleList(nn.Sequential(block(width, width, 3), block(width, width, 3)) for _ in in_channels)
        self.reg_convs = nn.ModuleList(nn.Sequential(block(width, width, 3), block(width, width, 3)) for _ in in_channels)
        # The final 1x1 predictors stay plain convs with bias: export keeps them in float.
        self.cls_preds = nn.ModuleList(nn.Conv2d(width, num_classes, 1) for _ in in_channels)
        self.reg_preds = nn.ModuleList(nn.Conv2d(width, 4, 1) for _ in in_channels)
        self.obj_preds = nn.ModuleList(nn.Conv2d(width, 1, 1) for _ in in_channels)
        self.reset_bias()

    def reset_bias(self, prior: float = 0.01) -> None:
        """Start objectness and class logits at a low prior so early training is not swamped by negatives."""
        b = -math.log((1 - prior) / prior)
        for conv in list(self.cls_preds) + list(self.obj_preds):
            nn.init.constant_(conv.bias, b)

    def forward(self, feats: tuple[torch.Tensor, ...]) -> "list[torch.Tensor] | torch.Tensor":
        outputs = self.forward_raw(feats)
        return outputs if self.training else self.decode(outputs)

    def forward_raw(self, feats: tuple[torch.Tensor, ...]) -> list[torch.Tensor]:
        """Per-level raw maps [N, 4 + 1 + C, H, W], whatever the mode."""
        outputs = []
        for i, x in enumerate(feats):
            x = self.stems[i](x)
            cls_feat = self.cls_convs[i](x)
            reg_feat = self.reg_convs[i](x)
            outputs.append(
                torch.cat((self.reg_preds[i](reg_feat), self.obj_preds[i](reg_feat), self.cls_preds[i](cls_feat)), dim=1)
            )
        return outputs

    def decode(self, outputs: list[torch.Tensor]) -> torch.Tensor:
        raw, grid, stride = flatten_levels(outputs, self.strides)
        xy = (raw[..., :2] + grid) * stride
        wh = torch.exp(raw[..., 2:4]) * stride
        return torch.cat((xy, wh, torch.sigmoid(raw[..., 4:])), dim=-1)


def flatten_levels(
    outputs: list[torch.Tensor], strides: tuple[int, ...]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-level maps [N, ch, H, W] -> raw [N, A, ch], grid cell corners [1, A, 2], strides [1, A, 1].

    Anchors run level by level, row-major within a level: the order of the
    exported model's predictions.
    """
    raws, grids, steps = [], [], []
    for out, s in zip(outputs, strides):
        n, ch, h, w = out.shape
        raws.append(out.flatten(2).transpose(1, 2))
        gy, gx = torch.meshgrid(
            torch.arange(h, device=out.device, dtype=out.dtype),
            torch.arange(w, device=out.device, dtype=out.dtype),
            indexing="ij",
        )
        grids.append(torch.stack((gx, gy), dim=-1).reshape(1, h * w, 2))
        steps.append(torch.full((1, h * w, 1), float(s), device=out.device, dtype=out.dtype))
    return torch.cat(raws, 1), torch.cat(grids, 1), torch.cat(steps, 1)
