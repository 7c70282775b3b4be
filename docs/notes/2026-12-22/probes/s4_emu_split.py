"""Probe (fourth session): the emulator process with its handling timed in parts (feed, advance, execute, schedule, flush, write), cumulative from its read of the host's bytes; run through s4_emu_split_ack.py.
"""
import os, sys, time, signal
sys.path.insert(0, ".")
import numpy as np
import firmware_protocol.emulator as em
import firmware_protocol.mcu as mcum
from firmware_protocol import codec
segs = {}
state = {}
def mark(name):
    if "t" in state:
        segs.setdefault(name, []).append((time.monotonic() - state["t"]) * 1e6)
orig_read = em.Emulator._read
def _read(self):
    state["t"] = time.monotonic()
    return orig_read(self)
em.Emulator._read = _read
def wrap_mark(cls, name, label):
    f = getattr(cls, name)
    def w(*a, **k):
        mark(label + ">")
        r = f(*a, **k)
        mark("<" + label)
        return r
    setattr(cls, name, w)
wrap_mark(mcum.Mcu, "handle_frame", "handle")
wrap_mark(mcum.Mcu, "_execute", "execute")
wrap_mark(mcum.Mcu, "_advance", "advance")
wrap_mark(em.Emulator, "_flush", "flush")
wrap_mark(em.Emulator, "_schedule", "schedule")
wrap_mark(codec.FrameParser, "feed", "feed")
orig_write = os.write
def _write(fd, data):
    if fd == state.get("master") and "t" in state:
        mark("write")
        state.pop("t")
        if len(segs["write"]) % 300 == 0:
            report0()
    return orig_write(fd, data)
em.os.write = _write
orig_start = em.Emulator.start
def start(self):
    r = orig_start(self); state["master"] = self._master; return r
em.Emulator.start = start
def report0():
    for k, v in segs.items():
        if len(v) > 50:
            sys.stderr.write(f"EMU {k:12s} p50 {np.median(v):7.1f} us n {len(v)}\n")
def report(*_):
    for k, v in segs.items():
        if len(v) > 50:
            sys.stderr.write(f"EMU {k:12s} p50 {np.median(v):7.1f} us n {len(v)}\n")
    os._exit(0)
signal.signal(signal.SIGTERM, report)
from edge_runtime.cli import main
sys.exit(main(sys.argv[1:]))
