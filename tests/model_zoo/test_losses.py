"""Box arithmetic, CIoU, SimOTA and the loss on known answers."""

import math

import torch

from edgegrasp.model_zoo.assign import simota_assign
from edgegrasp.model_zoo.boxes import ciou, pairwise_iou
from edgegrasp.model_zoo.losses import DetectionLoss, encode_boxes
import pytest

from edgegrasp.model_zoo.train import class_box_weight_list, lr_at


def test_pairwise_iou_known_values():
    a = torch.tensor([[0.0, 0, 10, 10]])
    b = torch.tensor([[0.0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]])
    assert torch.allclose(pairwise_iou(a, b), torch.tensor([[1.0, 50 / 150, 0.0]]))


def test_ciou_identical_boxes_is_one_and_penalises_distance_and_aspect():
    t = torch.tensor([[0.0, 0, 10, 10]])
    iou, c = ciou(t.clone(), t)
    assert torch.allclose(iou, torch.ones(1)) and torch.allclose(c, torch.ones(1), atol=1e-6)
    # same size, shifted by 10 along x: IoU 0, rho^2 = 100, enclosing diagonal^2 = 20^2 + 10^2
    iou, c = ciou(torch.tensor([[10.0, 0, 20, 10]]), t)
    assert abs(float(iou)) < 1e-6 and abs(float(c) - (-100 / 500)) < 1e-5
    # concentric, different aspect: the v term makes CIoU < IoU
    iou, c = ciou(torch.tensor([[0.0, 2.5, 10, 7.5]]), t)
    v = 4 / math.pi**2 * (math.atan(1) - math.atan(2)) ** 2
    alpha = v / (v - 0.5 + 1)
    assert abs(float(iou) - 0.5) < 1e-6 and abs(float(c) - (0.5 - alpha * v)) < 1e-5


def _anchors(size=64, strides=(8, 16, 32)):
    centers, st = [], []
    for s in strides:
        n = size // s
        ys, xs = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
        centers.append(torch.stack(((xs.flatten() + 0.5) * s, (ys.flatten() + 0.5) * s), 1).float())
        st.append(torch.full((n * n,), float(s)))
    return torch.cat(centers), torch.cat(st)


def test_simota_assigns_anchors_inside_the_box_to_it_only():
    centers, strides = _anchors()
    a = len(centers)
    gt = torch.tensor([[8.0, 8, 40, 40], [44, 44, 60, 60]])
    # predictions: each anchor predicts the gt box it lies in, others predict a tiny box far away
    pred = torch.tensor([[100.0, 100, 101, 101]]).repeat(a, 1)
    for g in range(2):
        inside = (centers[:, 0] > gt[g, 0]) & (centers[:, 0] < gt[g, 2]) & (centers[:, 1] > gt[g, 1]) & (centers[:, 1] < gt[g, 3])
        pred[inside] = gt[g]
    res = simota_assign(pred, torch.zeros(a), torch.zeros(a, 2), centers, strides, gt, torch.tensor([0, 1]))
    assert res.num_fg >= 2
    fg_centers = centers[res.fg_mask]
    for c, g in zip(fg_centers, res.gt_index):
        box = gt[g]
        assert box[0] < c[0] < box[2] and box[1] < c[1] < box[3]
    assert set(res.gt_index.tolist()) == {0, 1}
    assert torch.allclose(res.iou, torch.ones_like(res.iou))


def test_simota_with_no_boxes_assigns_nothing():
    centers, strides = _anchors()
    a = len(centers)
    res = simota_assign(torch.rand(a, 4), torch.zeros(a), torch.zeros(a, 3), centers, strides, torch.zeros(0, 4), torch.zeros(0))
    assert res.num_fg == 0


def test_loss_decreases_when_fitting_one_image():
    torch.manual_seed(0)
    from edgegrasp.model_zoo import build_model

    m = build_model("yolo-gs", 2).train()
    loss = DetectionLoss(2, m.strides)
    x = torch.rand(1, 3, 64, 64)
    targets = [(torch.tensor([[10.0, 12, 40, 44]]), torch.tensor([1]))]
    opt = torch.optim.Adam(m.parameters(), 3e-3)
    first = None
    for _ in range(40):
        items = loss(m(x), targets)
        opt.zero_grad()
        items.total.backward()
        opt.step()
        first = first if first is not None else float(items.total.detach())
    assert float(items.total.detach()) < 0.6 * first


def test_encode_boxes_inverts_the_heads_decode():
    boxes = torch.tensor([[10.0, 20, 50, 28], [100, 100, 180, 300]])
    cells, strides = torch.tensor([[3.0, 2], [8, 12]]), torch.tensor([[8.0], [16.0]])
    raw = encode_boxes(boxes, cells, strides)
    xy, wh = (raw[:, :2] + cells) * strides, torch.exp(raw[:, 2:]) * strides
    assert torch.allclose(torch.cat((xy - wh / 2, xy + wh / 2), 1), boxes, atol=1e-4)
    assert torch.allclose(raw[0], torch.tensor([30 / 8 - 3, 24 / 8 - 2, math.log(5), math.log(1)]))


def _outputs_predicting(box, num_classes=2, size=64, strides=(8, 16, 32)):
    """Training-mode maps in which every anchor predicts `box` exactly."""
    outs = []
    for s in strides:
        n = size // s
        out = torch.zeros(1, 5 + num_classes, n, n)
        ys, xs = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
        cells = torch.stack((xs.flatten(), ys.flatten()), 1).float()
        enc = encode_boxes(box.expand(n * n, 4), cells, torch.full((n * n, 1), float(s)))
        out[0, :4] = enc.T.reshape(4, n, n)
        outs.append(out)
    return outs


def test_l1_term_is_the_mean_absolute_error_of_the_raw_box_outputs():
    box = torch.tensor([[10.0, 12, 40, 44]])
    targets = [(box, torch.tensor([1]))]
    outs = _outputs_predicting(box)
    exact = DetectionLoss(2, (8, 16, 32), l1_weight=1.0)(outs, targets)
    assert exact.l1 < 1e-5 and exact.box < 1e-5
    for o in outs:
        o[0, 0] += 0.1  # every centre 0.1 stride to the right: |error| summed over the 4 outputs is 0.1
    shifted = DetectionLoss(2, (8, 16, 32), l1_weight=1.0)(outs, targets)
    off = DetectionLoss(2, (8, 16, 32))(outs, targets)
    assert abs(shifted.l1 - 0.1) < 1e-5 and off.l1 == 0.0
    assert abs(float(shifted.total) - float(off.total) - 0.1) < 1e-5



def test_class_box_weights_scale_each_truth_class_box_term():
    # Two truth boxes far apart, every anchor predicting a box shifted off both: the box term of each
    # class's anchors is scaled by its factor, and objectness and classes do not change.
    a, b = torch.tensor([4.0, 4, 28, 28]), torch.tensor([36.0, 36, 60, 60])
    targets = [(torch.stack((a, b)), torch.tensor([0, 1]))]
    outs = _outputs_predicting(torch.tensor([[14.0, 14, 38, 38]]))
    plain = DetectionLoss(2, (8, 16, 32))(outs, targets)
    same = DetectionLoss(2, (8, 16, 32), class_box_weights=[1.0, 1.0])(outs, targets)
    assert abs(float(same.total) - float(plain.total)) < 1e-6
    only_a = DetectionLoss(2, (8, 16, 32), class_box_weights=[1.0, 0.0])(outs, targets)
    only_b = DetectionLoss(2, (8, 16, 32), class_box_weights=[0.0, 1.0])(outs, targets)
    assert only_a.box > 0 and only_b.box > 0
    assert abs(only_a.box + only_b.box - plain.box) < 1e-5
    tripled = DetectionLoss(2, (8, 16, 32), class_box_weights=[3.0, 1.0])(outs, targets)
    assert abs(tripled.box - (3 * only_a.box + only_b.box)) < 1e-5
    assert tripled.obj == plain.obj and tripled.cls == plain.cls
    with pytest.raises(ValueError, match="3 entries for 2 classes"):
        DetectionLoss(2, (8, 16, 32), class_box_weights=[1.0, 1.0, 1.0])


def test_class_box_weight_list_names_classes_by_name():
    names = ["plate", "chopsticks", "spoon"]
    assert class_box_weight_list({}, names) is None
    assert class_box_weight_list({"chopsticks": 3, "spoon": 2}, names) == [1.0, 3.0, 2.0]
    with pytest.raises(ValueError, match="chopstick,.*not classes of this dataset"):
        class_box_weight_list({"chopstick": 3, "fork": 1}, names)

def test_lr_schedule_warms_up_then_decays_to_min():
    assert abs(lr_at(0, 100, 10, 1e-3, 1e-5) - 1e-5) < 1e-12
    assert abs(lr_at(10, 100, 10, 1e-3, 1e-5) - 1e-3) < 1e-12
    assert abs(lr_at(100, 100, 10, 1e-3, 1e-5) - 1e-5) < 1e-12
    vals = [lr_at(s, 100, 10, 1e-3, 1e-5) for s in range(10, 101)]
    assert all(a >= b for a, b in zip(vals, vals[1:]))
