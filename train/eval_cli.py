"""Measure a detector on a labelled dataset: precision, recall, mAP50, mAP50-95, FN/FP rates and latency.

--model is a .pt checkpoint or an .onnx model. An ONNX model runs through the edge runtime's own Detector
(its letterbox, ONNX Runtime with --threads intra-op threads, its NMS), so the figures are those of what
ships. mAP follows COCO (101-point, IoU 0.50:0.95) over detections above conf 0.001 after NMS at IoU 0.6;
precision, recall and the paper's FN and FP rates (both per ground-truth instance, Wei et al. Table 3) are
taken at the operating threshold --conf. Latency is per image, letterbox + inference + NMS, after warm-up.
DATA is a YOLO data.yaml (its val split) or `sim` (the held-out synthetic validation set).

Ignore regions: a coldpick sim dataset keeps truth/<split>/<stem>.json beside images/, with the cartons it
left out of labels/ because they are mostly hidden, mostly out of frame or tiny. When that folder is there,
those cartons are scored as COCO crowd regions (pycocotools iscrowd=1): a detection on one is neither a true
nor a false positive, and one is never a miss. A dataset without truth/ (any YOLO dataset you bring) is
scored as before; --no-ignore scores a sim dataset that way too. The JSON says which: `ignore_regions`,
`ignored_boxes` (regions in the truth) and `ignored_detections` (detections at --conf that fell on one);
with ignore regions, `plain` holds the same predictions scored without them, as --no-ignore would.

examples:
  coldpick eval --model models/weights/coldpick-all-n-384x640.onnx --data sim --sim-val 300
  coldpick eval --model runs/sim-all-n/weights/best.pt --data scd/data.yaml --json
  coldpick eval --model x.onnx --data sim --threads 2 --out runs/eval     also writes runs/eval/pr_curve_x.png
  coldpick eval --model x.onnx --data cache/sim/val-s1000-n300/data.yaml --no-ignore --json
                                               the plain protocol: a detection on an unlabelled carton is an FP
"""

from __future__ import annotations

import argparse
import json

from edge_runtime.argtypes import int_in
from train.cli import add_sim_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `coldpick eval`."""
    parser.add_argument("--model", required=True, help="a .pt checkpoint or an .onnx model")
    parser.add_argument("--data", required=True, help="a YOLO data.yaml, or `sim`")
    parser.add_argument("--split", choices=("val", "train"), default="val", help="which split (default val)")
    parser.add_argument("--conf", type=float, default=0.25, help="operating confidence threshold (default 0.25)")
    parser.add_argument("--threads", type=int, default=2, help="inference threads (default 2, the edge box)")
    parser.add_argument("--device", default="cpu", help="for .pt models: cpu, auto, cuda (default cpu)")
    parser.add_argument("--max-images", type=int_in(1), metavar="N", help="only the first N images")
    parser.add_argument("--out", default="runs/eval", help="folder for the PR-curve PNG (default runs/eval)")
    parser.add_argument("--no-ignore", action="store_true",
                        help="score ignore-flagged sim cartons (truth/) as plain background, as a dataset without "
                             "truth/ is")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object on the last line")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_sim_arguments(parser)


def check_model(model: str) -> None:
    """Refuse a --model that is missing, neither .pt nor .onnx, or an .onnx ONNX Runtime cannot open."""
    from pathlib import Path

    from train.errors import TrainError

    path = Path(model)
    if not path.is_file():
        raise TrainError(f"--model {model}: no such file")
    if path.suffix not in (".pt", ".onnx"):
        raise TrainError(f"--model {model}: expected a .pt checkpoint or an .onnx model")
    if path.suffix == ".onnx":
        from edge_runtime.detector import ModelMeta
        from edge_runtime.errors import ColdpickError

        try:
            ModelMeta.from_onnx(path)
        except ColdpickError as exc:
            why = str(exc).removeprefix(f"{path}: ")  # the runtime's message names the file too
            raise TrainError(f"--model {model}: {why}") from None


def main(args: argparse.Namespace) -> int:
    """Evaluate, print a short table, and the JSON line when asked."""
    import sys

    from train.dataset import load_data_yaml
    from train.errors import TrainError
    from train.evaluate import evaluate_model

    if not 0 < args.conf < 1:
        raise TrainError(f"--conf {args.conf}: expected 0 < conf < 1")
    if args.threads < 1:
        raise TrainError(f"--threads {args.threads}: expected >= 1")
    check_model(args.model)  # before any data is read or rendered
    if args.data == "sim" and args.split == "val":
        from train.sim_data import sim_val_dataset

        spec = load_data_yaml(sim_val_dataset(args.cache_dir, args.sim_val, args.sim_val_seed))
    elif args.data == "sim":
        from train.sim_data import sim_dataset

        spec = load_data_yaml(sim_dataset(args.cache_dir, args.sim_train, args.sim_val, args.sim_seed,
                                          args.sim_val_seed))
    else:
        spec = load_data_yaml(args.data)
    report = evaluate_model(args.model, spec, split=args.split, conf_thres=args.conf, threads=args.threads,
                            device=args.device, out_dir=args.out, max_images=args.max_images,
                            show_progress=not args.no_progress, ignore=not args.no_ignore)
    m, lat = report.metrics, report.latency_ms
    print(f"{report.model} ({report.kind} {report.precision_kind}) on {report.data} {report.split}: "
          f"{m.images} images, {m.instances} instances")
    if report.ignore_regions:
        print(f"  ignore regions: {m.ignored_boxes} ignore-flagged cartons from truth/ (COCO crowd); "
              f"{m.ignored_detections} detections at conf {m.conf_thres} fell on them (neither TP nor FP)")
        p = report.plain
        print(f"  without them (--no-ignore): mAP50 {p.map50:.4f}   mAP50-95 {p.map50_95:.4f}   precision "
              f"{p.precision:.4f}  recall {p.recall:.4f}  FP {p.fp}")
    else:
        print("  ignore regions: none (" + ("--no-ignore" if args.no_ignore else "the dataset has no truth/")
              + "): a detection that matches no label is a false positive")
    print(f"  mAP50 {m.map50:.4f}   mAP50-95 {m.map50_95:.4f}")
    print(f"  at conf {m.conf_thres}: precision {m.precision:.4f}  recall {m.recall:.4f}  "
          f"TP {m.tp}  FP {m.fp}  FN {m.fn}  FN rate {m.fn_rate:.2%}  FP rate {m.fp_rate:.2%}")
    print(f"  latency ms ({report.threads} threads): total p50 {lat['total']['p50']:.1f} p95 {lat['total']['p95']:.1f}"
          f"  (letterbox {lat['letterbox']['p50']:.1f}, infer {lat['infer']['p50']:.1f}, nms {lat['nms']['p50']:.1f})")
    if report.pr_png:
        print(f"  PR curve: {report.pr_png}")
    if args.json:
        sys.stdout.flush()
        print(json.dumps(report.summary()))
    return 0
