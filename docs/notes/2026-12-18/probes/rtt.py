"""Probe (2026-12-18, issue 9): GET_STATUS round trips to the emulator process over a pty (the link's floor).

Run from the repository root: .venv/bin/python docs/notes/2026-12-18/probes/rtt.py
"""
import time, os, statistics as st
os.sched_setaffinity(0,{0,1})
from bench.pipeline import start_emulator_process
from firmware_protocol.link import open_link
proc,tty=start_emulator_process()
link=open_link(tty)
link.home()
for k in range(3):
    t=[]
    for i in range(300):
        a=time.perf_counter(); link.get_status(); t.append((time.perf_counter()-a)*1e3)
    print("get_status", round(st.median(t),3))
import cProfile,pstats
link.close(); proc.terminate()
