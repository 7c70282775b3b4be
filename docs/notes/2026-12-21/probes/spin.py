import numpy as np, time, onnxruntime as ort, os, sys
os.sched_setaffinity(0, {0, 1})
so = ort.SessionOptions(); so.intra_op_num_threads = 2; so.inter_op_num_threads = 1
so.add_session_config_entry("session.intra_op.allow_spinning", sys.argv[1])
s = ort.InferenceSession("models/weights/coldpick-all-n-384x640.onnx", so, providers=["CPUExecutionProvider"])
x = np.random.rand(1, 3, 384, 640).astype(np.float32); n = s.get_inputs()[0].name
for _ in range(10): s.run(None, {n: x})
T = []
for _ in range(80):
    t = time.perf_counter(); s.run(None, {n: x}); T.append(time.perf_counter() - t)
    time.sleep(0.003)  # the loop's post-processing gap, roughly
print("spin", sys.argv[1], "p50", round(float(np.median(T)) * 1e3, 2), "p90", round(float(np.percentile(T, 90)) * 1e3, 2))
