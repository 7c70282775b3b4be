"""The model family as data: YOLOv5 layer tables and the paper's variants derived from them.

A layer is (from, repeats, block, args), exactly a row of a yolov5 model YAML, but as frozen tuples that are
read, never eval'd. `from` is -1 for the previous layer or absolute layer indices. Channel counts and repeats
are the full-size (depth = width = 1) values; `depth_multiple` and `width_multiple` scale them when the model
is built (models.yolo). Variants (docs/model_variants.md explains the counts):

- base      YOLOv5 v6+, GIoU box loss.
- ca        base + CoordAtt after every backbone C3 block (four in P5 models, five in P6).
- ghost     base with every Conv except the 6x6 stem replaced by GhostConv; C3 and SPPF blocks stay as they are.
- alphadiou base architecture, Alpha-DIoU box loss (alpha = 3). No parameter changes.
- all       CoordAtt + GhostConv + Alpha-DIoU.

This module imports no torch, so the runtime and `coldpick models --help` can read it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

VARIANTS = ("base", "ca", "ghost", "alphadiou", "all")
SCALES = ("n", "s", "s6")
BOX_LOSSES = ("giou", "alphadiou")
ALPHA_DIOU_ALPHA = 3.0

From = int | tuple[int, ...]
# Where a yolov5 model YAML spells a block differently from coldpick's table.
YOLOV5_BLOCK_NAMES = {"Upsample": "nn.Upsample"}


@dataclass(frozen=True)
class Layer:
    """One row of a yolov5 model table."""

    src: From  # -1 = previous layer, else absolute indices (a tuple for Concat / Detect)
    repeats: int  # full-size repeat count, scaled by depth_multiple for C3 blocks
    block: str  # a name in models.yolo.BLOCKS
    args: tuple  # block arguments as in the yolov5 YAML (channels at width 1)


@dataclass(frozen=True)
class ScaleSpec:
    depth_multiple: float
    width_multiple: float
    p6: bool  # four output levels (strides 8..64) instead of three


SCALE_SPECS = {
    "n": ScaleSpec(0.33, 0.25, p6=False),
    "s": ScaleSpec(0.33, 0.50, p6=False),
    "s6": ScaleSpec(0.33, 0.50, p6=True),
}

# Anchors in input pixels, per level (w, h pairs). yolov5's defaults, from k-means on COCO.
ANCHORS_P5 = ((10, 13, 16, 30, 33, 23), (30, 61, 62, 45, 59, 119), (116, 90, 156, 198, 373, 326))
ANCHORS_P6 = (
    (19, 27, 44, 40, 38, 94),
    (96, 68, 86, 152, 180, 137),
    (140, 301, 303, 264, 238, 542),
    (436, 615, 739, 380, 925, 792),
)

# yolov5s.yaml / yolov5n.yaml (v6.0 and later). Indices in the comments are layer numbers = state-dict `model.{i}`.
BACKBONE_P5 = (
    Layer(-1, 1, "Conv", (64, 6, 2, 2)),  # 0 P1/2
    Layer(-1, 1, "Conv", (128, 3, 2)),  # 1 P2/4
    Layer(-1, 3, "C3", (128,)),  # 2
    Layer(-1, 1, "Conv", (256, 3, 2)),  # 3 P3/8
    Layer(-1, 6, "C3", (256,)),  # 4
    Layer(-1, 1, "Conv", (512, 3, 2)),  # 5 P4/16
    Layer(-1, 9, "C3", (512,)),  # 6
    Layer(-1, 1, "Conv", (1024, 3, 2)),  # 7 P5/32
    Layer(-1, 3, "C3", (1024,)),  # 8
    Layer(-1, 1, "SPPF", (1024, 5)),  # 9
)
HEAD_P5 = (
    Layer(-1, 1, "Conv", (512, 1, 1)),  # 10
    Layer(-1, 1, "Upsample", (None, 2, "nearest")),  # 11
    Layer((-1, 6), 1, "Concat", (1,)),  # 12 cat backbone P4
    Layer(-1, 3, "C3", (512, False)),  # 13
    Layer(-1, 1, "Conv", (256, 1, 1)),  # 14
    Layer(-1, 1, "Upsample", (None, 2, "nearest")),  # 15
    Layer((-1, 4), 1, "Concat", (1,)),  # 16 cat backbone P3
    Layer(-1, 3, "C3", (256, False)),  # 17 P3/8 out
    Layer(-1, 1, "Conv", (256, 3, 2)),  # 18
    Layer((-1, 14), 1, "Concat", (1,)),  # 19 cat head P4
    Layer(-1, 3, "C3", (512, False)),  # 20 P4/16 out
    Layer(-1, 1, "Conv", (512, 3, 2)),  # 21
    Layer((-1, 10), 1, "Concat", (1,)),  # 22 cat head P5
    Layer(-1, 3, "C3", (1024, False)),  # 23 P5/32 out
    Layer((17, 20, 23), 1, "Detect", ("nc", "anchors")),  # 24
)

# yolov5s6.yaml (v6.0 and later).
BACKBONE_P6 = (
    Layer(-1, 1, "Conv", (64, 6, 2, 2)),  # 0 P1/2
    Layer(-1, 1, "Conv", (128, 3, 2)),  # 1 P2/4
    Layer(-1, 3, "C3", (128,)),  # 2
    Layer(-1, 1, "Conv", (256, 3, 2)),  # 3 P3/8
    Layer(-1, 6, "C3", (256,)),  # 4
    Layer(-1, 1, "Conv", (512, 3, 2)),  # 5 P4/16
    Layer(-1, 9, "C3", (512,)),  # 6
    Layer(-1, 1, "Conv", (768, 3, 2)),  # 7 P5/32
    Layer(-1, 3, "C3", (768,)),  # 8
    Layer(-1, 1, "Conv", (1024, 3, 2)),  # 9 P6/64
    Layer(-1, 3, "C3", (1024,)),  # 10
    Layer(-1, 1, "SPPF", (1024, 5)),  # 11
)
HEAD_P6 = (
    Layer(-1, 1, "Conv", (768, 1, 1)),  # 12
    Layer(-1, 1, "Upsample", (None, 2, "nearest")),  # 13
    Layer((-1, 8), 1, "Concat", (1,)),  # 14 cat backbone P5
    Layer(-1, 3, "C3", (768, False)),  # 15
    Layer(-1, 1, "Conv", (512, 1, 1)),  # 16
    Layer(-1, 1, "Upsample", (None, 2, "nearest")),  # 17
    Layer((-1, 6), 1, "Concat", (1,)),  # 18 cat backbone P4
    Layer(-1, 3, "C3", (512, False)),  # 19
    Layer(-1, 1, "Conv", (256, 1, 1)),  # 20
    Layer(-1, 1, "Upsample", (None, 2, "nearest")),  # 21
    Layer((-1, 4), 1, "Concat", (1,)),  # 22 cat backbone P3
    Layer(-1, 3, "C3", (256, False)),  # 23 P3/8 out
    Layer(-1, 1, "Conv", (256, 3, 2)),  # 24
    Layer((-1, 20), 1, "Concat", (1,)),  # 25 cat head P4
    Layer(-1, 3, "C3", (512, False)),  # 26 P4/16 out
    Layer(-1, 1, "Conv", (512, 3, 2)),  # 27
    Layer((-1, 16), 1, "Concat", (1,)),  # 28 cat head P5
    Layer(-1, 3, "C3", (768, False)),  # 29 P5/32 out
    Layer(-1, 1, "Conv", (768, 3, 2)),  # 30
    Layer((-1, 12), 1, "Concat", (1,)),  # 31 cat head P6
    Layer(-1, 3, "C3", (1024, False)),  # 32 P6/64 out
    Layer((23, 26, 29, 32), 1, "Detect", ("nc", "anchors")),  # 33
)


@dataclass(frozen=True)
class ModelSpec:
    """Everything needed to build one model; travels inside checkpoints (as `to_dict`)."""

    variant: str
    scale: str
    depth_multiple: float
    width_multiple: float
    anchors: tuple[tuple[int, ...], ...]  # input pixels, one tuple per output level
    backbone: tuple[Layer, ...]
    head: tuple[Layer, ...]
    box_loss: str  # "giou" (yolov5 default) or "alphadiou"; read by the training loss, not by the model

    @property
    def layers(self) -> tuple[Layer, ...]:
        return self.backbone + self.head

    @property
    def name(self) -> str:
        return f"{self.variant}-{self.scale}"

    def to_yolov5_dict(self, nc: int) -> dict:
        """The equivalent yolov5 model YAML as a dict (what yolov5 stores as `model.yaml`)."""

        def rows(layers):
            return [[layer.src if isinstance(layer.src, int) else list(layer.src), layer.repeats,
                     YOLOV5_BLOCK_NAMES.get(layer.block, layer.block), list(layer.args)] for layer in layers]

        return {
            "nc": nc,
            "depth_multiple": self.depth_multiple,
            "width_multiple": self.width_multiple,
            "anchors": [list(a) for a in self.anchors],
            "backbone": rows(self.backbone),
            "head": rows(self.head),
        }


def _insert_after(layers: tuple[Layer, ...], positions: list[int], make: Callable[[Layer], Layer]) -> tuple[Layer, ...]:
    """Insert make(layer) after each layer index in `positions`, renumbering every absolute `from` reference."""
    old_to_new = {}
    out: list[Layer] = []
    for i, layer in enumerate(layers):
        out.append(layer)
        old_to_new[i] = len(out) - 1
        if i in positions:
            out.append(make(layer))
            old_to_new[i] = len(out) - 1  # later layers consume the attended output

    def remap(src: From) -> From:
        if isinstance(src, int):
            return src if src < 0 else old_to_new[src]
        return tuple(s if s < 0 else old_to_new[s] for s in src)

    return tuple(Layer(remap(layer.src), layer.repeats, layer.block, layer.args) for layer in out)


def _with_ghost(layers: tuple[Layer, ...]) -> tuple[Layer, ...]:
    """Every Conv except the 6x6 stem (layer 0) becomes a GhostConv with the same (c2, k, s)."""
    return tuple(
        Layer(layer.src, layer.repeats, "GhostConv", layer.args) if layer.block == "Conv" and i > 0 else layer
        for i, layer in enumerate(layers)
    )


def _with_coordatt(layers: tuple[Layer, ...], n_backbone: int) -> tuple[Layer, ...]:
    """CoordAtt after each backbone C3 block, same channel count in and out."""
    positions = [i for i, layer in enumerate(layers[:n_backbone]) if layer.block == "C3"]
    return _insert_after(layers, positions, lambda c3: Layer(-1, 1, "CoordAtt", (c3.args[0],)))


def model_spec(variant: str, scale: str) -> ModelSpec:
    """The spec of one variant at one scale; raises ValueError for an unknown name."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    if scale not in SCALE_SPECS:
        raise ValueError(f"unknown scale {scale!r}; expected one of {', '.join(SCALES)}")
    sc = SCALE_SPECS[scale]
    backbone, head = (BACKBONE_P6, HEAD_P6) if sc.p6 else (BACKBONE_P5, HEAD_P5)
    layers = backbone + head
    n_backbone = len(backbone)
    if variant in ("ghost", "all"):
        layers = _with_ghost(layers)
    if variant in ("ca", "all"):
        n_c3 = sum(layer.block == "C3" for layer in backbone)
        layers = _with_coordatt(layers, n_backbone)
        n_backbone += n_c3
    return ModelSpec(
        variant=variant,
        scale=scale,
        depth_multiple=sc.depth_multiple,
        width_multiple=sc.width_multiple,
        anchors=ANCHORS_P6 if sc.p6 else ANCHORS_P5,
        backbone=layers[:n_backbone],
        head=layers[n_backbone:],
        box_loss="alphadiou" if variant in ("alphadiou", "all") else "giou",
    )


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table 2 (Wei et al. 2023): its ID, name and parameter count."""

    row: int
    name: str
    params: int


# Table 2's parameter column, keyed by the (variant, scale) it is compared with. Rows 1-4 are reproduced
# exactly by some configuration (docs/model_variants.md); row 5 ("All", 10,714,896) matches nothing, so it
# is shown against both P5 and P6 "all" models, with the difference.
PAPER_TABLE2: dict[tuple[str, str], PaperRow] = {
    ("base", "s"): PaperRow(1, "Base", 7_022_326),
    ("ca", "s"): PaperRow(2, "CA", 7_059_694),
    ("ghost", "s"): PaperRow(3, "Ghost", 5_810_006),
    ("alphadiou", "s6"): PaperRow(4, "Alpha-DIoU", 12_322_312),
    ("all", "s"): PaperRow(5, "All", 10_714_896),
    ("all", "s6"): PaperRow(5, "All", 10_714_896),
}


def all_specs() -> list[ModelSpec]:
    """Every (variant, scale) in table order."""
    return [model_spec(v, s) for v in VARIANTS for s in SCALES]
