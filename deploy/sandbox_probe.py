"""Check that the runtime works under MemoryDenyWriteExecute=yes, without needing systemd to run it.

systemd (252, the one in Debian 12) implements MemoryDenyWriteExecute= as a seccomp filter that fails
with EPERM: mmap() asking for PROT_WRITE|PROT_EXEC together, mprotect()/pkey_mprotect() adding
PROT_EXEC, and shmat() with SHM_EXEC. Newer systemd uses the kernel's own prctl(PR_SET_MDWE) when
the kernel has it (Linux >= 6.3). This probe installs the same restriction on itself (`seccomp`, the
default, is a byte-for-byte rebuild of systemd's filter; `mdwe` is the prctl; `both` stacks them),
proves that it bites (a W+X mapping must be refused), then runs the runtime's native code paths:
numpy, OpenCV (remap, blur, JPEG), pyserial and an ONNX Runtime session with 2 intra-op threads.

    python -m deploy.sandbox_probe --model models/weights/coldpick-all-n-384x640.onnx
    python -m deploy.sandbox_probe --mode mdwe --model model.onnx

It prints one JSON line and exits 0 when the runtime ran under the restriction, 1 when it did not.
Run it on the edge box itself before relying on the unit's MemoryDenyWriteExecute=yes.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import mmap
import os
import platform
import sys

PR_SET_NO_NEW_PRIVS = 38
PR_SET_SECCOMP = 22
SECCOMP_MODE_FILTER = 2
PR_SET_MDWE = 65
PR_GET_MDWE = 66
PR_MDWE_REFUSE_EXEC_GAIN = 1

SECCOMP_RET_ALLOW = 0x7FFF0000
SECCOMP_RET_ERRNO = 0x00050000
EPERM = 1
SHM_EXEC = 0o100000

# (AUDIT_ARCH, mmap, mprotect, pkey_mprotect, shmat) per machine, from the kernel's syscall tables.
ARCHES = {
    "x86_64": (0xC000003E, 9, 10, 329, 30),
    "aarch64": (0xC00000B7, 222, 226, 288, 196),
}

# classic BPF opcodes
LD_W_ABS = 0x20
JEQ_K = 0x15
AND_K = 0x54
RET_K = 0x06
OFF_NR, OFF_ARCH, OFF_ARG2 = 0, 4, 16 + 8 * 2  # struct seccomp_data: nr, arch, ip, args[6]


class SockFilter(ctypes.Structure):
    _fields_ = [("code", ctypes.c_ushort), ("jt", ctypes.c_ubyte), ("jf", ctypes.c_ubyte), ("k", ctypes.c_uint)]


class SockFprog(ctypes.Structure):
    _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.POINTER(SockFilter))]


def mdwe_filter(machine: str) -> list[tuple[int, int, int, int]]:
    """systemd's MemoryDenyWriteExecute seccomp program for `machine`, as (code, jt, jf, k) rows."""
    arch, nr_mmap, nr_mprotect, nr_pkey_mprotect, nr_shmat = ARCHES[machine]
    prot_wx = mmap.PROT_WRITE | mmap.PROT_EXEC
    # Row indices: 0-7 dispatch, 8-10 mmap, 11-13 mprotect, 14-16 shmat, 17 allow, 18 deny.
    rows = [
        (LD_W_ABS, 0, 0, OFF_ARCH),
        (JEQ_K, 0, 15, arch),  # another ABI: not ours to judge (SystemCallArchitectures=native is)
        (LD_W_ABS, 0, 0, OFF_NR),
        (JEQ_K, 4, 0, nr_mmap),
        (JEQ_K, 6, 0, nr_mprotect),
        (JEQ_K, 5, 0, nr_pkey_mprotect),
        (JEQ_K, 7, 0, nr_shmat),
        (RET_K, 0, 0, SECCOMP_RET_ALLOW),
        (LD_W_ABS, 0, 0, OFF_ARG2),
        (AND_K, 0, 0, prot_wx),
        (JEQ_K, 7, 6, prot_wx),
        (LD_W_ABS, 0, 0, OFF_ARG2),
        (AND_K, 0, 0, mmap.PROT_EXEC),
        (JEQ_K, 4, 3, mmap.PROT_EXEC),
        (LD_W_ABS, 0, 0, OFF_ARG2),
        (AND_K, 0, 0, SHM_EXEC),
        (JEQ_K, 1, 0, SHM_EXEC),
        (RET_K, 0, 0, SECCOMP_RET_ALLOW),
        (RET_K, 0, 0, SECCOMP_RET_ERRNO | EPERM),
    ]
    return rows


def _prctl(libc, option: int, *args: int) -> None:
    full = [ctypes.c_ulong(a) for a in args] + [ctypes.c_ulong(0)] * (4 - len(args))
    if libc.prctl(ctypes.c_int(option), *full) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"prctl({option}) failed: {os.strerror(err)}")


def install_seccomp(libc, machine: str) -> None:
    """Install systemd's MemoryDenyWriteExecute filter on this thread (and every thread it starts)."""
    rows = mdwe_filter(machine)
    prog_rows = (SockFilter * len(rows))(*[SockFilter(*r) for r in rows])
    prog = SockFprog(len(rows), prog_rows)
    _prctl(libc, PR_SET_NO_NEW_PRIVS, 1)  # what NoNewPrivileges=yes gives us, and seccomp needs
    if libc.prctl(PR_SET_SECCOMP, SECCOMP_MODE_FILTER, ctypes.byref(prog), 0, 0) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"seccomp filter refused: {os.strerror(err)}")


def install_mdwe(libc) -> None:
    """The kernel's own W^X switch, prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN)."""
    _prctl(libc, PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN)


def wx_mapping_refused() -> bool:
    """True when a writable+executable anonymous mapping is refused, i.e. the restriction bites."""
    try:
        m = mmap.mmap(-1, mmap.PAGESIZE, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    except PermissionError:
        return True
    m.close()
    return False


def run_workload(model_path: str) -> dict:
    """The runtime's native code: numpy, OpenCV, pyserial, ONNX Runtime with 2 threads. Returns facts."""
    import cv2
    import numpy as np
    import onnxruntime as ort
    import serial  # noqa: F401  (its import pulls in termios/fcntl)

    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    map_x, map_y = np.meshgrid(np.arange(1280, dtype=np.float32), np.arange(720, dtype=np.float32))
    rect = cv2.remap(img, map_x + 0.5, map_y, cv2.INTER_LINEAR)
    blur = cv2.GaussianBlur(rect, (5, 5), 0)
    ok, jpeg = cv2.imencode(".jpg", blur, [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok and len(jpeg) > 1000
    _ = (rng.standard_normal((256, 256)) @ rng.standard_normal((256, 256))).sum()

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    sess = ort.InferenceSession(model_path, opts, providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    shape = [d if isinstance(d, int) else 1 for d in inp.shape]
    outs = sess.run(None, {inp.name: rng.random(shape, dtype=np.float32)})
    return {"ort_version": ort.__version__, "cv2_version": cv2.__version__, "output_shapes": [list(o.shape) for o in outs]}


def probe(mode: str, model_path: str) -> dict:
    """Restrict this process as `mode` says, check that it bites, run the workload; a JSON-able result."""
    machine = platform.machine()
    libc = ctypes.CDLL(None, use_errno=True)
    result = {"mode": mode, "machine": machine, "kernel": platform.release(), "ok": False}
    try:
        if mode in ("seccomp", "both"):
            if machine not in ARCHES:
                raise OSError(f"no syscall table for {machine}")
            install_seccomp(libc, machine)
        if mode in ("mdwe", "both"):
            install_mdwe(libc)
    except OSError as exc:
        result["error"] = f"could not install the restriction: {exc}"
        return result
    result["wx_refused"] = wx_mapping_refused()
    if not result["wx_refused"]:
        result["error"] = "the restriction does not bite: a W+X mapping was allowed"
        return result
    try:
        result.update(run_workload(model_path))
    except Exception as exc:  # the verdict: report what broke under the restriction, as data
        result["error"] = f"{type(exc).__name__}: {exc}"
        return result
    result["ok"] = True
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.sandbox_probe", description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="an ONNX model to run (the shipped one on the box)")
    parser.add_argument("--mode", choices=["seccomp", "mdwe", "both"], default="seccomp")
    args = parser.parse_args(argv)
    result = probe(args.mode, args.model)
    print(json.dumps(result))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
