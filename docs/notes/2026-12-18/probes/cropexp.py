"""Probe (2026-12-18, issue 9): the coarse locate pass after an inference, split into its crops (resize+grey), its matchTemplate calls and the rest (Python).

Run from the repository root: .venv/bin/python docs/notes/2026-12-18/probes/cropexp.py
"""
import time, numpy as np, cv2, os, statistics as st
import edge_runtime.locate as LC
from _setup import loop_parts
cfg, p, pairs, dets = loop_parts()
det=p.detector; W=det._writer; m=cfg.model; L=p.locator
acc={"crop":0.0,"mt":0.0}
oc=LC._Pair.crop
def crop(self,*a):
    t=time.perf_counter(); r=oc(self,*a); acc["crop"]+=time.perf_counter()-t; return r
LC._Pair.crop=crop
omt=cv2.matchTemplate
def mt(*a):
    t=time.perf_counter(); r=omt(*a); acc["mt"]+=time.perf_counter()-t; return r
LC.cv2.matchTemplate=mt
rec={"total":[],"crop":[],"mt":[]}
for i in range(300):
    l,r=pairs[i%8]
    W(l); det.infer(W.blob)
    acc["crop"]=acc["mt"]=0
    t=time.perf_counter(); L.locate(l,r,dets[i%8],refine=False); rec["total"].append((time.perf_counter()-t)*1e3)
    rec["crop"].append(acc["crop"]*1e3); rec["mt"].append(acc["mt"]*1e3)
print({k:round(st.median(v),3) for k,v in rec.items()})
