"""Probe (2026-12-18, issue 9): letterbox parts after an inference (cold caches): current BlobWriter, cv2.multiply, blobFromImage, INTER_AREA, resize alone, resize+split.

Run from the repository root: .venv/bin/python docs/notes/2026-12-18/probes/lbexp.py
"""
import time, numpy as np, cv2, os, statistics as st
from _setup import loop_parts
cfg, p, pairs, dets = loop_parts()
det=p.detector; W=det._writer
blob=W.blob
top,left=12,0; h,w=360,640
res=np.empty((h,w,3),np.uint8); planes=[np.empty((h,w),np.uint8) for _ in range(3)]
S=np.float32(1/255)
def A(img):  # current
    W(img)
def resize_only(img):
    cv2.resize(img,(w,h),dst=res,interpolation=cv2.INTER_LINEAR)
def resize_split(img):
    cv2.resize(img,(w,h),dst=res,interpolation=cv2.INTER_LINEAR); cv2.split(res,planes)
def B(img):  # cv2 convert into blob views
    cv2.resize(img,(w,h),dst=res,interpolation=cv2.INTER_LINEAR); cv2.split(res,planes)
    for c,pl in enumerate(planes[::-1]):
        cv2.multiply(pl, 1/255, dst=blob[0,c,top:top+h], dtype=cv2.CV_32F)
def C(img):
    b=cv2.dnn.blobFromImage(img,1/255,(w,h),swapRB=True)
    blob[0,:,top:top+h]=b[0]
def D(img):  # INTER_AREA
    cv2.resize(img,(w,h),dst=res,interpolation=cv2.INTER_AREA); cv2.split(res,planes)
    for c,pl in enumerate(planes[::-1]):
        cv2.multiply(pl, 1/255, dst=blob[0,c,top:top+h], dtype=cv2.CV_32F)
# correctness
W(pairs[0][0]); ref=blob.copy(); B(pairs[0][0]); print("B maxdiff", np.abs(blob-ref).max()); C(pairs[0][0]); print("C maxdiff", np.abs(blob-ref).max())
fns=dict(A=A,B=B,C=C,D=D,resize_only=resize_only,resize_split=resize_split)
rec={k:[] for k in fns}
for i in range(600):
    l=pairs[i%8][0]
    for k,f in fns.items():
        det.infer(blob)
        t=time.perf_counter(); f(l); rec[k].append((time.perf_counter()-t)*1e3)
print({k:round(st.median(v),3) for k,v in rec.items()})
