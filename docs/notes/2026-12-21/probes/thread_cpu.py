"""Per-thread CPU (from /proc, 10 ms ticks) of the host and the emulator process per GET_STATUS, back to back and
after 15 ms of busy work, 400 commands each."""
import sys, time, os
sys.path.insert(0, ".")
os.sched_setaffinity(0, {0, 1})
import numpy as np
from bench.pipeline import start_emulator_process
from firmware_protocol.link import open_link
proc, tty = start_emulator_process()
link = open_link(tty)
for _ in range(20): link.get_status()
tick = os.sysconf("SC_CLK_TCK")
def tasks(pid):
    out = {}
    for t in os.listdir(f"/proc/{pid}/task"):
        s = open(f"/proc/{pid}/task/{t}/stat").read()
        name = s[s.index("(") + 1:s.rindex(")")]
        f = s.rsplit(")", 1)[1].split()
        out[(t, name)] = (int(f[11]) + int(f[12])) / tick
    return out
N = 400
for gap in (0.0, 0.015):
    a, e = tasks(os.getpid()), tasks(proc.pid)
    T = []
    for _ in range(N):
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < gap: pass
        t = time.perf_counter(); link.get_status(); T.append(time.perf_counter() - t)
    b, f = tasks(os.getpid()), tasks(proc.pid)
    print("gap", gap, "rtt p50 %.3f" % (np.median(T) * 1e3))
    print("  host  ", {k[1] + k[0][-2:]: round((b[k] - a[k]) / N * 1e3, 3) for k in b if k in a})
    print("  emu   ", {k[1] + k[0][-2:]: round((f[k] - e[k]) / N * 1e3, 3) for k in f if k in e})
link.close(); proc.terminate(); proc.wait()
