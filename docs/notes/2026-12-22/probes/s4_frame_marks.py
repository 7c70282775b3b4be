"""Probe (fourth session): one frame of the bench loop marked call by call (on_rectified, detect, locate, plan_frame, the write, the ACK), the first call of each per frame; p50 of each gap over 300 frames.

    .venv/bin/python docs/notes/2026-12-22/probes/s4_frame_marks.py
"""
import os, sys, time
sys.path.insert(0, ".")
import numpy as np
from pathlib import Path
import bench.pipeline as bp
from bench.frames import render_frames, replay_capture
import edge_runtime.loop as loopm
import edge_runtime.detector as detm
os.sched_setaffinity(0, {0, 1})
M = {}
def mark(k):
    M.setdefault(k, time.monotonic())
orig_detect = detm.Detector.detect
def detect(self, *a, **k):
    mark("detect>"); r = orig_detect(self, *a, **k); mark("<detect"); return r
detm.Detector.detect = detect
orig_on = loopm.Perception.on_rectified
def on_rect(self, *a, **k):
    mark("on>"); r = orig_on(self, *a, **k); mark("<on"); return r
loopm.Perception.on_rectified = on_rect
import edge_runtime.locate as locm
orig_loc = locm.Locator.locate
def loc(self, *a, **k):
    mark("locate>"); r = orig_loc(self, *a, **k); mark("<locate"); return r
locm.Locator.locate = loc
orig_plan = bp.plan_frame
def pf(*a, **k):
    mark("plan>"); r = orig_plan(*a, **k); mark("<plan"); return r
bp.plan_frame = pf
stages = bp.build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), threads=2)
cap = replay_capture(render_frames(4, 2))
bp.run_frames(stages, cap, 10)
gaps = {}
orig_cap = bp._capture
def capture(*a, **k):
    M.clear(); return orig_cap(*a, **k)
bp._capture = capture
orig_record = bp._record
def record(run, ms, t_start):
    seq = [("start", t_start), ("on>", M["on>"]), ("detect>", M["detect>"]), ("<detect", M["<detect"]), ("locate>", M["locate>"]),
           ("<locate", M["<locate"]), ("<on", M["<on"]), ("plan>", M["plan>"]), ("<plan", M["<plan"]), ("write", ms["t_write"]), ("end", ms["t_end"])]
    for (a, ta), (b, tb) in zip(seq, seq[1:]):
        gaps.setdefault(f"{a} .. {b}", []).append((tb - ta) * 1e3)
    return orig_record(run, ms, t_start)
bp._record = record
run = bp.run_frames(stages, cap, 300, paired_bare=True)
cap.close(); stages.close()
for k, v in gaps.items():
    print(f"{k:22s} p50 {np.median(v):7.3f} ms")
print("e2e p50 %.3f bare p50 %.3f" % (np.median(run.e2e_ms), np.median(run.bare_ms)))
print("stage p50", {s: round(float(np.median(run.stage_ms[s])), 3) for s in bp.STAGES})
