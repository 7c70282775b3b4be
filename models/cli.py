"""List the model family: every variant at every scale, with its parameter count and GFLOPs at 640x640.

The variants follow Wei et al. (2023): base (YOLOv5), ca (+ Coordinate Attention after each backbone C3),
ghost (GhostConv for every Conv but the stem), alphadiou (base with the Alpha-DIoU box loss) and all
(CA + Ghost + Alpha-DIoU). Scales: n, s, and s6 (the four-level P6 model).

For one class the table sets each count beside the paper's Table 2 figure it is compared with: Base, CA and
Ghost are YOLOv5s models and match exactly; the Alpha-DIoU row is exactly YOLOv5s6 (a loss adds no
parameters); the paper's "All" figure (10,714,896) matches no configuration and is shown with the difference.
docs/model_variants.md tells how the configurations were found. GFLOPs count 2 x the multiply-accumulates of
every convolution for one 640x640 image, yolov5's convention (its YOLOv5s with 80 classes: 16.4).

examples:
  coldpick models                 the table, for one class (cartons)
  coldpick models --json          a JSON list of {variant, scale, nc, params, gflops_640, box_loss,
                                  paper_row, paper_params, paper_match}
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
        print(json.dumps([{**asdict(r), "paper_match": r.paper_match} for r in rows], indent=2))
        return 0
    paper_head = "  paper Table 2 (params)" if args.nc == 1 else ""
    print(f"{'variant':<10} {'scale':<5} {'params':>12} {'GFLOPs@640':>10}  {'box loss':<9}{paper_head}")
    for r in rows:
        print(f"{r.variant:<10} {r.scale:<5} {r.params:>12,} {r.gflops_640:>10.1f}  {r.box_loss:<9}"
              f"{_paper_cell(r)}".rstrip())
    print(f"nc={args.nc}; GFLOPs for one 640x640 image" + ("" if args.nc == 1 else
                                                            "; the paper's figures are for nc=1 (pass no --nc)"))
    return 0


def _paper_cell(r) -> str:
    if r.paper_params is None:
        return ""
    if r.paper_match:
        return f"  row {r.paper_row}: {r.paper_params:,} (exact)"
    return f"  row {r.paper_row}: {r.paper_params:,} (differs by {r.params - r.paper_params:+,}; no config matches)"
