"""Probe (2026-12-18, issue 9): the coarse pass's per-box NCC as one numba kernel for all boxes, against the shipped cv2 path.

numba is not a coldpick dependency. Install it into a scratch venv first and point NB_SITE at its site-packages:
    python3 -m venv /tmp/nbvenv && /tmp/nbvenv/bin/pip install numba numpy==2.4.6
    NB_SITE=/tmp/nbvenv/lib/python3.11/site-packages .venv/bin/python docs/notes/2026-12-18/probes/nbcoarse.py
"""
import os, sys; sys.path.append(os.environ.get("NB_SITE", "/tmp/nbvenv/lib/python3.11/site-packages"))
import time, numpy as np, cv2, os, statistics as st, math
import numba as nb
import edge_runtime.locate as LC

@nb.njit(cache=True, fastmath=True)
def _block_grey(img, r0, c0, h, w, s, out):
    inv = 1.0 / (s * s)
    for y in range(h):
        for x in range(w):
            acc = 0.0
            for dy in range(s):
                row = r0 + y * s + dy
                for dx in range(s):
                    col = c0 + x * s + dx
                    acc += 0.114 * img[row, col, 0] + 0.587 * img[row, col, 1] + 0.299 * img[row, col, 2]
            out[y, x] = acc * inv

@nb.njit(cache=True, fastmath=True)
def coarse_all(left, right, boxes, out):
    # boxes (m, 7): tx0, ty0, tx1, ty1, s, dmin, dmax (level px); out (m, 3): d full px, c1, distinct
    for b in range(boxes.shape[0]):
        tx0, ty0, tx1, ty1, s, dmin, dmax = boxes[b]
        th, tw = ty1 - ty0, tx1 - tx0
        n = dmax - dmin + 1
        sw = tw + dmax - dmin
        T = np.empty((th, tw), np.float32); S = np.empty((th, sw), np.float32)
        _block_grey(left, ty0 * s, tx0 * s, th, tw, s, T)
        _block_grey(right, ty0 * s, (tx0 - dmax) * s, th, sw, s, S)
        N = th * tw
        tm = T.sum() / N
        tv = 0.0
        for y in range(th):
            for x in range(tw):
                T[y, x] -= tm; tv += T[y, x] * T[y, x]
        cs = np.zeros(sw, np.float64); cq = np.zeros(sw, np.float64)
        for y in range(th):
            for x in range(sw):
                v = S[y, x]; cs[x] += v; cq[x] += v * v
        scores = np.empty(n, np.float32)
        for k in range(n):
            cross = 0.0
            for y in range(th):
                acc = np.float32(0.0)
                for x in range(tw):
                    acc += T[y, x] * S[y, x + k]
                cross += acc
            s1 = 0.0; s2 = 0.0
            for x in range(k, k + tw):
                s1 += cs[x]; s2 += cq[x]
            wv = s2 - s1 * s1 / N
            den = math.sqrt(max(tv * wv, 1e-12))
            scores[k] = cross / den
        kb = int(np.argmax(scores)); c1 = scores[kb]
        c2 = -np.inf
        for i in range(1, n - 1):
            if abs(i - 1 - kb) <= 2 - 0 and (i - 1) >= kb - 3 and (i - 1) <= kb + 1:
                continue
            if scores[i] >= scores[i - 1] and scores[i] >= scores[i + 1] and scores[i] > c2:
                c2 = scores[i]
        if c2 == -np.inf:
            c2 = scores.min()
        off = 0.0
        if 0 < kb < n - 1:
            a, bb, c = scores[kb - 1], scores[kb], scores[kb + 1]
            den = a - 2 * bb + c
            if den < 0:
                off = min(max(0.5 * (a - c) / den, -0.5), 0.5)
        distinct = min(max((c1 - max(c2, 0.0)) / 0.15, 0.0), 1.0) if c1 > 0 else 0.0
        out[b, 0] = (dmax - (kb + off)) * s; out[b, 1] = c1; out[b, 2] = distinct

from _setup import loop_parts
cfg, p, pairs, dets = loop_parts()
det=p.detector; W=det._writer; m=cfg.model; L=p.locator
h, w = pairs[0][0].shape[:2]
def boxes_of(d):
    rows=[]; idx=[]
    for i,box in enumerate(np.asarray(d,np.float64)[:, :4].tolist()):
        if L._check_box(box, w, h) != "ok": continue
        inner = L._inner(box, L.inner_frac, w, h)
        if inner is None: continue
        lev=L._level(inner); s=2**lev
        tx0,ty0,tx1,ty1=(int(round(v/s)) for v in inner); tx1,ty1=min(tx1,w//s),min(ty1,h//s)
        dmin=int(np.floor(L.d_min_px/s)); dmax=min(int(np.ceil(L.d_max_px/s)),tx0)
        if dmax-dmin<2 or tx1-tx0<4 or ty1-ty0<4: continue
        rows.append((tx0,ty0,tx1,ty1,s,dmin,dmax)); idx.append(i)
    return np.array(rows,np.int64).reshape(-1,7), idx
t=time.perf_counter(); b,_=boxes_of(dets[2]); o=np.zeros((len(b),3)); coarse_all(pairs[2][0],pairs[2][1],b,o); print("first call (compile or cache) s", round(time.perf_counter()-t,2))
# agreement with cv2 path
diffs=[]
for k in range(8):
    b,idx=boxes_of(dets[k]); o=np.zeros((len(b),3)); coarse_all(pairs[k][0],pairs[k][1],b,o)
    pair=LC._Pair(*pairs[k])
    for j,i in enumerate(idx):
        inner=L._inner(np.asarray(dets[k][i,:4],np.float64).tolist(), L.inner_frac, w, h)
        ref=L._coarse(pair, inner)
        diffs.append((o[j,0]-ref[0], o[j,1]-ref[1], o[j,2]-ref[2]))
diffs=np.abs(np.array(diffs)); print("n", len(diffs), "max |dd| px", diffs[:,0].max().round(3), "median", np.median(diffs[:,0]).round(3), "max |dc1|", diffs[:,1].max().round(3), "max |ddist|", diffs[:,2].max().round(3))
def nbpass(l,r,d):
    b,idx=boxes_of(d); o=np.zeros((len(b),3)); coarse_all(l,r,b,o); return o
def nbkernel_only(l,r,b):
    o=np.zeros((len(b),3)); coarse_all(l,r,b,o)
pre=[boxes_of(d)[0] for d in dets]
rec={"cv2_locate":[],"nb_pass":[],"nb_kernel":[]}
for i in range(300):
    l,r=pairs[i%8]
    for k in rec:
        W(l); det.infer(W.blob)
        t=time.perf_counter()
        if k=="cv2_locate": L.locate(l,r,dets[i%8],refine=False)
        elif k=="nb_pass": nbpass(l,r,dets[i%8])
        else: nbkernel_only(l,r,pre[i%8])
        rec[k].append((time.perf_counter()-t)*1e3)
print({k:round(st.median(v),3) for k,v in rec.items()})
