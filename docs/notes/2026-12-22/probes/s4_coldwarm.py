"""Probe (fourth session): nms + the coarse locate right after an inference (cold) against the same calls repeated at once (warm).
"""
import os, sys, time
sys.path.insert(0, ".")
import numpy as np
from pathlib import Path
import bench.pipeline as pipeline
from bench.frames import render_frames
from bench.run import replay_capture
from edge_runtime.nms import non_max_suppression
from edge_runtime.loop import plan_frame
os.sched_setaffinity(0, {0, 1})
stages = pipeline.build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), threads=2)
p = stages.perception; det = p.detector
cap = replay_capture(render_frames(4, 2))
pipeline.run_frames(stages, cap, 10)
m = p.model_cfg
res = {"cold": [], "warm": [], "warm2": []}
tool = np.array([1.0, 0.4, 1.0])
for i in range(200):
    frame = cap.next_frame(timeout_s=1)
    pair = p.rectify(frame)
    lb = det._writer(pair.left)
    raw = det.infer(det._writer.blob)
    for k in ("cold", "warm", "warm2"):
        t0 = time.perf_counter()
        dets = non_max_suppression(raw, m.conf_threshold, m.iou_threshold, max_det=m.max_det)[0]
        dets = lb.boxes_to_source(dets)
        located = p.locator.locate(pair.left, pair.right, dets, refine=False, half=pair.half)
        t1 = time.perf_counter()
        res[k].append((t1 - t0) * 1e6)
for k, v in res.items():
    print(f"{k:6s} nms+locate p50 {np.median(v):7.1f} us")
cap.close(); stages.close()
