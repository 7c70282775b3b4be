"""`coldpick sim ...`: every command end to end, the progress bar on a real terminal, and one-line errors."""

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from edge_runtime.cli import main

ROOT = Path(__file__).resolve().parents[2]
COLDPICK = [sys.executable, "-c", "import sys; from edge_runtime.cli import main; sys.exit(main())"]


def _run(args, **kw):
    return subprocess.run(COLDPICK + args, cwd=ROOT, capture_output=True, text=True, **kw)


def test_dataset_command_shows_a_progress_bar_on_a_terminal(tmp_path):
    """stderr on a real pty: the bar redraws in place and ends at the total."""
    master, slave = os.openpty()
    out = tmp_path / "ds"
    proc = subprocess.Popen(COLDPICK + ["sim", "dataset", "--out", str(out), "--train", "3", "--val", "1",
                                        "--width", "160", "--seed", "2"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=slave, text=True)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:  # the child closed its end
            break
        if not data:
            break
        chunks.append(data)
    stdout, _ = proc.communicate(timeout=120)
    os.close(master)
    tty = b"".join(chunks).decode()
    assert proc.returncode == 0, tty
    assert "\r" in tty and "[" + "#" * 30 + "]  4/4" in tty and "done in" in tty
    assert "wrote 3 train + 1 val images" in stdout and "data.yaml" in stdout
    assert len(list((out / "images" / "train").iterdir())) == 3


def test_dataset_progress_goes_to_the_log_when_not_a_terminal(tmp_path):
    proc = _run(["sim", "dataset", "--out", str(tmp_path / "ds"), "--train", "2", "--val", "1", "--width", "160"])
    assert proc.returncode == 0, proc.stderr
    assert "sim dataset ds" in proc.stderr and "3/3" in proc.stderr and "\r" not in proc.stderr


def test_preview_writes_an_annotated_sheet(tmp_path):
    sheet_path = tmp_path / "sheet.png"
    assert main(["sim", "preview", "--out", str(sheet_path), "--tiles", "2", "--seed", "5"]) == 0
    sheet = cv2.imread(str(sheet_path))
    assert sheet.shape == (2 * 360, 3 * 640, 3)  # the stereo + depth row, then one row of tiles
    green = (sheet[..., 1] > 200) & (sheet[..., 0] < 90) & (sheet[..., 2] < 90)
    assert green.sum() > 500  # truth boxes are drawn


def test_render_writes_the_pair_depth_and_truth(tmp_path):
    assert main(["sim", "render", "--seed", "7", "--out", str(tmp_path), "--conditions", "ideal"]) == 0
    left, right = cv2.imread(str(tmp_path / "left.png")), cv2.imread(str(tmp_path / "right.png"))
    assert left.shape == right.shape == (720, 1280, 3)
    depth = np.load(tmp_path / "depth_left_m.npy")
    truth = json.loads((tmp_path / "truth.json").read_text())
    assert depth.shape == (720, 1280) and truth["seed"] == 7 and truth["cartons"]
    c = next(c for c in truth["cartons"] if not c["left"]["ignore"])
    u, v = (int(round(x)) for x in c["left"]["face_centre_px"])
    assert abs(depth[v, u] - c["face_centre_cam_m"][2]) < 0.05  # depth map and grasp point agree
    assert truth["rig"]["baseline_m"] == pytest.approx(0.12)


def test_bench_reports_per_core_figures(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["sim", "bench", "--frames", "3", "--scenes", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["image_size"] == [1280, 720] and figures["threads"] == 1
    assert figures["live_pairs_per_s"] > 0 and figures["fresh_scene_pairs_per_s"] > 0
    assert "pairs/s" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["sim"], "name a sim command"),
    (["sim", "dataset", "--out", "X", "--train", "0", "--val", "1"], "at least one train and one val image"),
    (["sim", "dataset", "--out", "X", "--train", "1", "--val", "1", "--width", "1000"], "multiple of 16"),
    (["sim", "dataset", "--out", "X", "--train", "1", "--val", "1", "--workers", "0"], "--workers must be at least 1"),
    (["sim", "render", "--out", "X", "--conditions", "foggy"], "unknown conditions preset 'foggy'"),
    (["sim", "preview", "--out", "X.png", "--tiles", "0"], "--tiles must be at least 1"),
    (["sim", "preview", "--out", "X"], "--out must name a .png"),
    (["sim", "render", "--out", "/proc/coldpick-nope", "--conditions", "ideal"], "/proc/coldpick-nope"),
    (["sim", "bench", "--frames", "0"], "--frames and --scenes must be at least 1"),
])
def test_user_errors_are_one_clear_line(tmp_path, args, message):
    args = [str(tmp_path / a) if a in ("X", "X.png") else a for a in args]
    proc = _run(args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("coldpick sim: error: ") and message in lines[0], proc.stderr


def test_dataset_refuses_a_foreign_folder(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    proc = _run(["sim", "dataset", "--out", str(tmp_path), "--train", "1", "--val", "1", "--width", "160"])
    assert proc.returncode == 2 and "is not a coldpick sim dataset" in proc.stderr
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_help_teaches_with_examples():
    proc = _run(["sim", "--help"])
    assert proc.returncode == 0
    for command in ("dataset", "preview", "render", "bench"):
        assert f"coldpick sim {command}" in proc.stdout
    assert "data.yaml" in _run(["sim", "dataset", "--help"]).stdout
