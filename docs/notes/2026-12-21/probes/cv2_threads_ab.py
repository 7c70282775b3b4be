"""cv2.setNumThreads(1) against (2) for the loop, alternated in rounds of 16 frames in one process."""
import os, sys, time
sys.path.insert(0, ".")
os.sched_setaffinity(0, {0, 1})
from pathlib import Path
import numpy as np, cv2
from bench.frames import render_frames, replay_capture
from bench.pipeline import build_stages, run_frames, Run
frames = render_frames(4, 2)
st = build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), 2)
cap = replay_capture(frames)
run_frames(st, cap, 20)
def med(v): return round(float(np.median(v)), 3)
runs = {1: Run(), 2: Run()}
for r in range(12):
    for t in (1, 2):
        cv2.setNumThreads(t)
        runs[t].extend(run_frames(st, cap, 16))
for t, r in runs.items():
    print("cv2 threads", t, {k: med(v) for k, v in r.stage_ms.items() if k not in ("capture", "rectify")}, "e2e", med(r.e2e_ms), "e2e-infer", med(np.array(r.e2e_ms) - np.array(r.stage_ms["infer"])))
st.close()
