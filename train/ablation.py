"""The ablation of the paper's Table 2: train the five variants with one recipe, then measure and write the table.

    python -m train.ablation train  --out runs/ablation --data sim --sim-train 1000 --epochs 6 ...   (any train options)
    python -m train.ablation report --runs runs/ablation --data sim --sim-val 300 --md docs/ablation.md

`train` runs `coldpick train` once per variant (base, ca, ghost, alphadiou, all), sequentially, with exactly the
options given, into runs/ablation/<variant>. `report` reads those run folders and measures every model the same
way: parameters and GFLOPs (models.profile), mAP50, mAP50-95 and the FN/FP rates of the exported FP32 ONNX on the
held-out set through the edge runtime's Detector (train.evaluate), and ONNX Runtime latency with 2 intra-op threads.
Latency is timed round-robin (one inference of each model in turn, many rounds) so that a shared, fluctuating CPU
slows every model alike; the median per model is reported.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.variants import VARIANTS

log = logging.getLogger("coldpick.ablation")

LATENCY_ROUNDS = 60
LATENCY_WARMUP = 5


@dataclass
class Row:
    variant: str
    box_loss: str
    params: int
    gflops: float
    epochs: int
    train_images: int
    wall_min: float
    metrics: dict
    latency_ms: float | None = None
    latency_iqr_ms: tuple[float, float] | None = None


def train_all(train_argv: list[str], out: Path) -> None:
    """`coldpick train ... --variant V --out out/V` for each variant in Table 2's order."""
    from train import cli

    for variant in VARIANTS:
        parser = argparse.ArgumentParser()
        cli.add_arguments(parser)
        args = parser.parse_args([*train_argv, "--variant", variant, "--out", str(out / variant)])
        log.info("ablation: training %s into %s", variant, out / variant)
        cli.main(args)


def _onnx_latency(paths: dict[str, Path], imgsz: int, threads: int, rounds: int) -> dict[str, np.ndarray]:
    """Per-model inference times (ms) of one letterboxed frame, taken round-robin across the models."""
    import onnxruntime as ort

    rng = np.random.default_rng(0)
    blob = rng.random((1, 3, imgsz, imgsz), dtype=np.float32)
    sessions = {}
    for name, path in paths.items():
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        sessions[name] = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    feeds = {name: {s.get_inputs()[0].name: blob} for name, s in sessions.items()}
    times = {name: [] for name in sessions}
    for r in range(LATENCY_WARMUP + rounds):
        for name, s in sessions.items():
            t0 = time.perf_counter()
            s.run(None, feeds[name])
            if r >= LATENCY_WARMUP:
                times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: np.asarray(t) for name, t in times.items()}


def _accuracy(best: Path, sha256: str, onnx_path: Path, spec, threads: int) -> dict:
    """The held-out figures of best.pt's FP32 ONNX; kept beside best.pt (eval.json) for the same weights and data."""
    from export.onnx_export import export_onnx
    from train.evaluate import evaluate_model

    cache = best.parent.parent / "eval.json"
    key = {"weights_sha256": sha256, "data": spec.tag, "images": len(spec.val)}
    if cache.is_file():
        saved = json.loads(cache.read_text())
        if saved.get("key") == key:
            log.info("ablation: reusing %s", cache)
            return saved["metrics"]
    export_onnx(best, onnx_path)
    m = evaluate_model(onnx_path, spec, threads=threads, show_progress=False).metrics
    metrics = {"map50": m.map50, "map50_95": m.map50_95, "precision": m.precision, "recall": m.recall,
               "fn_rate": m.fn_rate, "fp_rate": m.fp_rate, "images": m.images, "instances": m.instances}
    cache.write_text(json.dumps({"key": key, "metrics": metrics}, indent=2) + "\n")
    return metrics


def measure(runs: Path, spec, threads: int, rounds: int, work: Path, speed_imgsz: int | None = None) -> list[Row]:
    """One Row per variant found under runs/ (best.pt), measured on spec's val split.

    Accuracy is measured at the size each model was trained at; GFLOPs and latency at speed_imgsz when given
    (a fully convolutional model exports at any multiple of its stride), else at the trained size.
    """
    from export.onnx_export import export_onnx
    from models.checkpoint import load_checkpoint
    from models.profile import conv_gflops, count_params
    from train.errors import TrainError

    rows, onnx_paths = [], {}
    for variant in VARIANTS:
        best = runs / variant / "weights" / "best.pt"
        if not best.is_file():
            log.warning("ablation: no %s; %s left out of the table", best, variant)
            continue
        ck = load_checkpoint(best)
        summary = json.loads((runs / variant / "summary.json").read_text())
        speed_hw = (speed_imgsz, speed_imgsz) if speed_imgsz else ck.config.imgsz
        onnx_path = work / f"{variant}.onnx"
        m = _accuracy(best, ck.sha256, onnx_path, spec, threads)
        if speed_hw != ck.config.imgsz:
            onnx_path = work / f"{variant}-{speed_hw[0]}.onnx"
            export_onnx(best, onnx_path, imgsz=speed_hw)
        elif not onnx_path.is_file():  # the accuracy came from eval.json
            export_onnx(best, onnx_path)
        rows.append(Row(variant, ck.model.spec.box_loss, count_params(ck.model), conv_gflops(ck.model, speed_hw),
                        summary["epochs"], summary["train_images"], summary["wall_s"] / 60,
                        m))
        onnx_paths[variant] = onnx_path
        log.info("ablation: %s mAP50 %.4f mAP50-95 %.4f", variant, m["map50"], m["map50_95"])
    if not rows:
        raise TrainError(f"--runs {runs}: no <variant>/weights/best.pt found (run `python -m train.ablation train`)")
    imgsz = {r.variant: load_checkpoint(runs / r.variant / "weights" / "best.pt").config.imgsz[0] for r in rows}
    if len(set(imgsz.values())) != 1:
        raise TrainError(f"--runs {runs}: the runs were trained at different sizes {imgsz}; not one ablation")
    lat = _onnx_latency(onnx_paths, speed_imgsz or next(iter(imgsz.values())), threads, rounds)
    for r in rows:
        t = lat[r.variant]
        r.latency_ms = float(np.median(t))
        r.latency_iqr_ms = (float(np.percentile(t, 25)), float(np.percentile(t, 75)))
    return rows


def _pct(a: float, b: float) -> str:
    return f"{(a / b - 1) * 100:+.0f} %"


def render_markdown(rows: list[Row], command: str, context: dict) -> str:
    """docs/ablation.md: the table, what was trained and measured, and what the figures do and do not show."""
    by = {r.variant: r for r in rows}
    cfg = context["train_config"]
    speed = context.get("speed_imgsz") or cfg["imgsz"]
    lines = [
        "# Ablation: the five variants of Table 2 at scale n",
        "",
        "Generated by `python -m train.ablation report` from the run folders; do not edit by hand. Regenerate:",
        "",
        "```",
        command,
        "```",
        "",
        f"Held-out set: `{context['data']}` ({rows[0].metrics['images']} images, "
        f"{rows[0].metrics['instances']} cartons; scene seed {cfg['sim_val_seed']} with the cold-store effects, "
        "never seen in training). Each model is exported to FP32 ONNX and run through the edge runtime's own "
        "letterbox and NMS (`coldpick eval`). Precision, recall, FN and FP rates are at conf "
        f"{context['conf']}; the FN rate is missed cartons / all cartons and the FP rate false detections / all "
        "cartons (the paper's Table 3). Accuracy is at the training input size "
        f"{cfg['imgsz']} x {cfg['imgsz']}; GFLOPs (2 x conv MACs, yolov5's convention) and latency at {speed} x {speed}"
        + (", the shipped model's input size." if speed != cfg["imgsz"] else "."),
        "",
        f"| variant | box loss | params | GFLOPs @{speed} | mAP50 | mAP50-95 | precision | recall | FN rate "
        f"| FP rate | ORT latency ms (2 threads, median [IQR]) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        m = r.metrics
        lines.append(
            f"| {r.variant} | {r.box_loss} | {r.params:,} | {r.gflops:.2f} | {m['map50']:.4f} | {m['map50_95']:.4f} "
            f"| {m['precision']:.3f} | {m['recall']:.3f} | {m['fn_rate']:.2%} | {m['fp_rate']:.2%} "
            f"| {r.latency_ms:.1f} [{r.latency_iqr_ms[0]:.1f}-{r.latency_iqr_ms[1]:.1f}] |")
    hw = f"{cfg['train_hw'][0]} x {cfg['train_hw'][1]}" if cfg.get("train_hw") else f"{cfg['imgsz']} x {cfg['imgsz']}"
    lines += [
        "",
        "## The budget, and what it implies",
        "",
        f"Every variant was trained with the same recipe and budget: {rows[0].train_images} synthetic training "
        f"images (`{cfg['data']}`), {rows[0].epochs} epochs, batch {cfg['batch']}, {cfg['optimizer']} "
        f"lr0 {cfg['lr0']}, training canvas {hw}, mosaic/HSV/flip, seed {cfg['seed']}; wall time per run "
        + ", ".join(f"{r.variant} {r.wall_min:.0f} min" for r in rows)
        + f" on 2 CPU cores shared with other work. The shipped model ({context['shipped']}) had a much larger "
        "budget. These models are therefore far from converged: the table ranks the variants by how fast they "
        "learn in a short run, not by where they would end. Differences of a few points of mAP between two "
        "variants are within what another seed would change at this budget; only large gaps mean anything. The "
        "paper's own Table 2 spread is at most 1.8 points of mAP (Ghost 89.71 % to All 91.52 %, on SCD), smaller "
        "than that noise, so this ablation can neither confirm nor refute it.",
        "",
        "Latency is measured on this shared machine (other jobs were running), round-robin across the five "
        f"models ({context['rounds']} rounds of one 1 x 3 x {speed} x {speed} inference each, after "
        f"{LATENCY_WARMUP} warm-up rounds), so every model saw the same load; absolute values are higher than on "
        "an idle edge box, and differences smaller than the interquartile ranges are noise.",
    ]
    if "ghost" in by and "base" in by:
        g, b = by["ghost"], by["base"]
        faster = g.latency_ms < 0.95 * b.latency_ms
        overlap = g.latency_iqr_ms[0] <= b.latency_iqr_ms[1] and b.latency_iqr_ms[0] <= g.latency_iqr_ms[1]
        lines += [
            "",
            "## Ghost on a CPU",
            "",
            f"Ghost has {_pct(g.params, b.params)} parameters and {_pct(g.gflops, b.gflops)} GFLOPs against base, "
            f"and its ONNX Runtime latency is {_pct(g.latency_ms, b.latency_ms)} "
            f"({g.latency_ms:.1f} ms against {b.latency_ms:.1f} ms). "
            + (f"**No measurable speed-up on this CPU:** the difference lies inside both interquartile ranges, "
               f"so it is within this shared machine's noise, while the GFLOPs fall by "
               f"{(1 - g.gflops / b.gflops):.0%}. " if overlap else
               "It is faster here. " if faster else "**It is not faster on this CPU.** ")
            + "Why Ghost does not deliver on a CPU what its FLOPs promise: "
            + "a GhostConv replaces one dense convolution by a half-width dense convolution plus a cheap 5 x 5 "
            "depthwise convolution and a concatenation. Its FLOPs halve, but the depthwise part does very little "
            "arithmetic per byte it reads, so on a CPU it is bound by memory traffic, not by the multiply units "
            "that ONNX Runtime's dense (GEMM-based) convolution kernels keep busy; the extra nodes and the concat "
            "copy add fixed per-layer costs that matter at scale n, where every layer is small. GFLOPs are a "
            "fair measure of work on a GPU or an NPU with good depthwise support, not of time on two CPU cores.",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """`train` the five variants or `report` on their runs."""
    parser = argparse.ArgumentParser(prog="python -m train.ablation", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="action", required=True)
    p_train = sub.add_parser("train", help="train base, ca, ghost, alphadiou and all with the options given")
    p_train.add_argument("--out", default="runs/ablation", help="parent folder of the five runs")
    p_report = sub.add_parser("report", help="measure the five runs and write the markdown table")
    p_report.add_argument("--runs", default="runs/ablation", help="parent folder of the five runs")
    p_report.add_argument("--data", default="sim", help="a YOLO data.yaml, or `sim` (its held-out val split)")
    p_report.add_argument("--sim-val", type=int, default=300)
    p_report.add_argument("--sim-val-seed", type=int, default=1000)
    p_report.add_argument("--cache-dir", default="cache")
    p_report.add_argument("--threads", type=int, default=2)
    p_report.add_argument("--rounds", type=int, default=LATENCY_ROUNDS, help="latency rounds per model")
    p_report.add_argument("--speed-imgsz", type=int, metavar="N",
                          help="GFLOPs and latency at N x N (default: the training size)")
    p_report.add_argument("--shipped", default="models/weights/MODEL_CARD.md",
                          help="where the shipped model's budget is described (named in the text)")
    p_report.add_argument("--md", default="docs/ablation.md")
    args, rest = parser.parse_known_args(argv)
    from edge_runtime.logsetup import setup_logging

    setup_logging(1)
    if args.action == "train":
        train_all(rest, Path(args.out))
        return 0
    if rest:
        parser.error(f"unrecognised arguments: {' '.join(rest)}")
    from train.dataset import load_data_yaml

    runs = Path(args.runs)
    first = next((runs / v / "config.json" for v in VARIANTS if (runs / v / "config.json").is_file()), None)
    train_config = json.loads(first.read_text()) if first else {}
    if args.data == "sim":
        from train.sim_data import _render

        val_dir = _render(Path(args.cache_dir) / "sim" / f"val-s{args.sim_val_seed}-n{args.sim_val}", 1,
                          args.sim_val, args.sim_val_seed, 2)
        spec = load_data_yaml(val_dir / "data.yaml")
    else:
        spec = load_data_yaml(args.data)
    with tempfile.TemporaryDirectory() as tmp:
        rows = measure(runs, spec, args.threads, args.rounds, Path(tmp), args.speed_imgsz)
    command = "python -m train.ablation report " + " ".join(sys.argv[2:] if argv is None else argv[1:])
    context = {"train_config": {"sim_val_seed": args.sim_val_seed, **train_config}, "data": spec.tag,
               "conf": 0.25, "shipped": args.shipped, "speed_imgsz": args.speed_imgsz, "rounds": args.rounds}
    Path(args.md).write_text(render_markdown(rows, command, context))
    (runs / "ablation.json").write_text(json.dumps([r.__dict__ for r in rows], indent=2, default=float) + "\n")
    print(f"wrote {args.md} and {runs / 'ablation.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
