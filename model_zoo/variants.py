"""The model zoo: one line per variant, a typed config each.

`yolo-gs` reproduces the paper's size (0.606 M parameters, 2.131 GFLOPs at
416x416 with 20 classes); `-relu` is the same net with ReLU activations
(for CPUs, where INT8 SiLU is costly); `-ghost` and `-conv` are its neck ablation (same
backbone and head, Ghost modules or plain convs in the neck); `-s` and `-m`
scale width and depth for users with more compute.
"""

from __future__ import annotations

from dataclasses import dataclass

from edgegrasp.model_zoo.yolo_gs import YoloGS, YoloGSConfig


@dataclass(frozen=True)
class Variant:
    name: str
    config: YoloGSConfig
    description: str


# Channels are heavy at high resolution (Focus stem and stride-4 stage at 32
# and 64) and light at stride 32 (120): that is how the paper's model spends
# 2.1 GFLOPs on only 0.6 M parameters.
_BASE = dict(
    backbone_widths=(32, 64, 64, 96, 120),
    backbone_depths=(2, 1, 1, 1),
    neck_widths=(48, 64, 96),
    neck_depth=1,
    head_width=64,
    head_depthwise=True,
)
_S = dict(
    backbone_widths=(48, 96, 96, 144, 176),
    backbone_depths=(2, 2, 2, 1),
    neck_widths=(72, 96, 144),
    neck_depth=1,
    head_width=96,
    head_depthwise=True,
)
_M = dict(
    backbone_widths=(64, 128, 128, 192, 240),
    backbone_depths=(3, 3, 3, 1),
    neck_widths=(96, 128, 192),
    neck_depth=2,
    head_width=128,
    head_depthwise=True,
)

VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("yolo-gs", YoloGSConfig(**_BASE, neck_kind="gs"), "the paper's model: GSConv2D neck"),
        Variant("yolo-gs-relu", YoloGSConfig(**_BASE, neck_kind="gs", act="relu"),
                "yolo-gs with ReLU for SiLU (faster INT8 on CPUs)"),
        Variant("yolo-gs-ghost", YoloGSConfig(**_BASE, neck_kind="ghost"), "neck ablation: Ghost modules, no shuffle"),
        Variant("yolo-gs-conv", YoloGSConfig(**_BASE, neck_kind="conv"), "neck ablation: plain convolutions"),
        Variant("yolo-gs-s", YoloGSConfig(**_S, neck_kind="gs"), "1.5x wider, deeper backbone"),
        Variant("yolo-gs-m", YoloGSConfig(**_M, neck_kind="gs"), "2x wider, deeper backbone and neck"),
    )
}


def get_variant(name: str) -> Variant:
    try:
        return VARIANTS[name]
    except KeyError:
        raise KeyError(f"unknown model {name!r}; known: {', '.join(VARIANTS)}") from None


def build_model(name: str, num_classes: int) -> YoloGS:
    v = get_variant(name)
    return YoloGS(v.config, num_classes, name=v.name)
