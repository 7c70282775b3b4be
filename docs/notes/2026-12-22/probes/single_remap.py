"""Probe (2026-12-22, second session, issue 9): the detector's input with a real calibration, made by one remap
straight from the raw left eye at 640x360 (Rectifier._maps_at(..., from_full=True)) against what the loop does
(rectify_small: the INTER_LINEAR 1:2 resize, then a remap at that size). Both are compared with the detector
run on the full rectified eye (its letterbox resizes that: the reference), on 24 distorted-rig frames.

    .venv/bin/python docs/notes/2026-12-22/probes/single_remap.py
"""
import os, time, numpy as np, cv2
os.sched_setaffinity(0, {0, 1})
from bench.frames import render_frames
from calib.sim_rig import sim_calibration, sim_rig
from edge_runtime.rectify import Rectifier
from edge_runtime.capture import split_side_by_side
from edge_runtime.detector import Detector
from edge_runtime.model_files import default_model_path
frames = render_frames(stacks=6, per_stack=4, rig="distorted")
rect = Rectifier(sim_calibration(sim_rig("distorted")))
det = Detector(default_model_path(), threads=2); det.warmup()
mf = rect._maps_at((640, 360), 0, from_full=True)
def iou(a, b):
    x1, y1 = max(a[0], b[0]), max(a[1], b[1]); x2, y2 = min(a[2], b[2]), min(a[3], b[3])
    i = max(x2 - x1, 0) * max(y2 - y1, 0); return i / ((a[2]-a[0])*(a[3]-a[1]) + (b[2]-b[0])*(b[3]-b[1]) - i)
na = nb = matched = 0; dev = []; conf_d = []; pix = []
devs = {"A": [], "B": []}
ta, tb = [], []
for f in frames:
    l, r = split_side_by_side(f.side_by_side)
    t = time.perf_counter(); A = rect.rectify_small(l, (640, 360)); ta.append(time.perf_counter() - t)
    t = time.perf_counter(); B = cv2.remap(l, mf[0], mf[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT); tb.append(time.perf_counter() - t)
    pix.append(np.abs(A.astype(int) - B.astype(int))[8:-8, 8:-8].mean())
    da, _ = det.detect(A, source_hw=(720, 1280)); db, _ = det.detect(B, source_hw=(720, 1280))
    full_l, _r = rect.rectify(l, r)
    dc, _ = det.detect(full_l)
    for name, dx in (("A", da), ("B", db)):
        for c in dc:
            best = max(dx, key=lambda b: iou(c, b), default=None)
            if best is not None and iou(c, best) > 0.5:
                devs[name].append(np.abs(c[:4] - best[:4]).max())
    na += len(da); nb += len(db)
    for a in da:
        best = max(db, key=lambda b: iou(a, b), default=None)
        if best is not None and iou(a, best) > 0.5:
            matched += 1; dev.append(np.abs(a[:4] - best[:4]).max()); conf_d.append(abs(a[4] - best[4]))
print(f"{len(frames)} frames: dets resize+remap {na}, single remap {nb}, matched {matched}; box max-corner dev px p50 {np.median(dev):.2f} p95 {np.percentile(dev, 95):.2f} max {max(dev):.2f}; conf diff p95 {np.percentile(conf_d, 95):.3f}")
print(f"pixel mean abs diff {np.mean(pix):.2f}; time resize+remap {np.median(ta)*1e3:.2f} ms, single remap {np.median(tb)*1e3:.2f} ms (warm-ish)")

for k, v in devs.items():
    print(k, "vs full-rectify reference: matched", len(v), "dev p50 %.2f p95 %.2f max %.2f" % (np.median(v), np.percentile(v, 95), max(v)))
