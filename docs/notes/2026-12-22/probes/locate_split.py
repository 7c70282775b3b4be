"""Probe (2026-12-22, third session, issue 9): the loop's locate stage split into its parts, inside the bench's own
loop (bench.pipeline.run_frames: ideal sim rig, emulator in its own process): the coarse searches (one
coarse_many call a frame) against the per-box Python around them, p50 of each part's sum per frame.

    .venv/bin/python docs/notes/2026-12-22/probes/locate_split.py
"""
import os, sys, time, functools, numpy as np
from pathlib import Path
os.sched_setaffinity(0, {0, 1})
import bench.pipeline as pipeline
import edge_runtime.locate as L
from bench.frames import render_frames, replay_capture
acc = {}
def wrap(owner, name):
    f = getattr(owner, name)
    @functools.wraps(f)
    def g(*a, **k):
        t = time.perf_counter_ns()
        try: return f(*a, **k)
        finally: acc[name] = acc.get(name, 0) + time.perf_counter_ns() - t
    setattr(owner, name, g)
for n in ("_coarse_region", "_coarse_call", "_match_from", "_located_flat", "_coarse_boxes", "locate", "_check_box", "_inner", "_level"):
    wrap(L.Locator, n)
wrap(L, "_Pair")
stages = pipeline.build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), threads=2)
loc = stages.perception.locator
K = loc._kernels
class T:
    def __getattr__(self, n): return getattr(K, n)
    def coarse_many(self, s):
        t0 = time.perf_counter_ns(); r = K.coarse_many(s); acc["kernel"] = acc.get("kernel", 0) + time.perf_counter_ns() - t0; return r
loc._kernels = T()
per = {}
orig = stages.perception.on_rectified
def on_rect(pair, ms):
    acc.clear(); r = orig(pair, ms)
    for k, v in acc.items(): per.setdefault(k, []).append(v / 1e3)
    per.setdefault("stage.locate", []).append(ms["locate"] * 1e3)
    return r
stages.perception.on_rectified = on_rect
cap = replay_capture(render_frames())
pipeline.run_frames(stages, cap, 30); per.clear()
pipeline.run_frames(stages, cap, 200)
for k, v in sorted(per.items()): print(f"  {k:16s} p50 {np.median(v):7.1f} us")
stages.close()
