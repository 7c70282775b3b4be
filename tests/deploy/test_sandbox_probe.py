"""MemoryDenyWriteExecute=yes: the runtime's native code under systemd's seccomp filter and under PR_SET_MDWE."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.sandbox_probe import ARCHES

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(platform.machine() not in ARCHES, reason=f"no syscall table for {platform.machine()}")


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    """A small conv net (Conv-Relu-Conv-Sigmoid on 1x3x416x416): ONNX Runtime's MLAS conv kernels, 2 threads."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    w1 = numpy_helper.from_array(rng.standard_normal((16, 3, 3, 3)).astype(np.float32), "w1")
    w2 = numpy_helper.from_array(rng.standard_normal((8, 16, 3, 3)).astype(np.float32), "w2")
    graph = helper.make_graph(
        [
            helper.make_node("Conv", ["x", "w1"], ["a"], strides=[2, 2], pads=[1, 1, 1, 1]),
            helper.make_node("Relu", ["a"], ["b"]),
            helper.make_node("Conv", ["b", "w2"], ["c"], pads=[1, 1, 1, 1]),
            helper.make_node("Sigmoid", ["c"], ["y"]),
        ],
        "probe",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 416, 416])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
        [w1, w2],
    )
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    path = tmp_path_factory.mktemp("probe") / "probe.onnx"
    onnx.save(m, str(path))
    return path


def _probe(mode: str, model: Path) -> dict:
    proc = subprocess.run([sys.executable, "-m", "deploy.sandbox_probe", "--mode", mode, "--model", str(model)],
                          capture_output=True, text=True, cwd=ROOT)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == (0 if result["ok"] else 1)
    return result


@pytest.mark.parametrize("mode", ["seccomp", "mdwe"])
def test_runtime_runs_under_memory_deny_write_execute(mode, model):
    result = _probe(mode, model)
    if mode != "seccomp" and "could not install" in result.get("error", ""):
        pytest.skip(f"this kernel has no PR_SET_MDWE: {result['error']}")
    assert result["wx_refused"], "the restriction did not bite, so the run proves nothing"
    assert result["ok"], result
    assert result["output_shapes"] == [[1, 8, 208, 208]]


def test_the_seccomp_filter_refuses_exec_gain_and_keeps_plain_mappings():
    """systemd's rules, one by one: W+X mmap and mprotect(+X) fail with EPERM; R+X file mappings and RW still work."""
    code = """
import ctypes, errno, mmap, platform
from deploy.sandbox_probe import install_seccomp
libc = ctypes.CDLL(None, use_errno=True)
libc.mmap.restype = ctypes.c_void_p
libc.mmap.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_long]
libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
install_seccomp(libc, platform.machine())
anon = mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS
rw = libc.mmap(None, 4096, mmap.PROT_READ | mmap.PROT_WRITE, anon, -1, 0)
wx = libc.mmap(None, 4096, mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC, anon, -1, 0)
wx_errno = ctypes.get_errno()
mp = libc.mprotect(ctypes.c_void_p(rw), 4096, mmap.PROT_READ | mmap.PROT_EXEC)
mp_errno = ctypes.get_errno()
import json  # a module import maps .so/.pyc files as usual
print(rw not in (None, ctypes.c_void_p(-1).value), wx == ctypes.c_void_p(-1).value, wx_errno == errno.EPERM,
      mp == -1, mp_errno == errno.EPERM)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True"] * 5
