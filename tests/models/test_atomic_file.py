"""atomic_output: all or nothing, and the mode a plainly written file would get."""

import os
import stat

import pytest

from models.atomic_file import atomic_output


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_new_file_gets_0666_minus_umask_not_mkstemps_0600(tmp_path):
    old = os.umask(0o022)
    try:
        with atomic_output(tmp_path / "m.onnx") as tmp:
            tmp.write_bytes(b"model")
    finally:
        os.umask(old)
    assert (tmp_path / "m.onnx").read_bytes() == b"model" and _mode(tmp_path / "m.onnx") == 0o644


def test_replaced_file_keeps_its_mode_and_a_failure_keeps_the_old_file(tmp_path):
    path = tmp_path / "m.onnx"
    path.write_bytes(b"old")
    path.chmod(0o640)
    with pytest.raises(RuntimeError):
        with atomic_output(path) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("checker failed")
    assert path.read_bytes() == b"old" and list(tmp_path.iterdir()) == [path]
    with atomic_output(path) as tmp:
        tmp.write_bytes(b"new")
    assert path.read_bytes() == b"new" and _mode(path) == 0o640
