"""Latency of the edge loop on this machine: per stage, against peer runtimes, per model variant, as a report.

Pins itself to --threads cores (sched_setaffinity), runs ONNX Runtime with that many intra-op threads and
warms up before timing. On the model (default: the shipped one) it times every stage of the loop over sim
frames (capture, rectify, letterbox, infer, nms, locate, plan, link to the firmware emulator), end to end and
sustained FPS; again with capture+rectify in a second thread; and three peers on the same file and frames:
bare ONNX Runtime (the floor), OpenCV DNN, and a naive pipeline. Then the variant table (base, ca, ghost,
all x n, s x input sizes x FP32, INT8) from a cache of ONNX files, each against the sgemm floor; the input
shapes exported from trained weights, with their mAP; a per-op profile of base vs Ghost; and, in a fresh
process, the time from start to the first command and the loop's RSS.

The timing needs no torch. Building the variant cache does (the export extra): --build-variants exports
whatever the selection lacks, and with --weights also exports those trained weights at each --shapes and
measures their mAP on the sim validation set.

examples:
  coldpick bench --quick                                  a small run of the shipped model (under a minute)
  coldpick bench --frames 300 --json                      the loop only; last line is the headline JSON
  coldpick bench --build-variants --variants all --scales n --imgsz 416 640      build then time a subset
  coldpick bench --build-variants --weights models/weights/coldpick-all-n-384x640.pt \\
                 --shapes 384x640 640x640 416x416 --variant-runs 25 \\
                 --report docs/benchmarks --markdown docs/benchmarks.md     everything: regenerates the docs
  coldpick bench --render docs/benchmarks/bench.json --markdown docs/benchmarks.md   page from saved numbers
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from edge_runtime.argtypes import int_in
from edge_runtime.errors import ColdpickError, read_text, require

log = logging.getLogger("coldpick.bench")

DEFAULT_CACHE = Path("cache/bench")


class BenchError(ColdpickError):
    """A bench option or input that cannot be used."""


def _list(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def parse_size(text: str) -> tuple[int, int]:
    """'416' -> (416, 416); '384x640' -> (384, 640) as H x W."""
    try:
        if "x" in text:
            h, w = text.lower().split("x")
            h, w = int(h), int(w)
        else:
            h = w = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or HxW (e.g. 416 or 384x640), got {text!r}") from None
    if h < 32 or w < 32 or h % 32 or w % 32:  # the model's largest stride: its feature maps must tile the input
        raise argparse.ArgumentTypeError(f"{text}: each side must be a multiple of 32 (the model's stride), >= 32")
    return h, w


PRECISIONS = ("fp32", "int8")


def _check_lists(args: argparse.Namespace) -> None:
    """Refuse an unknown variant, scale or precision up front (not a silently empty table, or a ValueError)."""
    from models.variants import SCALES, VARIANTS

    for flag, given, known in (("--variants", args.variants, VARIANTS), ("--scales", args.scales, SCALES),
                               ("--precision", args.precision, PRECISIONS)):
        unknown = [v for v in given if v.split("@")[0] not in known]  # ghost@dw3: a variant with an option
        if unknown or not given:
            raise BenchError(f"{flag}: {', '.join(unknown) or 'nothing given'} is not one of {', '.join(known)}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `coldpick bench`."""
    parser.add_argument("--model", type=Path, help="ONNX model for the loop and peers (default: the shipped one)")
    parser.add_argument("--variants", type=_list, default=["base", "ca", "ghost", "all"],
                        help="comma list for the variant table (default base,ca,ghost,all)")
    parser.add_argument("--scales", type=_list, default=["n", "s"], help="comma list (default n,s)")
    parser.add_argument("--imgsz", type=parse_size, nargs="+", default=[(320, 320), (416, 416), (640, 640)],
                        metavar="N|HxW", help="input sizes for the variant table (default 320 416 640)")
    parser.add_argument("--precision", type=_list, default=["fp32", "int8"], help="comma list (default fp32,int8)")
    parser.add_argument("--threads", type=int, default=2, help="cores to pin to and ORT intra-op threads (default 2)")
    parser.add_argument("--frames", type=int, default=200, help="timed loop frames after warm-up (default 200)")
    parser.add_argument("--variant-runs", type=int, default=40, help="timed inferences per model in the variant "
                        "table (default 40)")
    parser.add_argument("--json", action="store_true", help="print the headline as one JSON object on the last line")
    parser.add_argument("--report", type=Path, metavar="DIR", help="write bench.json and the PNGs into DIR")
    parser.add_argument("--markdown", type=Path, metavar="FILE", help="with --report or --render: the Markdown page")
    parser.add_argument("--render", type=Path, metavar="JSON", help="no measuring: rebuild the page and PNGs from a "
                        "saved bench.json (into its folder)")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="variant ONNX cache (default cache/bench)")
    parser.add_argument("--build-variants", action="store_true", help="export the missing variant files first "
                        "(needs torch: pip install 'coldpick[export]')")
    parser.add_argument("--weights", type=Path, help="with --build-variants: trained .pt to export at each --shapes")
    parser.add_argument("--shapes", type=parse_size, nargs="+", default=[(384, 640), (640, 640), (416, 416),
                                                                          (256, 416)],
                        metavar="HxW", help="input shapes for --weights (default 384x640 640x640 416x416 256x416)")
    parser.add_argument("--eval-images", type=int_in(1), default=300, help="sim validation images for the mAP of each "
                        "shape (default 300)")
    parser.add_argument("--no-variants", action="store_true", help="skip the variant table and the op profile")
    parser.add_argument("--no-overlap", action="store_true", help="skip the second-thread capture run")
    parser.add_argument("--no-calibrated", action="store_true", help="skip the loop on the distorted sim rig "
                        "with its calibration (real remaps, as a ZED 2i's raw frames need)")
    parser.add_argument("--no-first-command", action="store_true", help="skip the fresh-process start-up run")
    parser.add_argument("--quick", action="store_true", help="small counts everywhere: a smoke test, not figures")
    parser.add_argument("--note", default="", help="a sentence about the machine's state, printed in the report")


def main(args: argparse.Namespace) -> int:
    """Build (optionally), measure, print, and write the report."""
    from bench.report import write_report

    if args.render is not None:
        if not args.render.is_file():
            raise BenchError(f"--render {args.render}: no such file")
        text = read_text(args.render, "--render", BenchError)
        try:
            result = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BenchError(f"--render {args.render}: not a bench.json (not JSON: {exc})") from None
        if not isinstance(result, dict) or not {"headline", "loop"} <= result.keys():
            raise BenchError(f"--render {args.render}: not a bench.json written by `coldpick bench --report` "
                             "(no 'headline' and 'loop')")
        for path in write_report(result, args.render.parent, args.markdown):
            print(f"wrote {path}")
        return 0
    if args.markdown is not None and args.report is None:
        raise BenchError(f"--markdown {args.markdown}: needs --report DIR (the page links the PNGs written there), "
                         "or --render JSON")
    if not 1 <= args.threads <= 64:  # [model] threads' range
        raise BenchError(f"--threads {args.threads}: expected 1..64")
    if args.frames < 1 or args.variant_runs < 1:
        raise BenchError("--frames and --variant-runs must be >= 1")
    _check_lists(args)
    if args.build_variants:
        _build(args)
    opts = _options(args)
    from bench.run import run_bench

    result = run_bench(opts, progress=lambda msg: print(f"bench: {msg}", file=sys.stderr, flush=True))
    _print_summary(result)
    if args.report is not None:
        for path in write_report(result, args.report, args.markdown):
            print(f"wrote {path}")
    if args.json:
        sys.stdout.flush()
        print(json.dumps(result["headline"]))
    return 0


def _model_path(args: argparse.Namespace) -> Path:
    if args.model is not None:
        if not args.model.is_file():
            raise BenchError(f"--model {args.model}: no such file")
        return args.model
    from edge_runtime.model_files import default_model_path

    return default_model_path()


def _options(args: argparse.Namespace):
    from bench.run import BenchOptions

    opts = BenchOptions(
        model=_model_path(args), threads=args.threads, frames=args.frames, variant_frames=args.variant_runs,
        cache=None if args.no_variants else args.cache, variants=tuple(args.variants), scales=tuple(args.scales),
        sizes=tuple(args.imgsz), precisions=tuple(args.precision), overlap=not args.no_overlap,
        first_command=not args.no_first_command, profile_ops=not args.no_variants, machine_note=args.note,
        calibrated=not args.no_calibrated,
    )
    if args.quick:
        opts.frames, opts.warmup, opts.variant_frames, opts.peer_frames = min(args.frames, 20), 3, 5, 5
        opts.stacks, opts.per_stack, opts.first_command_frames = 1, 2, 3
    return opts


def _build(args: argparse.Namespace) -> None:
    require("torch", "bench --build-variants")
    require("onnx", "bench --build-variants")
    from bench.variants import build_shapes, build_variants

    def say(b) -> None:
        name = b["name"] if isinstance(b, dict) else b.name
        print(f"bench: cached {args.cache / name}", file=sys.stderr, flush=True)

    build_variants(args.cache, args.variants, args.scales, args.imgsz, args.precision, on_built=say)
    probes = [f"{v}@dw3" for v in args.variants if v in ("ghost", "all")]  # the Ghost 3x3 question, FP32
    if probes and "fp32" in args.precision:
        build_variants(args.cache, probes, args.scales, args.imgsz, ["fp32"], on_built=say)
    if args.weights is not None:
        if not args.weights.is_file():
            raise BenchError(f"--weights {args.weights}: no such file")
        build_shapes(args.cache, args.weights, args.shapes, args.precision, args.eval_images, args.threads,
                     on_built=say)


def _print_summary(r: dict) -> None:
    h, loop = r["headline"], r["loop"]
    print(f"{h['model']}: end-to-end p50 {h['e2e_ms']['p50']:.1f} ms, p99 {h['e2e_ms']['p99']:.1f} ms, "
          f"{h['fps']:.1f} FPS; bare inference p50 {h['bare_infer_ms']['p50']:.1f} ms; "
          f"overhead ratio {h['overhead_ratio']:.3f}")
    print("  stage p50 ms: " + ", ".join(f"{k} {v['p50']:.2f}" for k, v in loop["stage_ms"].items()))
    print("  peers p50 ms (ratio): " + ", ".join(
        f"{k} {v['p50']:.1f} ({v['ratio']:.2f})" if v["p50"] is not None else f"{k} n/a"
        for k, v in h["peers"].items()))
    if "calibrated" in h:
        c = h["calibrated"]
        print(f"  with a real calibration ({c['rig']} sim rig): end-to-end p50 {c['e2e_p50']:.1f} ms, ratio "
              f"{c['overhead_ratio']:.3f}; rectify p50 {c['rectify_p50']:.2f} ms (both eyes whole: "
              f"{c['rectify_whole_p50']:.2f} ms), locate {c['locate_p50']:.2f} ms")
    if "overlap" in h:
        print(f"  capture+rectify overlapped: e2e p50 {h['overlap']['e2e_p50']:.1f} ms, {h['overlap']['fps']:.1f} FPS")
    if h.get("first_command_s") is not None:
        print(f"  start to first command {h['first_command_s']:.2f} s, loop RSS {h['rss_mb']:.0f} MB")
    for row in r.get("variants", []):
        print(f"  {row['model']}: p50 {row['infer_ms']['p50']:.1f} ms, {row['gflops']} GFLOPs, "
              f"{row.get('fraction_of_floor', 'n/a')} of floor")
    if "s_all_int8_640" in h:
        s = h["s_all_int8_640"]
        print(f"  s-scale all INT8 640: end-to-end p50 {s['e2e_p50']:.1f} ms (paper: 31.6 ms on an RTX 3060)")
    log.debug("bench took %.0f s", r["seconds"])
