"""Probe (2026-12-18, issue 9): bare inference of the shipped model against the same graph taking uint8 (Cast + Mul 1/255 in the graph); both sessions without spinning, interleaved.

Run from the repository root: .venv/bin/python docs/notes/2026-12-18/probes/u8exp.py
"""
import time, numpy as np, cv2, os, statistics as st, onnx
from onnx import helper, TensorProto, numpy_helper
os.sched_setaffinity(0, {0,1})
import onnxruntime as ort
src="models/weights/coldpick-all-n-384x640.onnx"
import tempfile; U8 = tempfile.gettempdir() + "/coldpick-probe-u8.onnx"
m=onnx.load(src); g=m.graph
inp=g.input[0]; name=inp.name
print(name, [d.dim_value for d in inp.type.tensor_type.shape.dim], g.node[0].op_type, g.node[0].input)
# rename: new uint8 input 'images_u8' -> Cast -> Mul -> original name
inp.name="images_raw"; inp.type.tensor_type.elem_type=TensorProto.UINT8
g.initializer.append(numpy_helper.from_array(np.array(1/255,np.float32),"inv255"))
g.node.insert(0, helper.make_node("Mul",["images_f","inv255"],[name]))
g.node.insert(0, helper.make_node("Cast",["images_raw"],["images_f"],to=TensorProto.FLOAT))
onnx.save(m,U8)
def sess(p):
    so=ort.SessionOptions(); so.intra_op_num_threads=2; so.inter_op_num_threads=1
    so.graph_optimization_level=ort.GraphOptimizationLevel.ORT_ENABLE_ALL; so.add_session_config_entry("session.intra_op.allow_spinning","0")
    return ort.InferenceSession(p,so,providers=["CPUExecutionProvider"])
A=sess(src); B=sess(U8)
rng=np.random.default_rng(0)
from bench.frames import render_frames
from edge_runtime.letterbox import letterbox
fr=render_frames(1,1)[0]
pad,_=letterbox(fr.left,(384,640))
xu=np.ascontiguousarray(pad[:,:,::-1].transpose(2,0,1))[None]; xf=(xu.astype(np.float32)*np.float32(1/255))
ra=A.run(None,{name:xf})[0]; rb=B.run(None,{"images_raw":xu})[0]; print("maxdiff", np.abs(ra-rb).max())
rec={"A":[],"B":[]}
for i in range(600):
    t=time.perf_counter(); A.run(None,{name:xf}); rec["A"].append((time.perf_counter()-t)*1e3)
    t=time.perf_counter(); B.run(None,{"images_raw":xu}); rec["B"].append((time.perf_counter()-t)*1e3)
print({k:round(st.median(v),3) for k,v in rec.items()})
