"""Probe (fourth session): INT8 variants of the shipped model: as shipped, with Sigmoid and Mul left in FP32, and only the convs quantized; paired timing against FP32.
"""
import os, sys, time, shutil
sys.path.insert(0, ".")
import numpy as np, onnx, onnxruntime as ort
from onnxruntime import quantization as ortq
from export.calibration import calibration_images
from export.int8 import detect_head_nodes, _BlobReader
from edge_runtime.letterbox import letterbox, to_blob
from edge_runtime.detector import ModelMeta
os.sched_setaffinity(0, {0, 1})
fp32 = "models/weights/coldpick-all-n-384x640.onnx"
meta = ModelMeta.from_onnx(fp32)
imgs = calibration_images("synthetic:32", limit=32)
blobs = [to_blob(letterbox(im, meta.imgsz_hw, color=meta.letterbox_color)[0]) for im in imgs]
proto = onnx.load(fp32)
excl = detect_head_nodes(proto)
variants = {}
def q(out, **kw):
    ortq.quantize_static(fp32, out, _BlobReader(proto.graph.input[0].name, blobs), quant_format=ortq.QuantFormat.QDQ,
        per_channel=True, activation_type=ortq.QuantType.QUInt8, weight_type=ortq.QuantType.QInt8,
        nodes_to_exclude=excl, calibrate_method=ortq.CalibrationMethod.MinMax,
        extra_options={"WeightSymmetric": True, "ActivationSymmetric": False}, **kw)
    return out
ops = sorted({n.op_type for n in proto.graph.node})
print("ops", ops)
variants["int8 shipped"] = "models/weights/coldpick-all-n-384x640-int8.onnx"
variants["int8 no sigmoid/mul"] = q("/tmp/coldpick_q_nosm.onnx", op_types_to_quantize=[o for o in ops if o not in ("Sigmoid", "Mul")])
variants["int8 conv only"] = q("/tmp/coldpick_q_conv.onnx", op_types_to_quantize=["Conv"])
variants["fp32"] = fp32
sess = {}
for k, path in variants.items():
    so = ort.SessionOptions(); so.intra_op_num_threads = 2; so.inter_op_num_threads = 1
    so.add_session_config_entry("session.force_spinning_stop", "1")
    sess[k] = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
x = blobs[0]
ref = sess["fp32"].run(None, {"images": x} if False else {sess["fp32"].get_inputs()[0].name: x})[0]
for k in list(sess):
    try:
        sess[k].run(None, {sess[k].get_inputs()[0].name: x})
    except Exception as e:
        print("FAILS", k, str(e)[:100]); del sess[k]
res = {k: [] for k in sess}
for r in range(30):
    for k, s in sess.items():
        inp = s.get_inputs()[0].name
        for _ in range(2):
            t0 = time.perf_counter(); s.run(None, {inp: x}); dt = time.perf_counter() - t0
        res[k].append(dt * 1e3)
for k, v in res.items():
    out = sess[k].run(None, {sess[k].get_inputs()[0].name: x})[0]
    print(f"{k:22s} p50 {np.median(v):6.2f} ms   max|obj diff| top {np.abs(out[0,:,4]-ref[0,:,4]).max():.3f}")
