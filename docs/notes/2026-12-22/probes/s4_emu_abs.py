"""The emulator process of s4_host_abs.py: `coldpick emulator` recording (select woke, reply written) per command.
"""
import os, sys, time
sys.path.insert(0, ".")
import numpy as np
import firmware_protocol.emulator as em
rec = []; state = {}
orig_read = em.Emulator._read
def _read(self):
    state["t"] = time.monotonic(); return orig_read(self)
em.Emulator._read = _read
orig_write = os.write
def _write(fd, data):
    if fd == state.get("master") and "t" in state:
        rec.append((state.pop("t"), time.monotonic()))
        if len(rec) % 50 == 0:
            np.save("/tmp/coldpick_emu_abs.npy", np.array(rec))
    return orig_write(fd, data)
em.os.write = _write
orig_start = em.Emulator.start
def start(self):
    r = orig_start(self); state["master"] = self._master; return r
em.Emulator.start = start
from edge_runtime.cli import main
sys.exit(main(sys.argv[1:]))
