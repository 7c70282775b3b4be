"""session.force_spinning_stop A/B in one process: two Detectors on the same model, swapped in per round of frames."""
import os, sys, time
sys.path.insert(0, ".")
os.sched_setaffinity(0, {0, 1})
from pathlib import Path
import numpy as np
import onnxruntime as ort
from bench.frames import render_frames, replay_capture
from bench.pipeline import build_stages, run_frames, Run
from edge_runtime.detector import Detector
from bench import peers
MODEL = Path("models/weights/coldpick-all-n-384x640.onnx")
frames = render_frames(4, 2)
st = build_stages(MODEL, 2)
cap = replay_capture(frames)
spin = st.perception.detector
stop = Detector(MODEL, 2)
so = ort.SessionOptions(); so.intra_op_num_threads = 2; so.inter_op_num_threads = 1
so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
so.add_session_config_entry("session.force_spinning_stop", "1")
stop.session = ort.InferenceSession(str(MODEL), so, providers=["CPUExecutionProvider"])
stop.warmup(3)
dets = {"spin": spin, "stop": stop}
runs = {k: Run() for k in dets}
bare = {k: [] for k in dets}
blob = spin._writer.blob
def med(v): return round(float(np.median(v)), 3)
for r in range(int(os.environ.get("ROUNDS", 10))):
    for k, d in dets.items():
        st.perception.detector = d
        run_frames(st, cap, 2)  # settle
        runs[k].extend(run_frames(st, cap, 16))
        for _ in range(16):
            t = time.perf_counter(); d.infer(blob); bare[k].append((time.perf_counter() - t) * 1e3)
for k, r in runs.items():
    e2e, inf = np.array(r.e2e_ms), np.array(r.stage_ms["infer"])
    print(k, {s: med(v) for s, v in r.stage_ms.items() if s not in ("capture", "rectify")}, "e2e", med(e2e),
          "bare", med(bare[k]), "ratio %.3f" % (np.median(e2e) / np.median(bare[k])), "e2e-infer", med(e2e - inf))
st.close()
