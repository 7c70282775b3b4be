"""Parameter and FLOP counts, computed on the meta device (shapes only, no memory, no arithmetic).

GFLOPs follow yolov5's convention (thop): 2 x the multiply-accumulates of every Conv2d, counted for one image.
BatchNorm, activations, pooling, upsampling and the Detect decode are not counted, so the figure is the same for
the fused and unfused model. yolov5 reports YOLOv5s (nc=80) at 16.5 GFLOPs at 640 by this rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from models.variants import PAPER_TABLE2
from models.yolo import DetectionModel, build_model


@dataclass(frozen=True)
class ModelProfile:
    variant: str
    scale: str
    nc: int
    params: int
    gflops_640: float
    box_loss: str
    paper_row: int | None  # the Table 2 row this model is compared with (nc = 1 only), else None
    paper_params: int | None  # that row's parameter count

    @property
    def paper_match(self) -> bool | None:
        """True when the count equals the paper's, None when there is no paper figure to compare with."""
        return None if self.paper_params is None else self.params == self.paper_params


def count_params(model: nn.Module) -> int:
    """Number of parameters (BatchNorm running statistics and anchors are buffers, not counted)."""
    return sum(p.numel() for p in model.parameters())


def conv_gflops(model: DetectionModel, imgsz: tuple[int, int] = (640, 640)) -> float:
    """2 x Conv2d MACs of one forward pass at (H, W), in units of 1e9."""
    macs = 0

    def hook(conv: nn.Conv2d, _inputs, output: torch.Tensor) -> None:
        nonlocal macs
        k = conv.kernel_size[0] * conv.kernel_size[1]
        macs += output.numel() // output.shape[0] * (conv.in_channels // conv.groups) * k

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    device = next(model.parameters()).device
    was_training = model.training
    try:
        model.eval()
        with torch.no_grad():
            model(torch.empty(1, 3, *imgsz, device=device))
    finally:
        model.train(was_training)
        for h in handles:
            h.remove()
    return 2 * macs / 1e9


def profile(variant: str, scale: str, nc: int = 1) -> ModelProfile:
    """Build the model on the meta device and count it; the paper's figure rides along for nc = 1."""
    with torch.device("meta"):
        model = build_model(variant, scale, nc=nc)
    paper = PAPER_TABLE2.get((variant, scale)) if nc == 1 else None
    return ModelProfile(variant, scale, nc, count_params(model), round(conv_gflops(model), 3), model.spec.box_loss,
                        paper.row if paper else None, paper.params if paper else None)
