"""Probe (fourth session): the bench loop's link stage split call by call (ready_status, first_move, send_move, build, encode, the write, the wait for the reply), wrapped in time marks.
"""
import os, sys, time
sys.path.insert(0, ".")
import numpy as np
from pathlib import Path
import bench.pipeline as pipeline
from bench.frames import render_frames
from edge_runtime import plan as planm
from firmware_protocol import link as linkm, codec
os.sched_setaffinity(0, {0, 1})
T = []
def wrap(obj, name, label=None):
    f = getattr(obj, name)
    label = label or name
    def w(*a, **k):
        T.append((label + ">", time.perf_counter()))
        r = f(*a, **k)
        T.append(("<" + label, time.perf_counter()))
        return r
    setattr(obj, name, w)
wrap(planm.Picker, "ready_status"); wrap(planm.Picker, "first_move"); wrap(planm.Picker, "send_move")
wrap(linkm.HostLink, "send"); wrap(linkm.HostLink, "_send_locked"); wrap(linkm.HostLink, "_write")
wrap(linkm.HostLink, "_port_write"); wrap(linkm.HostLink, "_check_reply")
wrap(codec, "build"); wrap(codec, "encode")
wrap(planm, "to_um")
stages = pipeline.build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), threads=2)

from bench.run import replay_capture
from bench.pipeline import run_frames, _capture, _rest
import bench.pipeline as bp
frames = render_frames(4, 2)
cap = replay_capture(frames)
run_frames(stages, cap, 10)
orig_rest = bp._rest
segs = {}
def rest(stages_, pair, ms, run):
    T.clear()
    t0 = time.perf_counter()
    r = orig_rest(stages_, pair, ms, run)
    # first send only (the frame's command)
    prev = None
    for label, t in T:
        if prev is not None:
            key = prev[0] + " .. " + label
            segs.setdefault(key, []).append((t - prev[1]) * 1e6)
        prev = (label, t)
        if label == "<send_move": break
    return r
bp._rest = rest
run_frames(stages, cap, 300, paired_bare=True)
stages.close(); cap.close()
for k, v in segs.items():
    if len(v) > 100:
        print(f"{k:34s} p50 {np.median(v):7.1f} us n {len(v)}")
