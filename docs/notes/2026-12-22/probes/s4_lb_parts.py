"""Probe (fourth session): the letterbox after an inference: cv2.resize and the planes kernel apart and together. CVT=1 runs OpenCV on one thread.
"""
import os, time, sys
import numpy as np, cv2
sys.path.insert(0, ".")
from pathlib import Path
import bench.pipeline as pipeline
from bench.frames import render_frames
from edge_runtime import fastpath
os.sched_setaffinity(0, {0, 1}); cv2.setNumThreads(int(os.environ.get("CVT", "2")))
stages = pipeline.build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), threads=2)
det = stages.perception.detector
frames = render_frames(2, 2)
L = np.ascontiguousarray(frames[0].left)
k = fastpath.use(None)
small = np.empty((360, 640, 3), np.uint8)
blob = det.input_blob
out = {}
def t(name, fn):
    det.infer(blob)
    t0 = time.perf_counter(); fn(); out.setdefault(name, []).append((time.perf_counter()-t0)*1e6)
for i in range(200):
    t("resize", lambda: cv2.resize(L, (640, 360), dst=small, interpolation=cv2.INTER_LINEAR))
    t("planes", lambda: k.planes(small, blob, 12, 0))
    t("both", lambda: (cv2.resize(L, (640, 360), dst=small, interpolation=cv2.INTER_LINEAR), k.planes(small, blob, 12, 0)))
for kk, v in out.items():
    print(f"{kk:10s} p50 {np.median(v):7.1f} us p10 {np.percentile(v,10):7.1f}")
stages.close()
