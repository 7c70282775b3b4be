"""Export weights to an ONNX model for the edge runtime, and prove it matches PyTorch.

Takes a coldpick checkpoint or one trained with the ultralytics/yolov5 repository (read by restricted
unpickling; see models/yolov5_pickle.py). Folds BatchNorm into the convs, runs onnx.checker, compares ONNX
Runtime with PyTorch on fixed inputs (tolerance: 0.05 px on boxes, 1e-4 on scores) and writes the metadata the
runtime reads (variant, scale, stride, names, input size, letterbox colour, output layout, dataset tag, sha256
of the weights, coldpick version). The output is written atomically: on any failure no file is left.

INT8 (--int8) is static QDQ with per-channel weights, calibrated on --calib images, with the Detect head kept in
FP32; it is refused if its boxes or scores stray from FP32 beyond the bound it prints.

examples:
  coldpick export --weights runs/best.pt --out model.onnx                     input size from the checkpoint
  coldpick export --weights best.pt --out m640x384.onnx --imgsz 384 640        rectangular: H W
  coldpick export --weights best.pt --out dyn.onnx --dynamic                  any input size at run time
  coldpick export --weights best.pt --out m8.onnx --imgsz 416 --int8 --calib frames/   INT8, calibrated on
                                                            32 of your frames (synthetic:32 draws carton walls)
  coldpick export --weights yolov5s.pt --out y.onnx --bare                    yolov5's layout: stride + names only
"""

from __future__ import annotations

import argparse
import json

from edge_runtime.errors import require
from models.variants import VARIANTS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--weights", required=True, help="coldpick or yolov5 .pt checkpoint")
    parser.add_argument("--out", required=True, help="ONNX file to write")
    parser.add_argument("--imgsz", type=int, nargs="+", metavar="N", help="input size: N, or H W (default: the "
                        "checkpoint's training size); multiples of the model stride")
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17; INT8 needs >= 13)")
    parser.add_argument("--dynamic", action="store_true", help="symbolic batch, height and width")
    parser.add_argument("--int8", action="store_true", help="static INT8 QDQ quantization (needs --calib)")
    parser.add_argument("--calib", metavar="SOURCE", help="calibration images: a folder, a glob, or synthetic:N")
    parser.add_argument("--calib-count", type=int, default=None, help="use at most this many images (default 32)")
    parser.add_argument("--bare", action="store_true", help="write only yolov5's stride and names metadata")
    parser.add_argument("--variant", choices=VARIANTS, help="refuse weights that are not this variant")
    parser.add_argument("--nc", type=int, help="refuse weights that do not have this many classes")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def main(args: argparse.Namespace) -> int:
    require("torch", "export")
    require("onnx", "export")
    from export.onnx_export import export_onnx

    report = export_onnx(
        args.weights, args.out, imgsz=tuple(args.imgsz) if args.imgsz else None, opset=args.opset,
        dynamic=args.dynamic, bare=args.bare, int8=args.int8, calib=args.calib, calib_count=args.calib_count,
        variant=args.variant, nc=args.nc,
    )
    p = report.parity
    summary = {
        "out": str(report.out), "variant": report.variant, "scale": report.scale, "imgsz": list(report.imgsz_hw),
        "opset": report.opset, "dynamic": report.dynamic, "bare": report.bare, "size_bytes": report.size_bytes,
        "seconds": round(report.seconds, 2), "parity_max_box_px": p.max_box_px, "parity_max_score": p.max_score,
        "parity_tolerance": {"box_px": p.box_tol_px, "score": p.score_tol}, "parity_inputs": p.inputs,
    }
    if report.int8 is not None:
        q = report.int8
        summary["int8"] = {"images": q.images, "box_mae_px": q.box_mae_px, "box_max_px": q.box_max_px,
                           "score_mae": q.score_mae, "score_max": q.score_max, "det_match": q.det_match,
                           "bound": {"box_mae_px": q.box_bound_px, "score_mae": q.score_bound},
                           "head_nodes_fp32": q.excluded_nodes}
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"wrote {report.out}: {report.variant}-{report.scale}, input {report.imgsz_hw[0]}x{report.imgsz_hw[1]} "
          f"(HxW), opset {report.opset}{', dynamic' if report.dynamic else ''}{', bare' if report.bare else ''}, "
          f"{report.size_bytes / 1e6:.1f} MB, {report.seconds:.1f} s")
    print(f"parity ORT vs torch on {p.inputs} fixed inputs: max box error {p.max_box_px:.2e} px "
          f"(tolerance {p.box_tol_px}), max score error {p.max_score:.2e} (tolerance {p.score_tol})")
    if report.int8 is not None:
        q = report.int8
        match = "n/a (no FP32 detections)" if q.det_match is None else f"{q.det_match:.1%}"
        print(f"int8 vs fp32 on {q.images} calibration images (top-100 anchors each): box MAE {q.box_mae_px:.3f} px "
              f"(bound {q.box_bound_px}), score MAE {q.score_mae:.4f} (bound {q.score_bound}); FP32 detections "
              f"reproduced: {match}")
    return 0
