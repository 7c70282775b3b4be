"""Probe (2026-12-22, third session, issue 9): where the link stage's wait for the ACK goes.

The bench's parts (bench.pipeline.build_stages: the emulator in its own process on a real pty); per try, one
inference (so both processes sleep as long as in the loop), then a MOVE_TO as the bench's link stage sends it.
Times, from the call: pyserial's write called and returned, the command written (HostLink.last_write_s), the reply's bytes read by the reader
thread (its port.read returning), the reply dispatched, and the call returning to the caller.

    .venv/bin/python docs/notes/2026-12-22/probes/ack_wait.py [TRIES]
"""

import os
import sys
import time
from pathlib import Path

import numpy as np

import bench.pipeline as pipeline
import firmware_protocol.link as link

MODEL = Path("models/weights/coldpick-all-n-384x640.onnx")


def main() -> None:
    os.sched_setaffinity(0, {0, 1})
    tries = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    marks: dict[str, float] = {}
    dispatch = link.HostLink._dispatch

    def timed_dispatch(self, msg):
        if msg.spec.kind == "reply":
            marks.setdefault("dispatch", time.monotonic())
        return dispatch(self, msg)

    link.HostLink._dispatch = timed_dispatch
    stages = pipeline.build_stages(MODEL, threads=2)
    port, det = stages.link.port, stages.perception.detector
    read = port.read

    def timed_read(n=1):
        data = read(n)
        marks.setdefault("read", time.monotonic())
        return data

    port.read = timed_read
    write = port.write

    def timed_write(data):
        marks["port.write in"] = time.monotonic()
        n = write(data)
        marks["port.write out"] = time.monotonic()
        return n

    port.write = timed_write
    out: dict[str, list[float]] = {}
    for i in range(tries):
        det.infer(det._writer.blob)
        marks.clear()
        t0 = time.monotonic()
        seq = stages.link.move_to(1_000_000 + (i % 50) * 2000, 400_000, 1_000_000, 500_000)
        t1 = time.monotonic()
        for name, t in (("port.write in", marks.get("port.write in")), ("port.write out", marks.get("port.write out")),
                        ("write", stages.link.last_write_s), ("read", marks.get("read")),
                        ("dispatch", marks.get("dispatch")), ("return", t1)):
            if t is not None:
                out.setdefault(name, []).append((t - t0) * 1e6)
        stages.link.wait_motion_done(timeout_s=5, seq=seq, check=False)
    stages.close()
    for name, v in out.items():
        print(f"  {name:9s} p50 {np.median(v):7.1f} us  p90 {np.percentile(v, 90):7.1f}  n {len(v)}")


if __name__ == "__main__":
    main()
