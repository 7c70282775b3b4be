import sys, time
sys.path.insert(0, "docs/notes/2026-12-18/probes"); sys.path.insert(0, ".")
from _setup import loop_parts, median
import numpy as np
from edge_runtime.nms import non_max_suppression
from edge_runtime.letterbox import BlobWriter
from edge_runtime.locate import _Pair
from edge_runtime import fastpath
cfg, p, pairs, dets = loop_parts()
det = p.detector; loc = p.locator
W = {f: BlobWriter(det.meta.imgsz_hw, det.meta.letterbox_color, fast=f) for f in (False, True)}
T = {}
def tm(k, f, *a):
    t = time.perf_counter(); r = f(*a); T.setdefault(k, []).append((time.perf_counter() - t) * 1e3); return r
for r in range(25):
    for (L, R), d in zip(pairs, dets):
        for fast in (False, True):
            det.infer(W[fast].blob)  # cold caches, as in the loop
            tm(f"lb_{fast}", W[fast], L)
            raw = det.infer(W[fast].blob)
            dd = tm(f"nms_{fast}", lambda: non_max_suppression(raw, 0.25, 0.45, max_det=300, fast=fast)[0])
            loc._kernels = fastpath.kernels if fast else None
            pr = _Pair(L, R)
            tm(f"coarse_{fast}", lambda: [loc._coarse_box(pr, b) for b in np.asarray(d, np.float64)[:, :4].tolist()])
print({k: median(v) for k, v in sorted(T.items())})
