"""The machine's FP32 floor (sgemm GFLOP/s) and a model's conv GFLOPs, so latency reads as a fraction of the floor.

The floor is numpy's float32 matmul (the bundled OpenBLAS) on square matrices, on the cores the bench is
pinned to; the best of several runs is the floor, the median is reported beside it. A model's GFLOPs
follow yolov5's rule (2 x Conv MACs, one image, at the model's own input size): read from the ONNX
metadata (`conv_gflops`, written by bench.variants), else counted from the graph when the onnx package is
installed, else unknown. floor_ms = GFLOPs / (GFLOP/s) x 1000 is what the model would take if every FLOP ran
at sgemm speed; fraction_of_floor = floor_ms / measured ms.

The machine's wake-up floor under the link stage (PtyPing): a 20-byte ping over a raw pty to a child
process that echoes it, the way the loop's command goes to the emulator process, back to back and after a
busy gap as long as one inference (the echoing process has slept through it, as the emulator has). The
bench pings between its loop rounds, beside the bare inference, so both see the machine as the loop did.
The time inside the writer's write() and the round trip are what any command costs on this machine before
the protocol does anything (docs/benchmarks.md, "What the loop costs beyond inference", has this machine's).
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


class PtyPing:
    """An echoing child process at the far end of a raw pty; ping() times 20-byte round trips to it.

    Samples are kept per case, "warm" (back to back) and "after_gap" (each after gap_s of busy work in this
    process, through which the child sleeps as the emulator does between a loop's commands), so the bench can
    ping between its loop rounds and see the same machine load as the loop. Close it (or use `with`).
    """

    PING = bytes(range(20))

    def __init__(self):
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        self._child = subprocess.Popen([sys.executable, "-c", _ECHO, str(master)], pass_fds=(master,))
        os.close(master)
        self._fd = slave
        self.samples: dict[str, dict[str, list[float]]] = {c: {"write_ms": [], "rtt_ms": []}
                                                           for c in ("warm", "after_gap")}
        self.gaps_ms: list[float] = []
        self._ping(0.0, 10)  # the child's start-up and first wake-ups, not kept

    def __enter__(self) -> PtyPing:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def ping(self, gap_s: float, pings: int) -> None:
        """`pings` back-to-back round trips, then `pings` each after gap_s of busy work; samples kept."""
        self.samples["warm"] = _merge(self.samples["warm"], self._ping(0.0, pings))
        self.samples["after_gap"] = _merge(self.samples["after_gap"], self._ping(gap_s, pings))
        self.gaps_ms.append(gap_s * 1e3)

    def summary(self) -> dict[str, float]:
        """p50 ms per case of write() and of the round trip, the mean gap and the pings per case."""
        out: dict[str, float] = {"gap_ms": round(float(np.mean(self.gaps_ms)), 1) if self.gaps_ms else 0.0,
                                 "pings": len(self.samples["after_gap"]["rtt_ms"])}
        for case, got in self.samples.items():
            for key, values in got.items():
                out[f"{case}_{key}"] = round(float(np.median(values)), 3) if values else None
        return out

    def close(self) -> None:
        """Close this end (the child sees EIO and stops) and reap the child."""
        if self._fd is None:
            return
        os.close(self._fd)
        self._fd = None
        try:
            self._child.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._child.kill()
            self._child.wait()

    def _ping(self, gap_s: float, pings: int) -> dict[str, list[float]]:
        write_ms, rtt_ms = [], []
        for _ in range(pings):
            t_gap = time.perf_counter()
            while time.perf_counter() - t_gap < gap_s:
                pass
            t0 = time.perf_counter()
            os.write(self._fd, self.PING)
            t1 = time.perf_counter()
            got = b""
            while len(got) < len(self.PING):
                if not select.select([self._fd], [], [], 2.0)[0]:
                    raise TimeoutError("the pty echo process did not answer within 2 s")
                got += os.read(self._fd, 256)
            t2 = time.perf_counter()
            write_ms.append((t1 - t0) * 1e3)
            rtt_ms.append((t2 - t0) * 1e3)
        return {"write_ms": write_ms, "rtt_ms": rtt_ms}


def _merge(a: dict[str, list[float]], b: dict[str, list[float]]) -> dict[str, list[float]]:
    return {k: a[k] + b[k] for k in a}


def wake_round_trip(gap_s: float = 0.015, pings: int = 100) -> dict[str, float]:
    """PtyPing's summary of one block of `pings` per case (see PtyPing)."""
    with PtyPing() as ping:
        ping.ping(gap_s, pings)
        return ping.summary()
