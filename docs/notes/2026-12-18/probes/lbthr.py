"""Probe (2026-12-18, issue 9): letterbox in one thread against two halves (a worker resizes and converts the bottom half).

Run from the repository root: .venv/bin/python docs/notes/2026-12-18/probes/lbthr.py
"""
import time, numpy as np, cv2, os, statistics as st, threading
from concurrent.futures import ThreadPoolExecutor
from _setup import loop_parts
cfg, p, pairs, dets = loop_parts()
det=p.detector; W=det._writer
blob=W.blob; top,h,w=12,360,640
res=np.empty((h,w,3),np.uint8); planes=[np.empty((h,w),np.uint8) for _ in range(3)]
S=np.float32(1/255)
pool=ThreadPoolExecutor(1)
def half(img, r0, r1):
    cv2.resize(img[2*r0:2*r1], (w, r1-r0), dst=res[r0:r1], interpolation=cv2.INTER_LINEAR)
    for c in range(3):
        pl=planes[c][r0:r1]
        cv2.extractChannel(res[r0:r1], 2-c, dst=pl) if False else None
    sub=res[r0:r1]
    ps=[np.empty((r1-r0,w),np.uint8) for _ in range(3)]
    cv2.split(sub, ps)
    for c,pl in enumerate(ps[::-1]):
        np.multiply(pl, S, out=blob[0,c,top+r0:top+r1], dtype=np.float32)
def T(img):
    f=pool.submit(half, img, 180, 360); half(img, 0, 180); f.result()
def A(img): W(img)
W(pairs[0][0]); ref=blob.copy(); T(pairs[0][0]); print("T maxdiff", np.abs(blob-ref).max())
rec={"A":[],"T":[]}
for i in range(400):
    l=pairs[i%8][0]
    for k,f in (("A",A),("T",T)):
        det.infer(blob); time.sleep(0.003)
        t=time.perf_counter(); f(l); rec[k].append((time.perf_counter()-t)*1e3)
print({k:round(st.median(v),3) for k,v in rec.items()})
