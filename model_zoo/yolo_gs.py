"""The YOLO-GS detector: CSPDarknet + SPP backbone, ultralight GS neck, decoupled anchor-free head."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from edgegrasp.model_zoo.backbone import CSPDarknet
from edgegrasp.model_zoo.head import DecoupledHead
from edgegrasp.model_zoo.neck import SlimNeck


@dataclass(frozen=True)
class YoloGSConfig:
    """Everything that defines a variant's architecture (the class count is given at build time)."""

    backbone_widths: tuple[int, int, int, int, int]
    backbone_depths: tuple[int, int, int, int]
    neck_widths: tuple[int, int, int]
    neck_depth: int = 1
    neck_kind: str = "gs"
    head_width: int = 64
    head_depthwise: bool = True
    strides: tuple[int, int, int] = (8, 16, 32)
    #: "silu" (the paper's) or "relu": onnxruntime fuses a ReLU into the INT8 conv before it, while an
    #: INT8 SiLU costs two more integer ops per layer (a third of yolo-gs's INT8 time on this CPU)
    act: str = "silu"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "YoloGSConfig":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


ACTIVATIONS: dict[str, type[nn.Module]] = {"silu": nn.SiLU, "relu": nn.ReLU}


def _swap_activations(module: nn.Module, act: type[nn.Module]) -> None:
    """Replace every SiLU below `module` (the blocks build with SiLU) by `act`."""
    for name, child in module.named_children():
        if isinstance(child, nn.SiLU):
            setattr(module, name, act(inplace=True))
        else:
            _swap_activations(child, act)


class YoloGS(nn.Module):
    """Forward contract shared by every variant.

    Input float [N, 3, H, W] RGB in 0..1, H and W multiples of 32.
    Training mode: list of per-level raw maps [N, 5 + C, H/s, W/s].
    Eval mode: decoded predictions [N, A, 5 + C] (cx, cy, w, h px; obj; classes).
    """

    max_stride = 32

    def __init__(self, config: YoloGSConfig, num_classes: int, name: str = "custom"):
        super().__init__()
        if num_classes < 1:
            raise ValueError(f"num_classes must be at least 1, got {num_classes}")
        if config.act not in ACTIVATIONS:
            raise ValueError(f"unknown activation {config.act!r}; expected one of {', '.join(ACTIVATIONS)}")
        self.config = config
        self.num_classes = num_classes
        self.name = name
        self.backbone = CSPDarknet(config.backbone_widths, config.backbone_depths)
        self.neck = SlimNeck(self.backbone.out_channels, config.neck_widths, config.neck_depth, config.neck_kind)
        self.head = DecoupledHead(
            num_classes, self.neck.out_channels, config.head_width, config.strides, config.head_depthwise
        )
        if config.act != "silu":
            _swap_activations(self, ACTIVATIONS[config.act])

    @property
    def strides(self) -> tuple[int, ...]:
        return self.head.strides

    def forward(self, x: torch.Tensor):
        h, w = x.shape[-2:]
        if not torch.jit.is_tracing() and not torch.compiler.is_compiling() and (h % self.max_stride or w % self.max_stride):
            raise ValueError(f"input size {h}x{w} is not a multiple of {self.max_stride}")
        return self.head(self.neck(self.backbone(x)))
