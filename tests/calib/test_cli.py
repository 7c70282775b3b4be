"""`coldpick calib ...` end to end through the real CLI entry point, on files in a temp folder."""

import json
from pathlib import Path

import pytest

from calib.calibfile import load
from edge_runtime.cli import main

CONF = (Path(__file__).parent / "data" / "SN31234567.conf").read_text()


def test_from_sim_then_check(tmp_path, capsys):
    out = tmp_path / "sim.json"
    assert main(["calib", "from-sim", "--out", str(out)]) == 0
    assert main(["calib", "check", str(out)]) == 0
    text = capsys.readouterr().out
    assert "baseline         120.00 mm" in text and "verdict: good" in text


def test_board_images_to_calibration_to_extrinsic(tmp_path, capsys):
    boards = tmp_path / "boards"
    assert main(["calib", "sim-boards", "--out", str(boards), "--count", "8", "--seed", "3"]) == 0
    out = tmp_path / "calib.json"
    assert main(["calib", "stereo", "--images", str(boards), "--board", "9x6", "--square", "0.06",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "used 8 of 8 pairs" in text
    cal = load(out, expect_image_size=(1280, 720))
    assert abs(cal.K1[0, 0] / 700.0 - 1) < 0.005 and abs(cal.baseline_m / 0.12 - 1) < 0.005
    # Fresh pairs (another seed) agree with the calibration.
    fresh = tmp_path / "fresh"
    assert main(["calib", "sim-boards", "--out", str(fresh), "--count", "2", "--seed", "9"]) == 0
    assert main(["calib", "check", str(out), "--images", str(fresh), "--square", "0.06"]) == 0
    text = capsys.readouterr().out
    assert "check pairs      2" in text and "verdict: good" in text
    # The extrinsic from one of those images, the board origin where the sim default mount puts it.
    from calib.extrinsic import board_pose_world
    from sim.boards import Checkerboard, render_board_pair
    from sim.rig import StereoRig
    import cv2

    view = render_board_pair(StereoRig.zed2i(), Checkerboard(9, 6, 0.06), T_world_board=board_pose_world((1.0, 1.5, 1.1)))
    cv2.imwrite(str(tmp_path / "board.png"), view.left)
    assert main(["calib", "extrinsic", "--calib", str(out), "--view", f"{tmp_path / 'board.png'}@1.0,1.5,1.1",
                 "--square", "0.06"]) == 0
    cam = load(out).T_world_cam[:3, 3]
    assert abs(cam[0] - 1.2) < 0.02 and abs(cam[1]) < 0.02 and abs(cam[2] - 1.0) < 0.02
    # Two views whose stated board positions are not where the board was: refused, nothing written.
    view2 = render_board_pair(StereoRig.zed2i(), Checkerboard(9, 6, 0.06), T_world_board=board_pose_world((1.3, 2.0, 0.9)))
    cv2.imwrite(str(tmp_path / "board2.png"), view2.left)
    before = out.read_bytes()
    capsys.readouterr()
    assert main(["calib", "extrinsic", "--calib", str(out), "--view", f"{tmp_path / 'board.png'}@0.9,1.5,1.2",
                 "--view", f"{tmp_path / 'board2.png'}@1.3,2.0,0.9", "--square", "0.06"]) == 2
    err = capsys.readouterr().err
    assert "extrinsic fit: reprojection RMS" in err and "nothing written" in err, err
    assert out.read_bytes() == before


def test_import_zed(tmp_path, capsys):
    conf = tmp_path / "SN31234567.conf"
    conf.write_text(CONF)
    out = tmp_path / "zed.json"
    assert main(["calib", "import-zed", str(conf), "--out", str(out)]) == 0
    assert "baseline 119.93 mm" in capsys.readouterr().out
    assert load(out).image_size == (1280, 720)


def test_bad_file_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "coldpick-calibration", "version": 99}))
    assert main(["calib", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0
    assert "coldpick calib: error:" in err and "unknown calibration format version 99" in err


def test_missing_images_folder(tmp_path, capsys):
    code = main(["calib", "stereo", "--images", str(tmp_path / "nope"), "--square", "0.025", "--out", "x.json"])
    assert code == 2 and "no such folder" in capsys.readouterr().err


@pytest.mark.parametrize("view, message", [("board.png", "expected IMAGE@X,Y,Z"), ("board.png@1,2", "expected 3"),
                                           ("absent.png@1,2,3", "absent.png: no such file")])
def test_bad_view_argument(tmp_path, capsys, view, message):
    out = tmp_path / "sim.json"
    main(["calib", "from-sim", "--out", str(out)])
    code = main(["calib", "extrinsic", "--calib", str(out), "--view", view, "--square", "0.06"])
    assert code == 2 and message in capsys.readouterr().err


def test_stereo_from_a_live_source_on_the_distorted_rig(tmp_path, capsys):
    """--source collects pairs from a capture URL (here dir:, as a camera would deliver them)."""
    boards = tmp_path / "boards"
    assert main(["calib", "sim-boards", "--rig", "distorted", "--out", str(boards), "--count", "6", "--seed", "2"]) == 0
    out = tmp_path / "live.json"
    assert main(["calib", "stereo", "--source", f"dir:{boards}", "--count", "6", "--interval", "0",
                 "--square", "0.06", "--out", str(out)]) == 0
    assert "kept 6/6" in capsys.readouterr().out
    cal = load(out)
    assert abs(cal.K1[0, 0] / 702.0 - 1) < 0.005 and abs(cal.baseline_m / 0.1199 - 1) < 0.005
    assert cal.rect.alpha < 1.0 and cal.quality["rectify_invalid_fraction"] == 0.0
