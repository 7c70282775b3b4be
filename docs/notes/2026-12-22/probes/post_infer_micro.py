"""Probe (2026-12-22, third session, issue 9): each post-inference piece of the loop's frame, timed in-process
right after a real `session.run` on the same frame (so its caches are as cold as in the loop), N times per frame.

    .venv/bin/python docs/notes/2026-12-22/probes/post_infer_micro.py [REPS]

Prints the p50 (us) of: the letterbox (BlobWriter), NMS (kernel + boxes back to source px), the coarse locate,
plan_frame on the coarse faces. The parts are the bench's (bench.pipeline.build_stages, ideal sim rig).
"""

import os
import sys
import time
from pathlib import Path

import numpy as np

import bench.pipeline as pipeline
from bench.frames import render_frames
from edge_runtime.detector import non_max_suppression
from edge_runtime.loop import plan_frame
from edge_runtime.capture import StereoFrame, split_side_by_side

MODEL = Path("models/weights/coldpick-all-n-384x640.onnx")


def main() -> None:
    os.sched_setaffinity(0, {0, 1})
    reps = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    stages = pipeline.build_stages(MODEL, threads=2)
    p, cfg = stages.perception, stages.config
    det, m = p.detector, cfg.model
    frames = [StereoFrame(*split_side_by_side(f.side_by_side), 0.0, i) for i, f in enumerate(render_frames())]
    acc: dict[str, list[float]] = {}

    def timed(name, fn):
        det.infer(det._writer.blob)  # what the loop ran just before
        t = time.perf_counter_ns()
        out = fn()
        acc.setdefault(name, []).append((time.perf_counter_ns() - t) / 1e3)
        return out

    tool = stages.picker.tool_world_m()
    for _ in range(reps):
        for frame in frames:
            pair = p.rectify(frame)
            image = frame.left if pair.left_small is None else pair.left_small
            src = None if pair.left_small is None else frame.left.shape[:2]
            lb = timed("letterbox", lambda: det._writer(image, src))
            raw = det.infer(det._writer.blob)
            timed("nms", lambda: lb.boxes_to_source(non_max_suppression(raw, m.conf_threshold, m.iou_threshold,
                                                                        max_det=m.max_det, stats=det.nms_stats)[0]))
            seen = p.on_rectified(pair, {})
            timed("locate", lambda: p.locator.locate(pair.left, pair.right, seen.dets, refine=False, half=pair.half))
            timed("plan", lambda: plan_frame(seen, tool, cfg))
    stages.close()
    for k, v in acc.items():
        print(f"  {k:10s} p50 {np.median(v):7.1f} us  p10 {np.percentile(v, 10):7.1f}  p90 {np.percentile(v, 90):7.1f}  n {len(v)}")


if __name__ == "__main__":
    main()
