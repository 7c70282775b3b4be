"""Probe (fourth session): the calibrated rectify stage after an inference, in parts (resize, remap at the detector's scale, LazyEye allocations).
"""
import os, time, sys
import numpy as np, cv2
sys.path.insert(0, ".")
from pathlib import Path
import bench.pipeline as pipeline
from bench.frames import render_frames
from calib.sim_rig import sim_rig, sim_calibration
from edge_runtime.rectify import Rectifier, LazyEye
os.sched_setaffinity(0, {0, 1})
MODEL = Path("models/weights/coldpick-all-n-384x640.onnx")
stages = pipeline.build_stages(MODEL, threads=2)
det = stages.perception.detector
frames = render_frames(2, 2, rig="distorted")
cal = sim_calibration(sim_rig("distorted"))
r = Rectifier(cal)
f = frames[0]
sbs = f.side_by_side; L, R = sbs[:, :1280], sbs[:, 1280:]
small = (640, 360)
out = {}
def t(name, fn):
    det.infer(det.input_blob)
    t0 = time.perf_counter(); fn(); out.setdefault(name, []).append((time.perf_counter()-t0)*1e6)
m = r._maps_at(small, 0)
rs = cv2.resize(L, small, interpolation=cv2.INTER_LINEAR)
for i in range(150):
    t("resize", lambda: cv2.resize(L, small, interpolation=cv2.INTER_LINEAR))
    t("remap_small", lambda: cv2.remap(rs, m[0], m[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))
    t("rectify_small", lambda: r.rectify_small(L, small))
    t("lazy_all", lambda: r.rectify_lazy(L, R, small_wh=small))
    t("empty2", lambda: (np.empty(L.shape, np.uint8), np.empty(L.shape, np.uint8), np.zeros(720, bool)))
    t("lazyeye", lambda: LazyEye(L, r._maps[0]))
for k, v in out.items():
    print(f"{k:14s} p50 {np.median(v):7.1f} us")
stages.close()
