"""List the model family: every variant at every scale, with its parameter count and GFLOPs at 640x640.

The variants follow Wei et al. (2023): base (YOLOv5), ca (+ Coordinate Attention after each backbone C3),
ghost (GhostConv for every Conv but the stem), alphadiou (base with the Alpha-DIoU box loss) and all
(CA + Ghost + Alpha-DIoU). Scales: n, s, and s6 (the four-level P6 model). docs/model_variants.md explains
which counts reproduce the paper's Table 2.

examples:
  coldpick models                 the table, for one class (cartons)
  coldpick models --json          a JSON list of {variant, scale, nc, params, gflops_640, box_loss}
  coldpick models --nc 80         the same family with 80 classes (YOLOv5s is then 7,235,389 parameters)
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from edge_runtime.errors import ColdpickError, require


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    parser.add_argument("--nc", type=int, default=1, help="number of classes (default 1: carton)")


def main(args: argparse.Namespace) -> int:
    require("torch", "models")
    from models.profile import profile
    from models.variants import SCALES, VARIANTS

    if args.nc < 1:
        raise ColdpickError(f"--nc must be >= 1, got {args.nc}")
    rows = [profile(v, s, nc=args.nc) for v in VARIANTS for s in SCALES]
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=2))
        return 0
    print(f"{'variant':<10} {'scale':<5} {'params':>12} {'GFLOPs@640':>10}  box loss   (nc={args.nc})")
    for r in rows:
        print(f"{r.variant:<10} {r.scale:<5} {r.params:>12,} {r.gflops_640:>10.1f}  {r.box_loss}")
    return 0
