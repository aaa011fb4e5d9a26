"""Building blocks of the YOLO-GS family, composed explicitly (no registry magic).

Every block is a plain nn.Module with (in_channels, out_channels, ...) first,
in the style of YOLOX's network_blocks.py.
"""

from __future__ import annotations

import torch
from torch import nn


class ConvBNAct(nn.Module):
    """Conv2d (no bias) -> BatchNorm -> SiLU; `act=False` leaves the activation out."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, groups: int = 1, act: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, padding=k // 2, groups=groups, bias=False)
        self.bn = nn.BatchNorm2d(c2, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU(inplace=True) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))


class DWConv(nn.Module):
    """Depthwise k x k then pointwise 1 x 1 (depthwise-separable convolution)."""

    def __init__(self, c1: int, c2: int, k: int = 3, s: int = 1, act: bool = True):
        super().__init__()
        self.dconv = ConvBNAct(c1, c1, k, s, groups=c1, act=act)
        self.pconv = ConvBNAct(c1, c2, 1, 1, act=act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pconv(self.dconv(x))


def channel_shuffle(x: torch.Tensor, groups: int = 2) -> torch.Tensor:
    """Interleave `groups` channel groups, keeping the batch on axis 0.

    [N, C, H, W] -> [N, g, C/g, H, W] -> swap axes 1, 2 -> [N, C, H, W]. The
    GSConv reference shuffles with a permute that moves the batch axis, which
    TensorRT rejects; this form never touches axis 0.
    """
    n, c, h, w = x.shape
    return x.reshape(n, groups, c // groups, h, w).transpose(1, 2).reshape(n, c, h, w)


class GhostConv(nn.Module):
    """Ghost module: a dense conv makes half the channels, a cheap 5x5 depthwise conv the other half."""

    shuffle = False

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, act: bool = True):
        super().__init__()
        if c2 % 2:
            raise ValueError(f"{type(self).__name__} needs an even number of output channels, got {c2}")
        c_ = c2 // 2
        self.primary = ConvBNAct(c1, c_, k, s, act=act)
        self.cheap = ConvBNAct(c_, c_, 5, 1, groups=c_, act=act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.primary(x)
        y = torch.cat((y, self.cheap(y)), dim=1)
        return channel_shuffle(y, 2) if self.shuffle else y


class GSConv2D(GhostConv):
    """GhostShuffle convolution: the Ghost module followed by a 2-group channel shuffle.

    The shuffle mixes the dense half's information into the depthwise half so
    the next layer sees both kinds of features in every channel group.
    """

    shuffle = True


class GSBottleneck(nn.Module):
    """Two stacked GSConv2D (1x1 then 3x3) with a residual add (1x1 projection when widths differ)."""

    def __init__(self, c1: int, c2: int, e: float = 0.5, conv: type[nn.Module] = GSConv2D):
        super().__init__()
        c_ = _even(c2 * e)
        self.conv1 = conv(c1, c_, 1, 1)
        self.conv2 = conv(c_, c2, 3, 1, act=False)
        self.shortcut = nn.Identity() if c1 == c2 else ConvBNAct(c1, c2, 1, 1, act=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.conv1(x)) + self.shortcut(x)


class Bottleneck(nn.Module):
    """The CSPDarknet residual bottleneck: 1x1 then 3x3 dense convs, optional shortcut."""

    def __init__(self, c1: int, c2: int, shortcut: bool = True, e: float = 1.0):
        super().__init__()
        c_ = int(c2 * e)
        self.conv1 = ConvBNAct(c1, c_, 1, 1)
        self.conv2 = ConvBNAct(c_, c2, 3, 1)
        self.use_add = shortcut and c1 == c2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv2(self.conv1(x))
        return y + x if self.use_add else y


class CSPLayer(nn.Module):
    """Cross-stage partial layer: half the channels go through n bottlenecks, half bypass, then fuse."""

    def __init__(self, c1: int, c2: int, n: int = 1, shortcut: bool = True, e: float = 0.5):
        super().__init__()
        c_ = int(c2 * e)
        self.conv1 = ConvBNAct(c1, c_, 1, 1)
        self.conv2 = ConvBNAct(c1, c_, 1, 1)
        self.m = nn.Sequential(*(Bottleneck(c_, c_, shortcut, 1.0) for _ in range(n)))
        self.conv3 = ConvBNAct(2 * c_, c2, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv3(torch.cat((self.m(self.conv1(x)), self.conv2(x)), dim=1))


class GSCSPLayer(nn.Module):
    """The neck's CSP block (slim-neck's VoV-GSCSP): n GS bottlenecks on one half, a bypass on the other.

    `bottleneck` selects the neck ablation: GSBottleneck with GSConv2D (yolo-gs),
    with GhostConv (yolo-gs-ghost), or the dense Bottleneck (yolo-gs-conv).
    """

    def __init__(self, c1: int, c2: int, n: int = 1, kind: str = "gs", e: float = 0.5):
        super().__init__()
        c_ = int(c2 * e)
        self.conv1 = ConvBNAct(c1, c_, 1, 1)
        self.conv2 = ConvBNAct(c1, c_, 1, 1)
        if kind == "gs":
            blocks = [GSBottleneck(c_, c_, conv=GSConv2D) for _ in range(n)]
        elif kind == "ghost":
            blocks = [GSBottleneck(c_, c_, conv=GhostConv) for _ in range(n)]
        elif kind == "conv":
            blocks = [Bottleneck(c_, c_, shortcut=True) for _ in range(n)]
        else:
            raise ValueError(f"unknown neck block kind {kind!r}; expected gs, ghost or conv")
        self.m = nn.Sequential(*blocks)
        self.conv3 = ConvBNAct(2 * c_, c2, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv3(torch.cat((self.m(self.conv1(x)), self.conv2(x)), dim=1))


class Focus(nn.Module):
    """Space-to-depth stem: four pixel-phase slices stacked on channels, then a conv.

    Slice order follows YOLOX: (even row, even col), (odd row, even col),
    (even row, odd col), (odd row, odd col).
    """

    def __init__(self, c1: int, c2: int, k: int = 3, s: int = 1):
        super().__init__()
        self.conv = ConvBNAct(c1 * 4, c2, k, s)

    @staticmethod
    def space_to_depth(x: torch.Tensor) -> torch.Tensor:
        return torch.cat(
            (x[..., ::2, ::2], x[..., 1::2, ::2], x[..., ::2, 1::2], x[..., 1::2, 1::2]), dim=1
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(self.space_to_depth(x))


class SPP(nn.Module):
    """Spatial pyramid pooling: 5, 9, 13 max pools (stride 1) concatenated with their input.

    A 1x1 conv halves the channels first and another fuses the 4 branches, as
    in YOLOX's SPPBottleneck.
    """

    def __init__(self, c1: int, c2: int, kernels: tuple[int, ...] = (5, 9, 13)):
        super().__init__()
        c_ = c1 // 2
        self.conv1 = ConvBNAct(c1, c_, 1, 1)
        self.pools = nn.ModuleList(nn.MaxPool2d(k, stride=1, padding=k // 2) for k in kernels)
        self.conv2 = ConvBNAct(c_ * (len(kernels) + 1), c2, 1, 1)

    @staticmethod
    def pyramid(x: torch.Tensor, pools: nn.ModuleList) -> torch.Tensor:
        return torch.cat([x] + [p(x) for p in pools], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.pyramid(self.conv1(x), self.pools))


def _even(x: float) -> int:
    return max(2, int(round(x / 2)) * 2)
