"""Probe (2026-12-18, issue 9): the coarse locate pass at coarse_area_px 3000 / 1500 / 750, interleaved after inferences.

Run from the repository root: .venv/bin/python docs/notes/2026-12-18/probes/coarseexp.py
"""
import time, numpy as np, cv2, os, statistics as st
from _setup import loop_parts
cfg, p, pairs, dets = loop_parts()
det=p.detector; m=cfg.model; L=p.locator
print("levels", [[L._level(b[:4]) for b in d.tolist()] for d in dets])
areas=[3000,1500,750]
rec={a:[] for a in areas}
for i in range(300):
    l,r=pairs[i%8]
    for a in areas:
        det.infer(det._writer.blob)
        L.coarse_area_px=a
        t=time.perf_counter(); L.locate(l,r,dets[i%8],refine=False); rec[a].append((time.perf_counter()-t)*1e3)
L.coarse_area_px=3000
print({a:round(st.median(v),3) for a,v in rec.items()})
