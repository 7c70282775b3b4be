import sys; sys.path.insert(0, "docs/notes/2026-12-18/probes"); sys.path.insert(0, ".")
from _setup import loop_parts
import numpy as np
cfg, p, pairs, dets = loop_parts()
raws = []
for L, R in pairs:
    p.detector._writer(L); raws.append(p.detector.infer(p.detector._writer.blob))
np.savez("/tmp/coldpick-probe-frames.npz", L=np.stack([a for a, _ in pairs]), R=np.stack([b for _, b in pairs]),
         raw=np.stack(raws), **{f"d{i}": d for i, d in enumerate(dets)})
