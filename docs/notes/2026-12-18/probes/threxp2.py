"""Probe (2026-12-18, issue 9): the coarse pass in one thread against two (half the boxes on a worker thread); SPIN=0|1 sets ORT's allow_spinning.

Run from the repository root: .venv/bin/python docs/notes/2026-12-18/probes/threxp2.py
"""
import time, numpy as np, cv2, os, statistics as st
from concurrent.futures import ThreadPoolExecutor
import onnxruntime as ort, edge_runtime.detector as D
orig=ort.SessionOptions
class SO(orig):
    def __init__(self):
        super().__init__(); self.add_session_config_entry("session.intra_op.allow_spinning", os.environ.get("SPIN","1"))
D.ort.SessionOptions=SO
import edge_runtime.locate as LC
from _setup import loop_parts
cfg, p, pairs, dets = loop_parts()
det=p.detector; W=det._writer; m=cfg.model; L=p.locator
pool=ThreadPoolExecutor(1)
def threaded(l,r,d):
    t0=time.monotonic()
    d=np.asarray(d,np.float64); pair=LC._Pair(l,r); boxes=d[:,:4].tolist()
    # biggest first alternate
    a=boxes[0::2]; b=boxes[1::2]
    fut=pool.submit(lambda: [L._coarse_box(pair,x) for x in b])
    ma=[L._coarse_box(pair,x) for x in a]
    mb=fut.result()
    matches=[None]*len(boxes); matches[0::2]=ma; matches[1::2]=mb
    return L._located(matches,t0)
def plain(l,r,d): return L.locate(l,r,d,refine=False)
ra=plain(*pairs[3],dets[3]); rb=threaded(*pairs[3],dets[3]); print("same", np.allclose(ra.xyz_world_m, rb.xyz_world_m, equal_nan=True))
rec={"plain":[],"threaded":[]}
for i in range(300):
    l,r=pairs[i%8]
    for k,f in (("plain",plain),("threaded",threaded)):
        W(l); det.infer(W.blob)
        t=time.perf_counter(); f(l,r,dets[i%8]); rec[k].append((time.perf_counter()-t)*1e3)
print({k:round(st.median(v),3) for k,v in rec.items()})
