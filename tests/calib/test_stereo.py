"""Stereo calibration on rendered noisy board pairs from the sim rig, whose true calibration is known."""

import cv2
import numpy as np
import pytest

from calib.board import BoardSpec
from calib.errors import CalibrationError
from calib.sim_rig import sim_rig
from calib.stereo import StereoOptions, calibrate_stereo
from sim.boards import CharucoBoard, Checkerboard, calibration_poses, render_board_pair

# A ZED-like rig that is NOT ideal: barrel distortion, a slight toe-in and a small vertical offset.
RIG = sim_rig("distorted")
CHECKER = Checkerboard(9, 6, 0.06)
CHECKER_SPEC = BoardSpec("checkerboard", 9, 6, 0.06)


def _pairs(board, n, seed, noise=3.0):
    poses = calibration_poses(RIG, board, n=n, seed=seed)
    return [(f"p{i:02d}", *_render(board, pose, noise, seed * 100 + i)) for i, pose in enumerate(poses)]


def _render(board, pose, noise, seed):
    view = render_board_pair(RIG, board, pose, noise_sigma=noise, blur_sigma_px=0.7, gain=0.6, seed=seed)
    return view.left, view.right


@pytest.fixture(scope="module")
def checker_pairs():
    return _pairs(CHECKER, 16, seed=4)


def test_acceptance_16_noisy_checkerboard_pairs(checker_pairs):
    result = calibrate_stereo(checker_pairs, CHECKER_SPEC)
    cal = result.calibration
    for K_est, K_true in ((cal.K1, RIG.K_left), (cal.K2, RIG.K_right)):
        assert abs(K_est[0, 0] / K_true[0, 0] - 1) < 0.005
        assert abs(K_est[1, 1] / K_true[1, 1] - 1) < 0.005
    assert abs(cal.baseline_m / RIG.baseline_m - 1) < 0.005
    assert cal.quality["rms_px"] < 0.3
    assert cal.quality["epipolar_mean_px"] < 0.2
    assert cal.quality["rectify_invalid_fraction"] == 0.0
    assert len(result.used) >= 15
    np.testing.assert_allclose(cal.D1[:2], RIG.D_left[:2], atol=0.01)
    assert all(p["rms_left_px"] < 0.3 for p in cal.quality["per_pair"] if p["status"] == "used")


def test_a_bad_pair_is_rejected(checker_pairs):
    # Pair 3's right image replaced by pair 5's: the corners are found but disagree with every other pair.
    pairs = list(checker_pairs[:9])
    pairs[3] = (pairs[3][0], pairs[3][1], checker_pairs[5][2])
    result = calibrate_stereo(pairs, CHECKER_SPEC)
    status = {p.name: p.status for p in result.pairs}
    assert status["p03"] == "rejected"
    assert sum(s == "rejected" for s in status.values()) == 1
    assert result.calibration.quality["rms_px"] < 0.3


def test_charuco_board():
    board = CharucoBoard(8, 6, 0.06, 0.045, "DICT_5X5_100")
    spec = BoardSpec("charuco", 8, 6, 0.06, 0.045, "DICT_5X5_100")
    result = calibrate_stereo(_pairs(board, 10, seed=2, noise=2.0), spec, StereoOptions(min_pairs=5))
    cal = result.calibration
    assert abs(cal.K1[0, 0] / RIG.K_left[0, 0] - 1) < 0.01
    assert abs(cal.baseline_m / RIG.baseline_m - 1) < 0.01
    assert cal.quality["rms_px"] < 0.3


def test_wrong_board_size_is_a_clear_error(checker_pairs):
    with pytest.raises(CalibrationError, match=r"not found in any of the first 2 pairs; check --board"):
        calibrate_stereo(checker_pairs[:6], BoardSpec("checkerboard", 8, 5, 0.06), StereoOptions(give_up_after=2))


def test_too_few_pairs_is_a_clear_error(checker_pairs):
    with pytest.raises(CalibrationError, match=r"found in only 3 of 3 pairs; need at least 5"):
        calibrate_stereo(checker_pairs[:3], CHECKER_SPEC)


def test_mixed_image_sizes_are_refused(checker_pairs):
    small = cv2.resize(checker_pairs[1][1], (640, 360))
    with pytest.raises(CalibrationError, match=r"pair p01 is 640x360, but earlier pairs are 1280x720"):
        calibrate_stereo([checker_pairs[0], ("p01", small, small)], CHECKER_SPEC)


def test_bad_board_spec():
    with pytest.raises(CalibrationError, match=r"must look like 9x6"):
        BoardSpec.parse("checkerboard", "nine-by-six", 0.025)
    with pytest.raises(CalibrationError, match=r"give --square in metres"):
        BoardSpec.parse("checkerboard", "9x6", 25)
