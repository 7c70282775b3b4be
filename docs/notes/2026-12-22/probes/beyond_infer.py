"""Probe (2026-12-22, second session, issue 9): where the milliseconds beyond inference go, call by call, inside
the bench's own loop (bench.pipeline.run_frames: ideal sim rig, emulator in its own process).

Each named function is wrapped with a perf_counter timer; the coarse stereo kernel is timed separately, so
"Locator._coarse_box" minus "kernel.coarse" is the per-box Python. Per frame, the sum of each function's calls;
the p50 over the frames. The wrappers add about 0.3 us a call. The target's refine, which the loop runs after
the end-to-end span (while the first move travels), is left out, so every figure is inside that span.

    .venv/bin/python docs/notes/2026-12-22/probes/beyond_infer.py [FRAMES]
"""

from __future__ import annotations

import functools
import os
import sys
import time
from pathlib import Path

import numpy as np

import bench.pipeline as pipeline
import edge_runtime.detector as detector
import edge_runtime.letterbox as letterbox
import edge_runtime.locate as locate
import edge_runtime.loop as loop
import edge_runtime.plan as plan
import firmware_protocol.link as link
from bench.frames import render_frames, replay_capture

MODEL = Path("models/weights/coldpick-all-n-384x640.onnx")
WRAPPED = [(detector, "non_max_suppression"), (letterbox.Letterbox, "boxes_to_source"),
           (locate.Locator, "_coarse_box"), (locate.Locator, "_located"), (loop, "covered_by_better"),
           (loop, "column_blocked"), (plan.Picker, "tool_world_m"), (plan.Picker, "first_move"),
           (plan.Picker, "send_move"), (link.HostLink, "_write")]


def main() -> None:
    os.sched_setaffinity(0, {0, 1})
    frames_n = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    acc: dict[str, int] = {}

    def wrap(owner, name: str) -> None:
        f, label = getattr(owner, name), f"{getattr(owner, '__name__', '')}.{name}"

        @functools.wraps(f)
        def timed(*a, **k):
            t = time.perf_counter_ns()
            try:
                return f(*a, **k)
            finally:
                acc[label] = acc.get(label, 0) + time.perf_counter_ns() - t
        setattr(owner, name, timed)

    for owner, name in WRAPPED:
        wrap(owner, name)
    stages = pipeline.build_stages(MODEL, threads=2)
    kernels = stages.perception.locator._kernels

    class TimedKernels:
        def __getattr__(self, n):
            return getattr(kernels, n)

        def coarse(self, *a):
            t = time.perf_counter_ns()
            try:
                return kernels.coarse(*a)
            finally:
                acc["kernel.coarse"] = acc.get("kernel.coarse", 0) + time.perf_counter_ns() - t

    stages.perception.locator._kernels = TimedKernels()
    on_rectified = stages.perception.on_rectified

    def no_refine(pair, stage_ms):  # the refine runs after the end-to-end span: not timed here
        seen = on_rectified(pair, stage_ms)
        seen.refine = None
        return seen

    stages.perception.on_rectified = no_refine
    per: dict[str, list[float]] = {}
    rest = pipeline._rest

    def timed_rest(st, pair, ms, run):
        acc.clear()
        seq = rest(st, pair, ms, run)
        for k, v in acc.items():
            per.setdefault(k, []).append(v / 1e3)
        for k in ("letterbox", "nms", "locate", "plan", "link"):
            per.setdefault("stage." + k, []).append(ms[k] * 1e3)
        return seq

    pipeline._rest = timed_rest
    capture = replay_capture(render_frames())
    pipeline.run_frames(stages, capture, 30)  # warm-up
    per.clear()
    run = pipeline.run_frames(stages, capture, frames_n)
    print(f"{frames_n} frames: e2e p50 {np.median(run.e2e_ms):.2f} ms, infer p50 {np.median(run.stage_ms['infer']):.2f} ms, "
          f"to the write p50 {np.median(run.to_write_ms):.2f} ms")
    for k in sorted(per):
        print(f"  {k:44s} p50 {np.median(per[k]):7.1f} us")
    stages.close()


if __name__ == "__main__":
    main()
