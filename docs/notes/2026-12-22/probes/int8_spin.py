"""Probe (2026-12-22, third session, issue 9): bare inference of the shipped FP32 and INT8 models, with ONNX
Runtime's session.force_spinning_stop at 1 (what the Detector sets) and 0; 3 rounds of 40 runs, p50 of each.

    .venv/bin/python docs/notes/2026-12-22/probes/int8_spin.py
"""
import os, sys, time, numpy as np, onnxruntime as ort
os.sched_setaffinity(0, {0, 1})
from edge_runtime.detector import Detector
res = {}
for rep in range(3):
    for name in ("coldpick-all-n-384x640.onnx", "coldpick-all-n-384x640-int8.onnx"):
        for stop in ("1", "0"):
            so = ort.SessionOptions(); so.intra_op_num_threads = 2; so.inter_op_num_threads = 1
            so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            so.add_session_config_entry("session.force_spinning_stop", stop)
            s = ort.InferenceSession("models/weights/" + name, so, providers=["CPUExecutionProvider"])
            x = np.random.default_rng(0).random((1, 3, 384, 640), np.float32)
            inp = s.get_inputs()[0].name
            for _ in range(5): s.run(None, {inp: x})
            ts = []
            for _ in range(40):
                t = time.perf_counter(); s.run(None, {inp: x}); ts.append(time.perf_counter() - t)
            res.setdefault((name, stop), []).append(np.median(ts) * 1e3)
for k, v in res.items(): print(k, ["%.2f" % x for x in v])
