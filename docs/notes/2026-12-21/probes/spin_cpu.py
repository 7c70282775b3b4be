"""Process CPU during 3 ms of single-thread busy work right after an inference: ORT's idle worker spinning on the
other core (argument 0) or stopped by session.force_spinning_stop (1). Run each a few times, alternated."""
import os, sys, time
os.sched_setaffinity(0, {0, 1})
import numpy as np, onnxruntime as ort
stop = sys.argv[1]
so = ort.SessionOptions(); so.intra_op_num_threads = 2; so.inter_op_num_threads = 1
so.add_session_config_entry("session.intra_op.allow_spinning", "1")
if stop == "1": so.add_session_config_entry("session.force_spinning_stop", "1")
s = ort.InferenceSession("models/weights/coldpick-all-n-384x640.onnx", so, providers=["CPUExecutionProvider"])
x = np.random.rand(1, 3, 384, 640).astype(np.float32)
name = s.get_inputs()[0].name
for _ in range(10): s.run(None, {name: x})
T=[]; C=[]; W=[]
for _ in range(40):
    t = time.perf_counter(); s.run(None, {name: x}); T.append(time.perf_counter() - t)
    c0 = time.process_time(); w0=time.perf_counter()
    # 3 ms of single-thread busy work, like post-processing
    while time.perf_counter() - w0 < 0.003: pass
    C.append(time.process_time() - c0); W.append(time.perf_counter()-w0)
print("stop", stop, "infer p50 %.2f ms" % (np.median(T)*1e3), "cpu during 3ms busy %.2f ms" % (np.median(C)*1e3))
