"""The machine's FP32 floor (sgemm GFLOP/s) and a model's conv GFLOPs, so latency reads as a fraction of the floor.

The floor is numpy's float32 matmul (the bundled OpenBLAS) on square matrices, on the cores the bench is
pinned to; the best of several runs is the floor, the median is reported beside it. A model's GFLOPs
follow yolov5's rule (2 x Conv MACs, one image, at the model's own input size): read from the ONNX
metadata (`conv_gflops`, written by bench.variants), else counted from the graph when the onnx package is
installed, else unknown. floor_ms = GFLOPs / (GFLOP/s) x 1000 is what the model would take if every FLOP ran
at sgemm speed; fraction_of_floor = floor_ms / measured ms.

The machine's wake-up floor under the link stage (wake_round_trip): a 20-byte ping over a raw pty to a
child process that echoes it, the way the loop's command goes to the emulator process, once back to back
and once after a busy gap as long as a frame's inference (the echoing process has slept through it, as the
emulator has). The time inside the writer's write() and the round trip are what any command costs on this
machine before the protocol does anything (docs/benchmarks.md, "Beyond inference", has this machine's).
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
import tty
from pathlib import Path

import numpy as np

# The echo at the pty's far end: read what comes, write it back, stop when the other end closes.
_ECHO = ("import os, sys\nfd = int(sys.argv[1])\nwhile True:\n    try:\n        d = os.read(fd, 256)\n"
         "    except OSError:  # EIO once the other end is closed\n        break\n    if not d:\n        break\n"
         "    os.write(fd, d)\n")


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


def wake_round_trip(gap_s: float = 0.015, pings: int = 100) -> dict[str, float]:
    """p50 ms of write() and of the round trip of a 20-byte pty ping to an echoing child process.

    "warm": pings back to back; "after_gap": each after `gap_s` of busy work in this process (the child has
    been asleep that long, as the emulator is between a loop's commands).
    """
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    child = subprocess.Popen([sys.executable, "-c", _ECHO, str(master)], pass_fds=(master,))
    os.close(master)
    ping = bytes(range(20))
    out: dict[str, float] = {"gap_ms": round(gap_s * 1e3, 1), "pings": pings}
    try:
        for name, gap in (("warm", 0.0), ("warm", 0.0), ("after_gap", gap_s)):  # the first warm pass warms up
            write_ms, rtt_ms = [], []
            for _ in range(pings):
                t_gap = time.perf_counter()
                while time.perf_counter() - t_gap < gap:
                    pass
                t0 = time.perf_counter()
                os.write(slave, ping)
                t1 = time.perf_counter()
                got = b""
                while len(got) < len(ping):
                    if not select.select([slave], [], [], 2.0)[0]:
                        raise TimeoutError("the echo process did not answer within 2 s")
                    got += os.read(slave, 256)
                t2 = time.perf_counter()
                write_ms.append((t1 - t0) * 1e3)
                rtt_ms.append((t2 - t0) * 1e3)
            out[f"{name}_write_ms"] = round(float(np.median(write_ms)), 3)
            out[f"{name}_rtt_ms"] = round(float(np.median(rtt_ms)), 3)
    finally:
        os.close(slave)  # end of file at the child's end
        try:
            child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    return out
