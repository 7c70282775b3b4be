"""The loop on the distorted sim rig (its exact calibration: real remaps), the lazy rectification against
rectifying both eyes whole, swapped per round of 16 frames in one process; per-frame medians.

    .venv/bin/python docs/notes/2026-12-22/probes/lazy_ab.py [ROUNDS]
"""
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, ".")
import numpy as np  # noqa: E402

from bench.run import pin_cores  # noqa: E402

pin_cores(2)
from bench.frames import SimFrame, replay_capture  # noqa: E402
from bench.pipeline import STAGES, build_stages, run_frames  # noqa: E402
from calib.sim_rig import sim_calibration, sim_rig  # noqa: E402
from edge_runtime.rectify import RectifiedPair  # noqa: E402
from sim.live import LiveStack  # noqa: E402

rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 8
rig = sim_rig("distorted")
cal_path = Path(tempfile.mkdtemp()) / "distorted.json"
sim_calibration(rig).save(cal_path)
frames = []
for seed in range(1000, 1004):
    stack = LiveStack(seed=seed, rig=rig)
    for _ in range(2):
        left, right, truth = stack.frame()
        frames.append(SimFrame(np.concatenate((left, right), axis=1), truth))
stages = build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), 2, cal_path)
p = stages.perception
lazy = p.rectify


def whole(frame):
    return RectifiedPair(*p.rectifier.rectify(frame.left, frame.right))


capture = replay_capture(frames)
run_frames(stages, capture, 10)
runs = {"lazy": [], "whole": []}
for r in range(rounds):
    for name, fn in (("lazy", lazy), ("whole", whole)):
        p.rectify = fn
        runs[name].append(run_frames(stages, capture, 16))
capture.close()
stages.close()
for name, rs in runs.items():
    e2e = np.concatenate([x.e2e_ms for x in rs])
    st = {s: round(float(np.median(np.concatenate([x.stage_ms[s] for x in rs]))), 2) for s in STAGES}
    beyond = e2e - np.concatenate([x.stage_ms["infer"] for x in rs])
    print(f"{name:5s} e2e p50 {np.median(e2e):.2f} ms, beyond inference {np.median(beyond):.2f} ms, "
          f"located/frame {sum(x.located for x in rs) / sum(x.frames for x in rs):.2f}; stages {st}")
