"""YOLO-GS training loss: SimOTA assignment, BCE for objectness and classes, CIoU for boxes.

Optionally (`l1_weight` > 0) YOLOX's L1 term on the raw box outputs of the foreground anchors
against the box encoded the way the head decodes it (centre offset from the cell in strides, log of
the side in strides): a per-coordinate pull that does not depend on how much the boxes already
overlap. YOLOX adds it in its final epochs without mosaic, to sharpen boxes that are already close.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from edgegrasp.model_zoo.assign import simota_assign
from edgegrasp.model_zoo.boxes import ciou, cxcywh_to_xyxy
from edgegrasp.model_zoo.head import flatten_levels


@dataclass
class LossItems:
    total: torch.Tensor
    box: float
    obj: float
    cls: float
    num_fg: float
    l1: float = 0.0


class DetectionLoss(nn.Module):
    """loss = box_weight * (1 - CIoU) + BCE(objectness) + BCE(classes, IoU-aware one-hot)
    [+ l1_weight * L1(raw box, encoded box)], over foreground count. `class_box_weights` (one per
    class, default all 1) scales each foreground anchor's CIoU term by its truth class.

    `l1_weight` may be changed between steps (training turns the term on for its final epochs)."""

    def __init__(
        self,
        num_classes: int,
        strides: tuple[int, ...],
        box_weight: float = 5.0,
        l1_weight: float = 0.0,
        class_box_weights: "Sequence[float] | None" = None,
    ):
        super().__init__()
        self.num_classes = num_classes
        self.strides = tuple(strides)
        self.box_weight = box_weight
        self.l1_weight = l1_weight
        if class_box_weights is not None and len(class_box_weights) != num_classes:
            raise ValueError(f"class_box_weights has {len(class_box_weights)} entries for {num_classes} classes")
        # Per class, a factor on each foreground anchor's box term: thin classes whose boxes the grasp
        # stage needs tighter (sticks) can be given more of the network's box capacity.
        self.class_box_weights = None if class_box_weights is None else torch.tensor([float(w) for w in class_box_weights])

    def forward(self, outputs: list[torch.Tensor], targets: list[tuple[torch.Tensor, torch.Tensor]]) -> LossItems:
        """outputs: the model's training-mode maps; targets: per image (boxes xyxy px [M, 4], classes [M])."""
        raw, grid, stride = flatten_levels(outputs, self.strides)
        n = raw.shape[0]
        xy = (raw[..., :2] + grid) * stride
        wh = torch.exp(raw[..., 2:4].clamp(max=8.0)) * stride
        boxes = cxcywh_to_xyxy(torch.cat((xy, wh), -1))
        obj_logit = raw[..., 4]
        cls_logit = raw[..., 5:]
        centers = ((grid + 0.5) * stride)[0]
        anchor_strides = stride[0, :, 0]

        obj_targets = torch.zeros_like(obj_logit)
        fg_boxes, fg_targets, fg_cls_logits, fg_cls_targets = [], [], [], []
        fg_raw, fg_encoded, fg_gt_cls = [], [], []
        for i in range(n):
            gt_boxes, gt_cls = targets[i]
            if gt_boxes.numel() == 0:
                continue
            a = simota_assign(boxes[i].detach(), obj_logit[i].detach(), cls_logit[i].detach(), centers, anchor_strides, gt_boxes, gt_cls)
            if a.num_fg == 0:
                continue
            obj_targets[i, a.fg_mask] = 1.0
            fg_boxes.append(boxes[i, a.fg_mask])
            fg_targets.append(gt_boxes[a.gt_index])
            fg_cls_logits.append(cls_logit[i, a.fg_mask])
            fg_cls = gt_cls[a.gt_index].long()
            fg_cls_targets.append(F.one_hot(fg_cls, self.num_classes).float() * a.iou[:, None])
            if self.class_box_weights is not None:
                fg_gt_cls.append(fg_cls)
            if self.l1_weight > 0:
                fg_raw.append(raw[i, a.fg_mask, :4])
                fg_encoded.append(encode_boxes(gt_boxes[a.gt_index], grid[0, a.fg_mask], stride[0, a.fg_mask]))

        num_fg = max(1.0, float(sum(len(b) for b in fg_boxes)))
        loss_obj = F.binary_cross_entropy_with_logits(obj_logit, obj_targets, reduction="sum") / num_fg
        if fg_boxes:
            _, c = ciou(torch.cat(fg_boxes), torch.cat(fg_targets))
            per_anchor = 1.0 - c
            if self.class_box_weights is not None:
                per_anchor = per_anchor * self.class_box_weights.to(per_anchor)[torch.cat(fg_gt_cls)]
            loss_box = per_anchor.sum() / num_fg
            loss_cls = F.binary_cross_entropy_with_logits(torch.cat(fg_cls_logits), torch.cat(fg_cls_targets), reduction="sum") / num_fg
        else:
            loss_box = raw.sum() * 0.0
            loss_cls = raw.sum() * 0.0
        total = self.box_weight * loss_box + loss_obj + loss_cls
        loss_l1 = 0.0
        if fg_raw:
            l1 = F.l1_loss(torch.cat(fg_raw), torch.cat(fg_encoded), reduction="sum") / num_fg
            total = total + self.l1_weight * l1
            loss_l1 = float(l1.detach())
        return LossItems(total, float(loss_box.detach()), float(loss_obj.detach()), float(loss_cls.detach()), num_fg, loss_l1)


def encode_boxes(boxes_xyxy: torch.Tensor, cells: torch.Tensor, strides: torch.Tensor) -> torch.Tensor:
    """xyxy px [F, 4] -> the raw outputs [F, 4] that decode to them at grid cells [F, 2] with strides [F, 1]:
    the inverse of the decode above (centre = (raw + cell) * stride, side = exp(raw) * stride)."""
    xy = (boxes_xyxy[:, :2] + boxes_xyxy[:, 2:]) / 2
    wh = (boxes_xyxy[:, 2:] - boxes_xyxy[:, :2]).clamp(min=1e-3)
    return torch.cat((xy / strides - cells, torch.log(wh / strides)), -1)
