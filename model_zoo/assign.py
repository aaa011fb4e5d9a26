"""SimOTA-style dynamic label assignment (YOLOX, Ge et al. 2021).

For each ground-truth box, candidate anchors are those whose centre lies in
the box or within `center_radius` strides of its centre. The cost of pairing
an anchor with a box is the classification BCE plus 3 * -log(IoU) (plus a
large penalty outside the candidate region); each box takes its k cheapest
anchors, k being the (floored) sum of its 10 best IoUs, and an anchor claimed
by several boxes keeps the cheapest.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from edgegrasp.model_zoo.boxes import pairwise_iou


@dataclass
class Assignment:
    fg_mask: torch.Tensor  # [A] bool: anchors assigned to some box
    gt_index: torch.Tensor  # [F] index of the box each foreground anchor predicts
    iou: torch.Tensor  # [F] IoU of each foreground prediction with its box

    @property
    def num_fg(self) -> int:
        return int(self.fg_mask.sum())


@torch.no_grad()
def simota_assign(
    pred_boxes: torch.Tensor,
    pred_obj: torch.Tensor,
    pred_cls: torch.Tensor,
    anchor_centers: torch.Tensor,
    anchor_strides: torch.Tensor,
    gt_boxes: torch.Tensor,
    gt_classes: torch.Tensor,
    center_radius: float = 2.5,
    topk_iou: int = 10,
) -> Assignment:
    """Assign anchors of one image.

    pred_boxes [A, 4] xyxy px; pred_obj [A] and pred_cls [A, C] logits;
    anchor_centers [A, 2] px; anchor_strides [A]; gt_boxes [M, 4] xyxy px;
    gt_classes [M] int.
    """
    num_anchors = pred_boxes.shape[0]
    m = gt_boxes.shape[0]
    if m == 0:
        empty = torch.zeros(0, dtype=torch.long, device=pred_boxes.device)
        return Assignment(torch.zeros(num_anchors, dtype=torch.bool, device=pred_boxes.device), empty, empty.float())

    ax, ay = anchor_centers[:, 0], anchor_centers[:, 1]
    in_box = (
        (ax[None] > gt_boxes[:, 0:1]) & (ax[None] < gt_boxes[:, 2:3]) & (ay[None] > gt_boxes[:, 1:2]) & (ay[None] < gt_boxes[:, 3:4])
    )  # [M, A]
    gcx = (gt_boxes[:, 0] + gt_boxes[:, 2]) / 2
    gcy = (gt_boxes[:, 1] + gt_boxes[:, 3]) / 2
    r = center_radius * anchor_strides[None]
    in_center = ((ax[None] - gcx[:, None]).abs() < r) & ((ay[None] - gcy[:, None]).abs() < r)
    candidate = (in_box | in_center).any(0)  # [A]
    both = (in_box & in_center)[:, candidate]  # [M, Ac]

    cand_idx = candidate.nonzero(as_tuple=True)[0]
    if cand_idx.numel() == 0:
        empty = torch.zeros(0, dtype=torch.long, device=pred_boxes.device)
        return Assignment(torch.zeros(num_anchors, dtype=torch.bool, device=pred_boxes.device), empty, empty.float())

    ious = pairwise_iou(gt_boxes, pred_boxes[cand_idx])  # [M, Ac]
    iou_cost = -torch.log(ious + 1e-8)
    scores = (pred_cls[cand_idx].float().sigmoid() * pred_obj[cand_idx, None].float().sigmoid()).sqrt()  # [Ac, C]
    target = F.one_hot(gt_classes.long(), pred_cls.shape[1]).float()  # [M, C]
    cls_cost = F.binary_cross_entropy(
        scores[None].expand(m, -1, -1).clamp(1e-6, 1 - 1e-6), target[:, None].expand(-1, scores.shape[0], -1), reduction="none"
    ).sum(-1)
    cost = cls_cost + 3.0 * iou_cost + 1e5 * (~both).float()

    # dynamic k per box
    k = min(topk_iou, ious.shape[1])
    dynamic_k = ious.topk(k, dim=1).values.sum(1).int().clamp(min=1)
    matching = torch.zeros_like(cost, dtype=torch.bool)
    for g in range(m):
        idx = cost[g].topk(int(dynamic_k[g]), largest=False).indices
        matching[g, idx] = True
    multi = matching.sum(0) > 1
    if multi.any():
        best = cost[:, multi].argmin(0)
        matching[:, multi] = False
        matching[best, multi.nonzero(as_tuple=True)[0]] = True
    fg_cand = matching.any(0)
    gt_index = matching[:, fg_cand].float().argmax(0)
    fg_mask = torch.zeros(num_anchors, dtype=torch.bool, device=pred_boxes.device)
    fg_mask[cand_idx[fg_cand]] = True
    iou = (ious * matching.float()).sum(0)[fg_cand]
    return Assignment(fg_mask, gt_index, iou)
