import sys, time, os
sys.path.insert(0, ".")
os.sched_setaffinity(0, {0, 1})
from pathlib import Path
import numpy as np
from bench.pipeline import build_stages, run_frames
from bench.frames import render_frames, replay_capture
frames = render_frames(4, 2)
st = build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), 2)
link = st.link
W = []
orig = link._write
def timed(wire, msg):
    t = time.monotonic(); orig(wire, msg); W.append((time.monotonic() - t) * 1e3)
link._write = timed
cap = replay_capture(frames)
run_frames(st, cap, 20)
pid = st.emulator.pid
def med(r, k): return round(float(np.median(r.stage_ms[k])), 3)
for rnd in range(3):
    for mode in ("normal", "idle"):
        os.sched_setscheduler(pid, os.SCHED_IDLE if mode == "idle" else os.SCHED_OTHER, os.sched_param(0))
        W.clear()
        r = run_frames(st, cap, 80)
        e2e, tw = np.median(r.e2e_ms), np.median(r.to_write_ms)
        print(f"{mode:6s} e2e {e2e:.2f} to_write {tw:.2f} ack_wait {np.median(np.subtract(r.e2e_ms, r.to_write_ms)):.3f} write_call {np.median(W):.3f} link {med(r, 'link')} infer {med(r, 'infer')} lb {med(r, 'letterbox')} nms {med(r, 'nms')} locate {med(r, 'locate')} plan {med(r, 'plan')}")
st.close()
