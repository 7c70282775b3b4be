"""yolov5's detection loss: anchor matching (build_targets), BCE objectness and class, GIoU or Alpha-DIoU box loss."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from train.boxes import box_similarity, iou_xywh

# yolov5's per-level objectness weights for P3, P4, P5 (small objects weigh more).
OBJ_BALANCE = (4.0, 1.0, 0.4)
# A target cell also claims the two nearest neighbour cells (yolov5's "g = 0.5" offsets).
NEIGHBOUR_OFFSET = 0.5


@dataclass(frozen=True)
class LossGains:
    """Loss weights of yolov5's hyp.scratch-low, before its per-level and image-size scaling."""

    box: float = 0.05
    obj: float = 1.0
    cls: float = 0.5
    anchor_t: float = 4.0  # a target matches an anchor whose w/h ratios are all within [1/4, 4]
    alpha: float = 3.0  # Alpha-DIoU power (the paper sets α = 3)


class DetectionLoss:
    """Total loss of a batch: (lbox + lobj + lcls) * batch, and the three parts for logging.

    anchors_grid: (nl, na, 2) anchor w, h in grid units of each level (pixels / stride), as in yolov5's Detect.
    """

    def __init__(self, anchors_grid: torch.Tensor, nc: int, box_loss: str, imgsz: int, gains: LossGains = LossGains()):
        self.anchors = anchors_grid
        self.nl, self.na = anchors_grid.shape[:2]
        self.nc = nc
        self.box_loss = box_loss
        self.gains = gains
        self.balance = OBJ_BALANCE if self.nl == 3 else (4.0, 1.0, 0.25, 0.06, 0.02)[: self.nl]
        # yolov5 scales the gains to the number of levels, classes and the image size.
        levels = 3 / self.nl
        self.w_box = gains.box * levels
        self.w_cls = gains.cls * nc / 80 * levels
        self.w_obj = gains.obj * (imgsz / 640) ** 2 * levels
        self.bce = nn.BCEWithLogitsLoss()

    def __call__(self, preds: list[torch.Tensor], targets: torch.Tensor):
        """preds: per level (B, na, H, W, 5+nc) raw maps; targets: (T, 6) image, cls, cx, cy, w, h (normalised)."""
        device = preds[0].device
        lbox = torch.zeros(1, device=device)
        lobj = torch.zeros(1, device=device)
        lcls = torch.zeros(1, device=device)
        tcls, tbox, indices, anchors = self.build_targets(preds, targets)
        for i, pi in enumerate(preds):
            b, a, gj, gi = indices[i]
            tobj = torch.zeros(pi.shape[:4], dtype=pi.dtype, device=device)  # (B, na, H, W)
            n = b.shape[0]
            if n:
                pxy, pwh, _, pcls = pi[b, a, gj, gi].split((2, 2, 1, self.nc), 1)
                pxy = pxy.sigmoid() * 2 - 0.5
                pwh = (pwh.sigmoid() * 2) ** 2 * anchors[i]
                pbox = torch.cat((pxy, pwh), 1)  # (n, 4) xywh in grid units, relative to the cell
                sim = box_similarity(self.box_loss, pbox, tbox[i], self.gains.alpha)
                lbox += (1.0 - sim).mean()
                # The objectness target is the plain IoU for every box loss, so variants compare fairly
                # (yolov5 uses its box-loss value; with α = 3 that would push confidences down as IoU^3).
                tobj[b, a, gj, gi] = iou_xywh(pbox.detach(), tbox[i]).clamp(0).to(tobj.dtype)
                if self.nc > 1:  # with one class, objectness alone carries the score (as in yolov5)
                    t = torch.zeros_like(pcls)
                    t[torch.arange(n, device=device), tcls[i]] = 1.0
                    lcls += self.bce(pcls, t)
            lobj += self.bce(pi[..., 4], tobj) * self.balance[i]
        lbox *= self.w_box
        lobj *= self.w_obj
        lcls *= self.w_cls
        bs = preds[0].shape[0]
        return (lbox + lobj + lcls) * bs, torch.cat((lbox, lobj, lcls)).detach()

    def build_targets(self, preds: list[torch.Tensor], targets: torch.Tensor):
        """yolov5 anchor matching: each target goes to every anchor within anchor_t and to 3 cells per level.

        Returns per level: class ids (n,), boxes (n, 4) xywh in grid units relative to the cell corner,
        indices (image, anchor, gy, gx), and the matched anchors (n, 2) in grid units.
        """
        device = targets.device
        na, nt = self.na, targets.shape[0]
        tcls, tbox, indices, anch = [], [], [], []
        gain = torch.ones(7, device=device)
        ai = torch.arange(na, device=device).float().view(na, 1).repeat(1, nt)
        targets = torch.cat((targets.repeat(na, 1, 1), ai[..., None]), 2)  # (na, nt, 7): ..., anchor index
        g = NEIGHBOUR_OFFSET
        off = torch.tensor([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1]], device=device).float() * g
        for i in range(self.nl):
            anchors, shape = self.anchors[i].to(device), preds[i].shape
            gain[2:6] = torch.tensor(shape, device=device)[[3, 2, 3, 2]].float()  # normalised -> grid units
            t = targets * gain
            if nt:
                r = t[..., 4:6] / anchors[:, None]  # (na, nt, 2) w, h ratios to each anchor
                keep = torch.max(r, 1 / r).max(2)[0] < self.gains.anchor_t
                t = t[keep]
                gxy = t[:, 2:4]
                gxi = gain[[2, 3]] - gxy  # distance to the far edges
                j, k = ((gxy % 1 < g) & (gxy > 1)).T
                l, m = ((gxi % 1 < g) & (gxi > 1)).T
                sel = torch.stack((torch.ones_like(j), j, k, l, m))
                t = t.repeat((5, 1, 1))[sel]
                offsets = (torch.zeros_like(gxy)[None] + off[:, None])[sel]
            else:
                t = targets[0]
                offsets = 0
            bc, gxy, gwh, a = t.split((2, 2, 2, 1), 1)
            a, (b, c) = a.long().view(-1), bc.long().T
            gij = (gxy - offsets).long()
            gi, gj = gij.T
            gj = gj.clamp(0, shape[2] - 1)
            gi = gi.clamp(0, shape[3] - 1)
            indices.append((b, a, gj, gi))
            tbox.append(torch.cat((gxy - torch.stack((gi, gj), 1), gwh), 1))
            anch.append(anchors[a])
            tcls.append(c)
        return tcls, tbox, indices, anch
