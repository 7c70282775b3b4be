"""Letterbox, NMS and the coarse locate timed right after an inference and again straight after (caches warm)."""
import sys, time
sys.path.insert(0, "docs/notes/2026-12-18/probes"); sys.path.insert(0, ".")
from _setup import loop_parts, median
import numpy as np
from edge_runtime.loop import plan_frame
from edge_runtime.nms import non_max_suppression
cfg, p, pairs, dets = loop_parts()
det, loc = p.detector, p.locator
tool = np.array([0.0, 0.0, 2.0])
m = cfg.model
def post(L, R):
    t0 = time.perf_counter()
    lb = det._writer(L); t1 = time.perf_counter()
    raw = det.infer(det._writer.blob); t2 = time.perf_counter()
    d = lb.boxes_to_source(non_max_suppression(raw, m.conf_threshold, m.iou_threshold, max_det=m.max_det)[0]); t3 = time.perf_counter()
    located = loc.locate(L, R, d, refine=False); t4 = time.perf_counter()
    return (t1 - t0, t3 - t2, t4 - t3), raw, d
def again(L, R, raw):
    t2 = time.perf_counter()
    d = det._writer.__call__  # no-op
    lb = det._writer(L); t1 = time.perf_counter()
    d = lb.boxes_to_source(non_max_suppression(raw, m.conf_threshold, m.iou_threshold, max_det=m.max_det)[0]); t3 = time.perf_counter()
    located = loc.locate(L, R, d, refine=False); t4 = time.perf_counter()
    return (t1 - t2, t3 - t1, t4 - t3)
C, W = [], []
for r in range(15):
    for L, R in pairs:
        c, raw, d = post(L, R); C.append(c); W.append(again(L, R, raw))
C, W = np.array(C) * 1e3, np.array(W) * 1e3
print("after inference (cold): letterbox %.3f nms %.3f locate %.3f" % tuple(np.median(C, 0)))
print("right again (warm):     letterbox %.3f nms %.3f locate %.3f" % tuple(np.median(W, 0)))
