"""Probe (2026-12-22, third session, issue 9): beyond_infer.py with ONNX Runtime session config entries set.

SPIN takes comma-separated key=value entries added to every SessionOptions the Detector builds, e.g.

    SPIN=session.force_spinning_stop=0 .venv/bin/python docs/notes/2026-12-22/probes/spin_between_runs.py
    SPIN=session.force_spinning_stop=1 .venv/bin/python docs/notes/2026-12-22/probes/spin_between_runs.py
    SPIN=session.intra_op.allow_spinning=0 .venv/bin/python docs/notes/2026-12-22/probes/spin_between_runs.py

(the Detector sets force_spinning_stop=1 itself; an entry given here wins over the Detector's own).
"""

import os
import runpy
import sys

import onnxruntime as ort

import edge_runtime.detector as detector

ENTRIES = [e.split("=", 1) for e in os.environ.get("SPIN", "").split(",") if e]
_SessionOptions = ort.SessionOptions


class _Options(_SessionOptions):
    def add_session_config_entry(self, key, value):
        super().add_session_config_entry(key, dict(ENTRIES).get(key, value))


def _options():
    so = _Options()
    for key, value in ENTRIES:
        so.add_session_config_entry(key, value)
    return so


class _Ort:
    def __getattr__(self, name):
        return _options if name == "SessionOptions" else getattr(ort, name)


detector.ort = _Ort()
sys.argv = [sys.argv[0], sys.argv[1] if len(sys.argv) > 1 else "300"]
runpy.run_path(os.path.join(os.path.dirname(__file__), "beyond_infer.py"), run_name="__main__")
