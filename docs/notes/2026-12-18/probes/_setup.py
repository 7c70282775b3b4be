"""What every probe starts from: the loop's own perception on the embedded default config, the shipped model,
the bench's 8 sim frames rectified, and the model's detections on each (run from the repository root)."""
import os
from pathlib import Path

import numpy as np

os.sched_setaffinity(0, {0, 1})

from bench.frames import render_frames  # noqa: E402
from bench.pipeline import bench_config  # noqa: E402
from edge_runtime.run_cli import build_perception  # noqa: E402

MODEL = Path("models/weights/coldpick-all-n-384x640.onnx")


def loop_parts():
    """(config, perception, rectified pairs, detections per pair)."""
    cfg = bench_config(MODEL, 2)
    p = build_perception(cfg)
    pairs = []
    for f in render_frames(4, 2):
        half = f.side_by_side.shape[1] // 2
        pairs.append(p.rectifier.rectify(f.side_by_side[:, :half].copy(), f.side_by_side[:, half:].copy()))
    m = cfg.model
    dets = [p.detector.detect(left, m.conf_threshold, m.iou_threshold, m.max_det)[0] for left, _ in pairs]
    return cfg, p, pairs, dets


def median(values) -> float:
    return round(float(np.median(values)), 3)
