"""The link's GET_STATUS after 15 ms of busy work, split: to the write, the write to the reader thread's dispatch of
the reply, the dispatch to the caller's return; beside bench.floor.wake_round_trip (a bare pty ping), twice."""
import sys, time, os
sys.path.insert(0, ".")
os.sched_setaffinity(0, {0, 1})
import numpy as np
from bench.pipeline import start_emulator_process
from firmware_protocol.link import open_link
from bench.floor import wake_round_trip
proc, tty = start_emulator_process()
link = open_link(tty)
for _ in range(20): link.get_status()
for rep in range(2):
    A, B, C, D = [], [], [], []
    for _ in range(100):
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < 0.015: pass
        t = time.monotonic(); link.get_status(); te = time.monotonic()
        A.append(link.last_write_s - t); B.append(link._last_rx - link.last_write_s); C.append(te - link._last_rx); D.append(te - t)
    print("link: to write %.3f  write->reader dispatch %.3f  dispatch->main back %.3f  total %.3f ms" % tuple(np.median(x) * 1e3 for x in (A, B, C, D)))
    print("raw", wake_round_trip(0.015, 100))
link.close(); proc.terminate(); proc.wait()
