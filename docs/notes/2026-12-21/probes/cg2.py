import numpy as np, sys
sys.path.insert(0, ".")
from edge_runtime import _fastpath as F
z = dict(np.load("/tmp/coldpick-probe-frames.npz")); L, R = z["L"][2], z["R"][2]
args = [(457, 232, 528, 282, 2, 10, 84), (94, 220, 174, 270, 2, 10, 84), (466, 34, 536, 78, 2, 10, 84)]
for _ in range(3):
    for a in args: F.coarse(L, R, *a)
