"""Probe (2026-12-22, third session, issue 9): the emulator process's own turnaround, from its select() waking
on the host's bytes to the os.write of its reply; run as the emulator by emu_turnaround_ack.py (which is
ack_wait.py with this emulator), it prints the p50 to stderr every 100 replies.
"""
# emulator process with its turnaround timed: from select() returning with host bytes to the reply's os.write
import os, sys, time, signal, atexit, select as _select
import numpy as np
import firmware_protocol.emulator as em
marks = []
state = {}
orig_read = em.Emulator._read
def _read(self):
    state["t_wake"] = time.monotonic()
    return orig_read(self)
em.Emulator._read = _read
orig_write = os.write
def _write(fd, data):
    if fd == state.get("master") and "t_wake" in state:
        marks.append((time.monotonic() - state.pop("t_wake")) * 1e6)
        if len(marks) % 100 == 0:
            sys.stderr.write(f"EMU turnaround p50 {np.median(marks):.1f} us p90 {np.percentile(marks, 90):.1f} n {len(marks)}\n")
    return orig_write(fd, data)
em.os.write = _write
orig_start = em.Emulator.start
def start(self):
    r = orig_start(self); state["master"] = self._master; return r
em.Emulator.start = start
def report(*_):
    if marks:
        sys.stderr.write(f"EMU turnaround p50 {np.median(marks):.1f} us p90 {np.percentile(marks, 90):.1f} n {len(marks)}\n")
    os._exit(0)
signal.signal(signal.SIGTERM, report)
from edge_runtime.cli import main
sys.exit(main(sys.argv[1:]))
