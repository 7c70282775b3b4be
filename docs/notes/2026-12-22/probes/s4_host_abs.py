"""Probe (fourth session, issue 9): one MOVE_TO after an inference, its timeline on the shared monotonic clock: the call, the host's write, the emulator waking, its reply written, the host reading it, dispatching it, the call returning. The emulator is s4_emu_abs.py. Run: .venv/bin/python docs/notes/2026-12-22/probes/s4_host_abs.py [TRIES]
"""
import os, sys, time, subprocess
sys.path.insert(0, ".")
import numpy as np
from pathlib import Path
import bench.pipeline as pipeline
import firmware_protocol.link as link
def start_emulator_process(time_scale=pipeline.EMULATOR_TIME_SCALE):
    proc = subprocess.Popen([sys.executable, "docs/notes/2026-12-22/probes/s4_emu_abs.py", "emulator", "--time-scale", str(time_scale)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    return proc, proc.stdout.readline().strip()
pipeline.start_emulator_process = start_emulator_process
os.sched_setaffinity(0, {0, 1})
marks = {}
dispatch = link.HostLink._dispatch
def timed_dispatch(self, msg):
    if msg.spec.kind == "reply": marks.setdefault("dispatch", time.monotonic())
    return dispatch(self, msg)
link.HostLink._dispatch = timed_dispatch
feed = link.codec.MessageParser.feed
def timed_feed(self, data):
    marks.setdefault("read", time.monotonic()); return feed(self, data)
link.codec.MessageParser.feed = timed_feed
stages = pipeline.build_stages(Path("models/weights/coldpick-all-n-384x640.onnx"), threads=2)
det = stages.perception.detector
rows = []
try:
    os.remove("/tmp/coldpick_emu_abs.npy")
except FileNotFoundError: pass
N = int(sys.argv[1]) if len(sys.argv) > 1 else 200
time.sleep(0.3)
for i in range(N):
    det.infer(det._writer.blob)
    marks.clear()
    t0 = time.monotonic()
    seq = stages.link.move_to(1_000_000 + (i % 50) * 2000, 400_000, 1_000_000, 500_000)
    t1 = time.monotonic()
    rows.append((t0, stages.link.last_write_s, marks.get("read", np.nan), marks.get("dispatch", np.nan), t1))
    stages.link.wait_motion_done(timeout_s=5, seq=seq, check=False)
time.sleep(0.3)
stages.close()
emu = np.load("/tmp/coldpick_emu_abs.npy")
rows = np.array(rows)
# match each host write to the first emulator wake after it
out = {k: [] for k in ("call->write", "write->emu wake", "emu wake->emu write", "emu write->host read", "host read->dispatch", "dispatch->return")}
for t0, tw, tr, td, t1 in rows:
    j = np.searchsorted(emu[:, 0], tw)
    if j >= len(emu): continue
    ew, ewr = emu[j]
    if not (tw <= ew <= t1): continue
    for k, a, b in (("call->write", t0, tw), ("write->emu wake", tw, ew), ("emu wake->emu write", ew, ewr),
                    ("emu write->host read", ewr, tr), ("host read->dispatch", tr, td), ("dispatch->return", td, t1)):
        out[k].append((b - a) * 1e6)
for k, v in out.items():
    print(f"{k:22s} p50 {np.median(v):7.1f} us  n {len(v)}")
