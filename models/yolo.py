"""Model assembly: a ModelSpec (models.variants) becomes a DetectionModel.

Interface (the training side and export build on this):

    model = build_model("all", "s", nc=1, names=["carton"])   # -> DetectionModel
    model.train(); raw = model(x)      # list, per level: (B, na, H/stride, W/stride, 5+nc), undecoded logits
    model.eval();  pred = model(x)     # (B, N, 5+nc): xywh in input pixels, objectness, class scores (sigmoided)
    model.forward_raw(x)               # the raw list in either mode; model.detect.decode(raw) -> pred

`model.stride` is (nl,) float (8, 16, 32[, 64]); `model.detect.anchors` is (nl, na, 2) in stride units, as
yolov5 stores it (pixels = anchors * stride). `model.names` is a list of class names, `model.spec` the frozen
ModelSpec (its `box_loss` says which box loss training uses). State-dict keys are yolov5's (`model.{i}....`).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from models.blocks import C3, SPPF, Bottleneck, C3Ghost, Concat, Conv, CoordAtt, DWConv, GhostBottleneck, GhostConv
from models.variants import Layer, ModelSpec, model_spec

# Block names usable in a layer table. Channel-carrying blocks take (c1, c2, *args); CSP blocks also take n.
BLOCKS: dict[str, type[nn.Module]] = {
    "Conv": Conv,
    "DWConv": DWConv,
    "GhostConv": GhostConv,
    "Bottleneck": Bottleneck,
    "GhostBottleneck": GhostBottleneck,
    "C3": C3,
    "C3Ghost": C3Ghost,
    "SPPF": SPPF,
    "CoordAtt": CoordAtt,
    "Concat": Concat,
    "Upsample": nn.Upsample,
}
CHANNEL_BLOCKS = {"Conv", "DWConv", "GhostConv", "Bottleneck", "GhostBottleneck", "C3", "C3Ghost", "SPPF", "CoordAtt"}
CSP_BLOCKS = {"C3", "C3Ghost"}


def default_names(nc: int) -> list[str]:
    """Class names when none are given: the single class is a carton."""
    return ["carton"] if nc == 1 else [f"class{i}" for i in range(nc)]


def make_divisible(x: float, divisor: int = 8) -> int:
    """Round channel counts up to a multiple of 8, as yolov5 does."""
    return int(math.ceil(x / divisor) * divisor)


class Detect(nn.Module):
    """Per-level 1x1 conv to na*(5+nc) channels, decoded with yolov5's v6 formulas in eval mode."""

    def __init__(self, nc: int, anchors_px: tuple[tuple[int, ...], ...], ch: tuple[int, ...], strides: tuple[int, ...]):
        super().__init__()
        self.nc = nc
        self.no = nc + 5  # outputs per anchor: x, y, w, h, obj, cls...
        self.nl = len(anchors_px)
        self.na = len(anchors_px[0]) // 2
        self.strides = tuple(int(s) for s in strides)  # python ints, for code that must not touch tensor data
        stride = torch.tensor(strides, dtype=torch.float32)
        # yolov5 keeps anchors in stride units in the state dict (`model.{i}.anchors`); stride is not saved.
        anchors = torch.tensor(anchors_px, dtype=torch.float32).view(self.nl, -1, 2) / stride.view(-1, 1, 1)
        self.register_buffer("anchors", anchors)  # (nl, na, 2)
        self.register_buffer("stride", stride, persistent=False)  # (nl,)
        self.m = nn.ModuleList(nn.Conv2d(c, self.no * self.na, 1) for c in ch)

    def forward(self, feats: list[torch.Tensor]) -> list[torch.Tensor] | torch.Tensor:
        raw = self.raw(feats)
        return raw if self.training else self.decode(raw)

    def raw(self, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        """Per level (B, na, H, W, no) logits."""
        out = []
        for i, conv in enumerate(self.m):
            y = conv(feats[i])  # (B, na*no, H, W)
            bs, _, ny, nx = y.shape
            out.append(y.view(bs, self.na, self.no, ny, nx).permute(0, 1, 3, 4, 2).contiguous())
        return out

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """(B, N, no): xy = (2 sigmoid - 0.5 + cell) * stride, wh = (2 sigmoid)^2 * anchor_px, scores sigmoided."""
        z = []
        for i, y in enumerate(raw):
            bs, _, ny, nx, _ = y.shape
            grid, anchor_grid = self._make_grid(nx, ny, i, y.dtype, y.device)
            xy, wh, conf = y.sigmoid().split((2, 2, self.nc + 1), 4)
            xy = (xy * 2 + grid) * self.stride[i]
            wh = (wh * 2) ** 2 * anchor_grid
            z.append(torch.cat((xy, wh, conf), 4).view(bs, self.na * ny * nx, self.no))
        return torch.cat(z, 1)

    def _make_grid(self, nx: int, ny: int, i: int, dtype: torch.dtype, device: torch.device):
        shape = (1, self.na, ny, nx, 2)
        yv, xv = torch.meshgrid(
            torch.arange(ny, device=device, dtype=dtype), torch.arange(nx, device=device, dtype=dtype), indexing="ij"
        )
        grid = torch.stack((xv, yv), 2).expand(shape) - 0.5  # cell offsets; -0.5 makes xy*2 span (-0.5, 1.5)
        anchor_grid = (self.anchors[i] * self.stride[i]).view(1, self.na, 1, 1, 2).expand(shape).to(dtype)
        return grid, anchor_grid


class DetectionModel(nn.Module):
    """A yolov5-layout detector: `self.model` is the nn.Sequential of layers whose indices are the state-dict keys."""

    def __init__(self, spec: ModelSpec, nc: int = 1, names: list[str] | None = None):
        super().__init__()
        if nc < 1:
            raise ValueError(f"nc must be >= 1, got {nc}")
        names = list(names) if names is not None else default_names(nc)
        if len(names) != nc:
            raise ValueError(f"{len(names)} class names for nc={nc}")
        self.spec = spec
        self.nc = nc
        self.names = names
        self.yaml = spec.to_yolov5_dict(nc)  # what yolov5 keeps as `model.yaml`; used to match yolov5 checkpoints
        self.model, self.save = _parse_layers(spec, nc)
        self._initialize_biases()

    @property
    def detect(self) -> Detect:
        return self.model[-1]

    @property
    def stride(self) -> torch.Tensor:
        return self.detect.stride

    def forward(self, x: torch.Tensor) -> list[torch.Tensor] | torch.Tensor:
        """(B, 3, H, W) 0..1 RGB -> raw per-level maps (training) or decoded (B, N, 5+nc) (eval)."""
        return self.detect(self._features(x))

    def forward_raw(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Raw per-level maps (B, na, H/s, W/s, 5+nc) whatever the mode."""
        return self.detect.raw(self._features(x))

    def _features(self, x: torch.Tensor) -> list[torch.Tensor]:
        outputs: list[torch.Tensor | None] = []
        for m in self.model[:-1]:
            if m.f != -1:
                x = outputs[m.f] if isinstance(m.f, int) else [x if j == -1 else outputs[j] for j in m.f]
            x = m(x)
            outputs.append(x if m.i in self.save else None)
        return [outputs[j] for j in self.detect.f]

    def _initialize_biases(self) -> None:
        # yolov5's prior: about 8 objects per 640x640 image, class probability 0.6 (the Focal Loss paper, sec. 3.3).
        det = self.detect
        with torch.no_grad():
            for conv, s in zip(det.m, det.strides):
                b = conv.bias.view(det.na, -1)
                b[:, 4] += math.log(8 / (640 / s) ** 2)
                b[:, 5 : 5 + det.nc] += math.log(0.6 / (det.nc - 0.99999))


def _parse_layers(spec: ModelSpec, nc: int) -> tuple[nn.Sequential, list[int]]:
    """Build the layers with yolov5's channel and depth scaling; returns (layers, indices whose output is reused)."""
    gd, gw = spec.depth_multiple, spec.width_multiple
    strides = tuple(8 * 2**i for i in range(len(spec.anchors)))
    ch: list[int] = [3]  # output channels per layer; ch[-1] is the current input
    layers: list[nn.Module] = []
    save: set[int] = set()
    for i, layer in enumerate(spec.layers):
        module, c2 = _build_layer(layer, ch, gd, gw, nc, spec, strides)
        module.i, module.f, module.type = i, layer.src, layer.block
        module.np = sum(p.numel() for p in module.parameters())
        srcs = [layer.src] if isinstance(layer.src, int) else list(layer.src)
        save.update(s % i for s in srcs if s != -1)
        layers.append(module)
        if i == 0:
            ch = []
        ch.append(c2)
    return nn.Sequential(*layers), sorted(save)


def _build_layer(layer: Layer, ch: list[int], gd: float, gw: float, nc: int, spec: ModelSpec, strides):
    n = max(round(layer.repeats * gd), 1) if layer.repeats > 1 else layer.repeats
    args = list(layer.args)
    block = layer.block
    if block in CHANNEL_BLOCKS:
        c1, c2 = ch[layer.src], make_divisible(args[0] * gw)
        args = [c1, c2, *args[1:]]
        if block in CSP_BLOCKS:
            args.insert(2, n)
            n = 1
    elif block == "Concat":
        c2 = sum(ch[s] for s in layer.src)
    elif block == "Detect":
        c_in = tuple(ch[s] for s in layer.src)
        return Detect(nc, spec.anchors, c_in, strides), None
    else:
        c2 = ch[layer.src]
    cls = BLOCKS[block]
    module = nn.Sequential(*(cls(*args) for _ in range(n))) if n > 1 else cls(*args)
    return module, c2


def build_model(variant: str, scale: str, nc: int = 1, names: list[str] | None = None) -> DetectionModel:
    """A freshly initialised model of one variant at one scale (see models.variants)."""
    return DetectionModel(model_spec(variant, scale), nc=nc, names=names)
