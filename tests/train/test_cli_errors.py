"""Bad datasets and bad requests reach the user of `coldpick train` / `coldpick eval` as one line, exit 2."""

import re
import subprocess
import sys

import cv2
import numpy as np
import pytest


def _coldpick(*argv, cwd):
    return subprocess.run([sys.executable, "-m", "edge_runtime.cli", *argv], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def _dataset(root, label="0 0.5 0.5 0.2 0.3"):
    for split in ("train", "val"):
        (root / "images" / split).mkdir(parents=True)
        (root / "labels" / split).mkdir(parents=True)
        cv2.imwrite(str(root / "images" / split / "a.png"), np.full((90, 160, 3), 80, np.uint8))
        (root / "labels" / split / "a.txt").write_text(label + "\n")
    yaml = root / "data.yaml"
    yaml.write_text("path: .\ntrain: images/train\nval: images/val\nnc: 1\nnames: [carton]\n")
    return yaml


def _empty(root):
    for split in ("train", "val"):
        (root / "images" / split).mkdir(parents=True)
    yaml = root / "data.yaml"
    yaml.write_text("path: .\ntrain: images/train\nval: images/val\nnc: 1\nnames: [carton]\n")
    return yaml


def _missing_folder(root):
    yaml = _dataset(root)
    yaml.write_text("path: .\ntrain: frames/train\nval: images/val\nnc: 1\nnames: [carton]\n")
    return yaml


CASES = {
    "missing folder": (_missing_folder, r"`train` points at .*frames/train, which does not exist"),
    "label out of range": (lambda root: _dataset(root, "3 0.5 0.5 0.2 0.3"),
                           r"a\.txt:1: class 3 out of range \(dataset has nc=1"),
    "box out of range": (lambda root: _dataset(root, "0 0.5 1.7 0.2 0.3"), r"a\.txt:1: box .* out of range"),
    "empty dataset": (_empty, r"`train` holds no images"),
}


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("command", ["train", "eval"])
def test_bad_dataset_is_one_clear_line(tmp_path, case, command):
    make, pattern = CASES[case]
    yaml = make(tmp_path / "ds")
    if command == "train":
        argv = ["train", "--data", str(yaml), "--epochs", "1", "--imgsz", "64", "--out", str(tmp_path / "run")]
    else:
        (tmp_path / "m.pt").write_bytes(b"")  # never opened: the data is read and refused first
        argv = ["eval", "--model", str(tmp_path / "m.pt"), "--data", str(yaml), "--out", str(tmp_path / "ev")]
    proc = _coldpick(*argv, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith(f"coldpick {command}: error: ")]
    assert len(errors) == 1 and proc.stderr.rstrip().endswith(errors[0]), proc.stderr  # the last line says it
    assert re.search(pattern, errors[0]), errors[0]


@pytest.mark.parametrize("argv,pattern", [
    (["train", "--data", "sim", "--device", "cuda:7", "--epochs", "1"], r"--device cuda:7: "),
    (["train", "--data", "sim", "--device", "tpu"], r"--device 'tpu': expected auto, cpu, cuda or cuda:N"),
    (["train", "--resume", "nope/last.pt"], r"nope/last\.pt: no such weights file"),
    (["train", "--data", "sim", "--imgsz", "100"], r"--imgsz 100: must be a multiple of 32"),
    (["eval", "--model", "nope.onnx", "--data", "sim", "--conf", "1.5"], r"--conf 1\.5: expected 0 < conf < 1"),
])
def test_bad_requests_are_named(tmp_path, argv, pattern):
    proc = _coldpick(*argv, "--cache-dir", str(tmp_path / "cache"), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert re.search(pattern, proc.stderr), proc.stderr
