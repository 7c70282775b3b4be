"""Probe (fourth session): the plan stage after an inference, in parts: tool_world_m, box_relations, the masks, choose_target, and plan_frame whole (cold).

    .venv/bin/python docs/notes/2026-12-22/probes/s4_plan_parts.py
"""
import os, sys, time
sys.path.insert(0, ".")
import numpy as np
from pathlib import Path
import bench.pipeline as pipeline
from bench.frames import render_frames, replay_capture
from edge_runtime.loop import plan_frame, Seen
from edge_runtime.plan import box_relations, choose_target
os.sched_setaffinity(0, {0, 1})
stages = pipeline.build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), threads=2)
p = stages.perception; det = p.detector; picker = stages.picker
cap = replay_capture(render_frames(4, 2))
pipeline.run_frames(stages, cap, 10)
m = p.model_cfg
res = {}
def mark(k, t0):
    res.setdefault(k, []).append((time.perf_counter() - t0) * 1e6)
for i in range(200):
    frame = cap.next_frame(timeout_s=1)
    pair = p.rectify(frame)
    seen = p.on_rectified(pair, {})
    det.infer(det.input_blob)  # cold again
    t0 = time.perf_counter(); tool = picker.tool_world_m(); mark("tool_world_m", t0)
    t0 = time.perf_counter(); covered, blocked = box_relations(seen.dets, stages.config.planner.max_covered_frac); mark("box_relations", t0)
    t0 = time.perf_counter(); own = covered <= stages.config.planner.max_covered_frac; okown = seen.ok & own; mark("own+ok&own", t0)
    t0 = time.perf_counter(); ch = choose_target(seen.xyz_world_m, seen.confidence, okown, tool, stages.config.planner, stages.config.workspace, [], blocked=blocked, refined=seen.refined); mark("choose_target", t0)
    t0 = time.perf_counter(); c = int((seen.ok & ~own).sum()); mark("covered count", t0)
    det.infer(det.input_blob)
    t0 = time.perf_counter(); plan_frame(seen, tool, stages.config); mark("plan_frame (cold)", t0)
for k, v in res.items():
    print(f"{k:18s} p50 {np.median(v):6.1f} us")
cap.close(); stages.close()
