import sys, time, os
sys.path.insert(0, ".")
os.sched_setaffinity(0, {0, 1})
import numpy as np
from bench.pipeline import start_emulator_process
from firmware_protocol.link import open_link
from firmware_protocol.emulator import EmulatorOptions
proc, tty = start_emulator_process()
link = open_link(tty)
for _ in range(20): link.get_status()
T, W = [], []
for _ in range(300):
    t = time.monotonic(); link.get_status(); T.append(time.monotonic() - t); W.append(link.last_write_s - t)
print("GET_STATUS rtt p50 ms", round(np.median(T) * 1e3, 3), "to write", round(np.median(W) * 1e3, 3))
link.close(); proc.terminate(); proc.wait()
