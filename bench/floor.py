"""The machine's FP32 floor (sgemm GFLOP/s) and a model's conv GFLOPs, so latency reads as a fraction of the floor.

The floor is numpy's float32 matmul (the bundled OpenBLAS) on square matrices, on the cores the bench is
pinned to; the best of several runs is the floor, the median is reported beside it. A model's GFLOPs
follow yolov5's rule (2 x Conv MACs, one image, at the model's own input size): read from the ONNX
metadata (`conv_gflops`, written by bench.variants), else counted from the graph when the onnx package is
installed, else unknown. floor_ms = GFLOPs / (GFLOP/s) x 1000 is what the model would take if every FLOP ran
at sgemm speed; fraction_of_floor = floor_ms / measured ms.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def sgemm_gflops(n: int = 1024, runs: int = 12) -> dict[str, float]:
    """Best and median GFLOP/s of (n x n) @ (n x n) float32 matmuls."""
    rng = np.random.default_rng(0)
    a, b = rng.random((n, n), dtype=np.float32), rng.random((n, n), dtype=np.float32)
    out = np.empty((n, n), dtype=np.float32)
    np.matmul(a, b, out=out)  # warm-up: threads started, pages touched
    rates = []
    for _ in range(runs):
        t0 = time.perf_counter()
        np.matmul(a, b, out=out)
        rates.append(2 * n**3 / (time.perf_counter() - t0) / 1e9)
    return {"best": round(max(rates), 2), "median": round(float(np.median(rates)), 2), "n": n, "runs": runs}


def model_gflops(path: Path, props: dict[str, str]) -> float | None:
    """Conv GFLOPs of an ONNX model: its metadata, else counted from the graph (needs onnx), else None."""
    if "conv_gflops" in props:
        return float(props["conv_gflops"])
    try:
        import onnx
        from onnx import shape_inference
    except ModuleNotFoundError:
        return None
    proto = shape_inference.infer_shapes(onnx.load(str(path)))
    shapes = {v.name: [d.dim_value for d in v.type.tensor_type.shape.dim]
              for v in list(proto.graph.value_info) + list(proto.graph.output) + list(proto.graph.input)}
    inits = {i.name: list(i.dims) for i in proto.graph.initializer}
    macs = 0
    for node in proto.graph.node:
        if node.op_type not in ("Conv", "QLinearConv", "ConvInteger"):
            continue
        w_name = node.input[3] if node.op_type == "QLinearConv" else node.input[1]
        w = inits.get(w_name) or _dq_weight_shape(proto, w_name, inits)
        out = shapes.get(node.output[0])
        if not w or not out or 0 in out:
            return None
        macs += int(np.prod(out[1:])) * int(np.prod(w[1:]))
    return 2 * macs / 1e9


def _dq_weight_shape(proto, name: str, inits: dict[str, list[int]]) -> list[int] | None:
    """The shape behind a QDQ weight: Conv reads DequantizeLinear(initializer)."""
    for node in proto.graph.node:
        if node.op_type == "DequantizeLinear" and node.output[0] == name:
            return inits.get(node.input[0])
    return None
