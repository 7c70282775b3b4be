"""Probe (2026-12-18, issue 9): letterbox + infer + nms + locate (Perception.on_rectified) against a bare inference,
with ORT's allow_spinning set by SPIN=0|1 (and cv2 threads by CVT=N). One setting per process:

    SPIN=1 .venv/bin/python docs/notes/2026-12-18/probes/spinning.py
    SPIN=0 .venv/bin/python docs/notes/2026-12-18/probes/spinning.py
"""
import time, sys, numpy as np, cv2, os, statistics as st
if os.environ.get("CVT"): cv2.setNumThreads(int(os.environ["CVT"]))
import edge_runtime.detector as D
import onnxruntime as ort
orig=ort.SessionOptions
spin=os.environ.get("SPIN","1")
class SO(orig):
    def __init__(self):
        super().__init__(); self.add_session_config_entry("session.intra_op.allow_spinning", spin)
D.ort.SessionOptions=SO
from _setup import loop_parts
from edge_runtime.rectify import RectifiedPair
cfg, p, pairs, _dets = loop_parts()
blobs=[]
for l,r in pairs:
    p.detector._writer(l); blobs.append(p.detector._writer.blob.copy())
def run(n=300):
    rec={k:[] for k in ("letterbox","infer","nms","locate","total","bare")}
    for i in range(n):
        l,r=pairs[i%8]
        t=time.perf_counter()
        s=p.on_rectified(RectifiedPair(l,r),{})  # the 2026-12-22 signature: a rectify.RectifiedPair
        rec["total"].append((time.perf_counter()-t)*1e3)
        for k in ("letterbox","infer","nms","locate"): rec[k].append(s.stage_ms[k])
        t=time.perf_counter(); p.detector.infer(blobs[i%8]); rec["bare"].append((time.perf_counter()-t)*1e3)
    return {k:round(st.median(v),3) for k,v in rec.items()}
run(20)
r=run(400); print(os.environ.get("SPIN"), os.environ.get("CVT"), r, "ratio", round(r["total"]/r["bare"],3))
