"""Box losses against hand-computed values, and yolov5 anchor matching on hand-placed targets."""

import math

import pytest
import torch

from train.boxes import alpha_diou_xywh, box_similarity, giou_xywh, iou_xywh
from train.loss import DetectionLoss


def t(*rows):
    return torch.tensor(rows, dtype=torch.float64)


# box A: centre (0, 0), 2 x 2  -> corners (-1, -1)..(1, 1)
# box B: centre (1, 0), 2 x 2  -> corners (0, -1)..(2, 1)
# intersection 1 x 2 = 2, union 4 + 4 - 2 = 6, IoU = 1/3
# enclosing box (-1, -1)..(2, 1): 3 x 2, area 6, diagonal^2 = 9 + 4 = 13; centre distance^2 = 1
A, B = t([0, 0, 2, 2]), t([1, 0, 2, 2])


def test_iou_and_giou_by_hand():
    assert iou_xywh(A, B).item() == pytest.approx(1 / 3, abs=1e-6)
    assert giou_xywh(A, B).item() == pytest.approx(1 / 3, abs=1e-6)  # enclosing area = union: no penalty
    # C: centre (3, 0) -> corners (2, -1)..(4, 1): disjoint from A; enclosing (-1, -1)..(4, 1) = 10, union 8
    C = t([3, 0, 2, 2])
    assert giou_xywh(A, C).item() == pytest.approx(0 - (10 - 8) / 10, abs=1e-6)
    assert 1 - giou_xywh(A, C).item() == pytest.approx(1.2, abs=1e-6)  # the GIoU loss


def test_alpha_diou_by_hand_alpha_3():
    expected = (1 / 3) ** 3 - (1 / 13) ** 3  # IoU^3 - (rho^2 / c^2)^3
    assert alpha_diou_xywh(A, B, alpha=3).item() == pytest.approx(expected, abs=1e-6)
    assert 1 - box_similarity("alphadiou", A, B).item() == pytest.approx(1 - expected, abs=1e-6)  # default α = 3


def test_alpha_1_is_plain_diou():
    assert alpha_diou_xywh(A, B, alpha=1).item() == pytest.approx(1 / 3 - 1 / 13, abs=1e-6)
    g = torch.Generator().manual_seed(0)
    b1 = torch.cat([torch.rand(200, 2, generator=g) * 10, torch.rand(200, 2, generator=g) * 4 + 0.1], 1).double()
    b2 = torch.cat([torch.rand(200, 2, generator=g) * 10, torch.rand(200, 2, generator=g) * 4 + 0.1], 1).double()
    # DIoU written out independently: IoU - |c1 - c2|^2 / diag(enclosing)^2
    x11, y11, x12, y12 = b1[:, 0] - b1[:, 2] / 2, b1[:, 1] - b1[:, 3] / 2, b1[:, 0] + b1[:, 2] / 2, b1[:, 1] + b1[:, 3] / 2
    x21, y21, x22, y22 = b2[:, 0] - b2[:, 2] / 2, b2[:, 1] - b2[:, 3] / 2, b2[:, 0] + b2[:, 2] / 2, b2[:, 1] + b2[:, 3] / 2
    iw = (torch.minimum(x12, x22) - torch.maximum(x11, x21)).clamp(min=0)
    ih = (torch.minimum(y12, y22) - torch.maximum(y11, y21)).clamp(min=0)
    iou = iw * ih / (b1[:, 2] * b1[:, 3] + b2[:, 2] * b2[:, 3] - iw * ih)
    diag2 = (torch.maximum(x12, x22) - torch.minimum(x11, x21)) ** 2 + (torch.maximum(y12, y22) - torch.minimum(y11, y21)) ** 2
    diou = iou - ((b1[:, :2] - b2[:, :2]) ** 2).sum(1) / diag2
    assert torch.allclose(alpha_diou_xywh(b1, b2, alpha=1), diou, atol=1e-6)


def test_identical_boxes_have_zero_loss_and_unknown_loss_is_refused():
    for kind in ("giou", "alphadiou"):
        assert 1 - box_similarity(kind, A, A).item() == pytest.approx(0, abs=1e-6)
    with pytest.raises(ValueError):
        box_similarity("ciou", A, B)


def _loss(nc=1, box="giou"):
    anchors_px = torch.tensor([[10, 13, 16, 30, 33, 23], [30, 61, 62, 45, 59, 119], [116, 90, 156, 198, 373, 326]],
                              dtype=torch.float32).view(3, 3, 2)
    strides = torch.tensor([8.0, 16.0, 32.0]).view(3, 1, 1)
    return DetectionLoss(anchors_px / strides, nc, box, imgsz=256)


def _preds(bs=2, size=256, nc=1):
    return [torch.zeros(bs, 3, size // s, size // s, 5 + nc) for s in (8, 16, 32)]


def test_build_targets_picks_anchors_and_three_cells():
    loss = _loss()
    # one 32 x 32 px box centred at (102, 58) px on a 256 image, in image 1
    target = torch.tensor([[1, 0, 102 / 256, 58 / 256, 32 / 256, 32 / 256]])
    tcls, tbox, indices, anchors = loss.build_targets(_preds(), target)
    # P3 (stride 8): the box is 4 x 4 grid units; anchors 1.25x1.625, 2x3.75, 4.125x2.875 are all within ratio 4
    b, a, gj, gi = indices[0]
    assert sorted(a.tolist()) == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    # centre (12.75, 7.25) cells: its own (12, 7), the right one (x frac > .5) and the upper one (y frac < .5)
    assert sorted(set(zip(gi.tolist(), gj.tolist()))) == [(12, 6), (12, 7), (13, 7)]
    assert (b == 1).all() and (tcls[0] == 0).all()
    # tbox xy is relative to each chosen cell's corner (so in -0.5..1.5), wh in grid units
    own = (gi == 12) & (gj == 7)
    assert torch.allclose(tbox[0][own][:, :2], torch.tensor([0.75, 0.25]).expand(3, 2))
    right = gi == 13
    assert torch.allclose(tbox[0][right][:, :2], torch.tensor([-0.25, 0.25]).expand(3, 2))
    assert torch.allclose(tbox[0][:, 2:], torch.tensor([4.0, 4.0]).expand(9, 2))
    # P5 (stride 32): 1 x 1 grid units vs anchors 3.6x2.8 .. 11.7x10.2: only anchor 0 (3.6 < 4) is within ratio 4
    assert sorted(set(indices[2][1].tolist())) == [0]
    assert torch.allclose(anchors[2], torch.tensor([116 / 32, 90 / 32]).expand(len(anchors[2]), 2))


def test_loss_is_lower_for_better_predictions_and_counts_batch():
    loss = _loss(box="alphadiou")
    target = torch.tensor([[0, 0, 0.5, 0.5, 0.25, 0.25]])
    bad = _preds(bs=1)
    total_bad, parts_bad = loss(bad, target)
    good = _preds(bs=1)
    _, _, indices, _ = loss.build_targets(good, target)
    for level, (b, a, gj, gi) in enumerate(indices):
        good[level][..., 4] = -8.0  # confident background everywhere...
        good[level][b, a, gj, gi, 4] = 4.0  # ...and confident objects where the targets are
    total_good, parts_good = loss(good, target)
    assert parts_good[1] < parts_bad[1]
    assert parts_bad[2] == 0  # one class: no class loss, as yolov5
    assert math.isclose(total_bad.item(), parts_bad.sum().item() * 1, rel_tol=1e-6)  # times batch size 1
