"""IoU-family box similarities for the box loss: IoU, GIoU, DIoU and Alpha-DIoU, on xywh tensors."""

from __future__ import annotations

import torch

EPS = 1e-7


def _terms(box1: torch.Tensor, box2: torch.Tensor, eps: float):
    """IoU, enclosing-box width/height and squared centre distance of (N, 4) xywh boxes."""
    (x1, y1, w1, h1), (x2, y2, w2, h2) = box1.unbind(-1), box2.unbind(-1)
    b1x1, b1x2, b1y1, b1y2 = x1 - w1 / 2, x1 + w1 / 2, y1 - h1 / 2, y1 + h1 / 2
    b2x1, b2x2, b2y1, b2y2 = x2 - w2 / 2, x2 + w2 / 2, y2 - h2 / 2, y2 + h2 / 2
    inter = (torch.min(b1x2, b2x2) - torch.max(b1x1, b2x1)).clamp(0) * (
        torch.min(b1y2, b2y2) - torch.max(b1y1, b2y1)
    ).clamp(0)
    union = w1 * h1 + w2 * h2 - inter + eps
    iou = inter / union
    cw = torch.max(b1x2, b2x2) - torch.min(b1x1, b2x1)  # enclosing box width
    ch = torch.max(b1y2, b2y2) - torch.min(b1y1, b2y1)
    rho2 = (x2 - x1) ** 2 + (y2 - y1) ** 2  # squared distance of the centres
    return iou, union, cw, ch, rho2


def iou_xywh(box1: torch.Tensor, box2: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """Plain IoU of matching rows of two (N, 4) xywh tensors -> (N,)."""
    return _terms(box1, box2, eps)[0]


def giou_xywh(box1: torch.Tensor, box2: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """GIoU = IoU - (C - U) / C with C the enclosing box area (Rezatofighi et al. 2019) -> (N,)."""
    iou, union, cw, ch, _ = _terms(box1, box2, eps)
    c_area = cw * ch + eps
    return iou - (c_area - union) / c_area


def alpha_diou_xywh(box1: torch.Tensor, box2: torch.Tensor, alpha: float = 3.0, eps: float = EPS) -> torch.Tensor:
    """IoU^α - ρ^2α(b, b_gt) / c^2α: the similarity whose 1 - value is the paper's Alpha-DIoU loss -> (N,).

    With alpha = 1 this is DIoU (Zheng et al. 2020): IoU - ρ²/c², c the enclosing box diagonal.
    """
    iou, _, cw, ch, rho2 = _terms(box1, box2, eps)
    c2 = cw**2 + ch**2 + eps
    return iou**alpha - (rho2 / c2) ** alpha


def box_similarity(kind: str, box1: torch.Tensor, box2: torch.Tensor, alpha: float = 3.0) -> torch.Tensor:
    """The similarity named by a variant's `box_loss` ("giou" or "alphadiou"); the loss is 1 - it."""
    if kind == "giou":
        return giou_xywh(box1, box2)
    if kind == "alphadiou":
        return alpha_diou_xywh(box1, box2, alpha)
    raise ValueError(f"unknown box loss {kind!r}; expected 'giou' or 'alphadiou'")
