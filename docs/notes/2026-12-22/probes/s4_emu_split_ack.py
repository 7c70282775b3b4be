"""Probe (fourth session): ack_wait.py with s4_emu_split.py as the emulator. Run: .venv/bin/python docs/notes/2026-12-22/probes/s4_emu_split_ack.py
"""
import sys, subprocess, runpy
sys.path.insert(0, ".")
import bench.pipeline as pipeline
def start_emulator_process(time_scale=pipeline.EMULATOR_TIME_SCALE):
    proc = subprocess.Popen([sys.executable, "docs/notes/2026-12-22/probes/s4_emu_split.py", "emulator", "--time-scale", str(time_scale)],
                            stdout=subprocess.PIPE, stderr=None, text=True)
    return proc, proc.stdout.readline().strip()
pipeline.start_emulator_process = start_emulator_process
sys.argv = ["x", "300"]
runpy.run_path("docs/notes/2026-12-22/probes/ack_wait.py", run_name="__main__")
