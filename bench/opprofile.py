"""Where a model's inference time goes, per kind of operation, from ONNX Runtime's own profiler.

Behind the Ghost question: GhostConv saves FLOPs, but each Ghost module adds a depthwise conv, a Concat and
another activation pass, and a depthwise conv does few FLOPs per byte it moves. Grouping the profiler's
per-node kernel times by kind (dense conv by kernel size, depthwise conv by kernel size, activation, concat,
layout reorders, the rest), with each conv kind's GFLOP/s, shows which of these costs the time.

    rows = op_breakdown(Path("cache/bench/ghost-n-416x416-fp32.onnx"), left_image, threads=2)
"""

from __future__ import annotations

import json
import os
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import onnxruntime as ort

from edge_runtime.letterbox import letterbox, to_blob

RUNS = 20
ACTIVATIONS = {"QuickGelu", "Sigmoid", "Mul", "HardSwish", "HardSigmoid", "Relu", "Silu"}


def _kind(args: dict) -> tuple[str, float]:
    """(kind, GFLOP of this node) from one profiler event's args."""
    op = args["op_name"]
    if op in ("Conv", "FusedConv", "QLinearConv"):
        shapes = [next(iter(s.values())) for s in args.get("input_type_shape", [])]
        out = [next(iter(s.values())) for s in args.get("output_type_shape", [])]
        wi = 3 if op == "QLinearConv" else 1
        if len(shapes) > wi and len(shapes[wi]) == 4 and out and len(out[0]) == 4:
            w = shapes[wi]
            o = out[0]
            flops = 2 * np.prod(o[1:]) * np.prod(w[1:]) / 1e9
            depthwise = w[1] == 1 and w[0] > 1
            return f"{'depthwise' if depthwise else 'conv'} {w[2]}x{w[3]}", float(flops)
        return "conv (other)", 0.0
    if op in ACTIVATIONS:
        return "activation (SiLU etc.)", 0.0
    if op == "Concat":
        return "concat", 0.0
    if op in ("QuantizeLinear", "DequantizeLinear", "DynamicQuantizeLinear"):
        return "quantize / dequantize", 0.0
    if op in ("ReorderInput", "ReorderOutput", "Transpose", "Reshape"):
        return "layout (reorder, transpose)", 0.0
    return "other", 0.0


def op_breakdown(model: Path, image: np.ndarray, threads: int = 2, runs: int = RUNS) -> dict:
    """Per-kind ms per inference and GFLOP/s, plus the profiled run's total ms."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    warmup = 3
    with tempfile.TemporaryDirectory() as tmp:
        so.enable_profiling = True
        so.profile_file_prefix = os.path.join(tmp, "ort")
        sess = ort.InferenceSession(str(model), so, providers=["CPUExecutionProvider"])
        shape = sess.get_inputs()[0].shape
        blob = to_blob(letterbox(image, (int(shape[2]), int(shape[3])))[0])
        name = sess.get_inputs()[0].name
        for _ in range(warmup + runs):
            sess.run(None, {name: blob})
        events = json.loads(Path(sess.end_profiling()).read_text())
    model_runs = [e for e in events if e.get("cat") == "Session" and e["name"] == "model_run"]
    timed = model_runs[warmup:]
    t_from = timed[0]["ts"]  # node events of the warm-up runs come before this
    us: dict[str, float] = defaultdict(float)
    gflop: dict[str, float] = defaultdict(float)
    total_run_us = [e["dur"] for e in timed]
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time") and e["ts"] >= t_from:
            kind, g = _kind(e["args"])
            us[kind] += e["dur"]
            gflop[kind] += g
    kinds = {}
    for kind in sorted(us, key=lambda k: -us[k]):
        ms = us[kind] / runs / 1e3
        row = {"ms": round(ms, 3)}
        if gflop[kind]:
            row["gflop"] = round(gflop[kind] / runs, 4)
            row["gflop_per_s"] = round(gflop[kind] / (us[kind] / 1e6), 2)
        kinds[kind] = row
    return {"model": model.name, "runs": runs, "run_ms_p50": round(float(np.median(total_run_us)) / 1e3, 2),
            "kernel_ms": round(sum(us.values()) / runs / 1e3, 2), "kinds": kinds}


def ghost_breakdown(cache: Path, image: np.ndarray, threads: int = 2) -> list[dict]:
    """op_breakdown of base, ghost and the 3x3 probe at the largest n-scale FP32 size built."""
    for size in ("640x640", "416x416", "320x320"):
        names = [f"base-n-{size}-fp32.onnx", f"ghost-n-{size}-fp32.onnx", f"ghost@dw3-n-{size}-fp32.onnx"]
        paths = [Path(cache) / n for n in names]
        if all(p.is_file() for p in paths[:2]):
            return [op_breakdown(p, image, threads) for p in paths if p.is_file()]
    return []
