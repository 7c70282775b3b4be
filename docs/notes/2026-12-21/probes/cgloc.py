import sys, os
sys.path.insert(0, ".")
import numpy as np, cv2; cv2.setNumThreads(1)
from calib.calibfile import load
from edge_runtime.run_cli import default_calibration_path, loop_locator
from edge_runtime.config import load_config
from edge_runtime.locate import _Pair
from edge_runtime.nms import non_max_suppression
from edge_runtime.letterbox import BlobWriter
from edge_runtime import fastpath
fast = sys.argv[1] == "1"; reps = int(sys.argv[2]); what = sys.argv[3]
z = dict(np.load("/tmp/coldpick-probe-frames.npz"))
cfg = load_config(None, {})
loc = loop_locator(cfg, load(default_calibration_path()), "front-face"); loc._kernels = fastpath.kernels if fast else None
w = BlobWriter((384, 640), fast=fast)
for r in range(reps):
    for i in range(8):
        L, R = z["L"][i], z["R"][i]
        if what == "coarse":
            pr = _Pair(L, R); [loc._coarse_box(pr, b) for b in np.asarray(z[f"d{i}"], np.float64)[:, :4].tolist()]
        elif what == "located":
            loc.locate(L, R, z[f"d{i}"], refine=False)
        elif what == "nms":
            non_max_suppression(z["raw"][i], 0.25, 0.45, max_det=300, fast=fast)
        elif what == "lb":
            w(L)
