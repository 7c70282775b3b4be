"""Rendered calibration boards: detectable by OpenCV, corners where the true pose says."""

import cv2
import numpy as np
import pytest

from sim.boards import CharucoBoard, Checkerboard, board_pose, calibration_poses, render_board_pair
from sim.errors import SimError
from sim.rig import StereoRig

SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-5)


def _detect_checkerboard(image, board):
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    found, corners = cv2.findChessboardCorners(grey, board.pattern_size)
    assert found
    return cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), SUBPIX).reshape(-1, 2)


def test_frontal_checkerboard_corners_are_exact():
    rig = StereoRig.zed2i()
    board = Checkerboard(cols=9, rows=6, square_m=0.06)
    view = render_board_pair(rig, board, board_pose(board, 1.0))
    for image, truth in ((view.left, view.corners_left_px), (view.right, view.corners_right_px)):
        np.testing.assert_allclose(_detect_checkerboard(image, board), truth, atol=0.02)
    assert view.fully_visible


def test_tilted_distorted_board_recovers_the_pose():
    rig = StereoRig.zed2i(D_left=[-0.06, 0.02, 0, 0, 0], D_right=[-0.05, 0.015, 0, 0, 0])
    board = Checkerboard()
    T_cam_board = board_pose(board, 1.3, tilt_x_deg=20, tilt_y_deg=-25, roll_deg=8, offset_cam_m=(0.1, -0.05))
    view = render_board_pair(rig, board, T_cam_board, noise_sigma=1.5, seed=5)
    corners_px = _detect_checkerboard(view.left, board)
    assert np.abs(corners_px - view.corners_left_px).mean() < 0.1
    ok, rvec, tvec = cv2.solvePnP(board.object_points_m(), corners_px, rig.K_left, rig.D_left)
    assert ok
    np.testing.assert_allclose(tvec.ravel(), T_cam_board[:3, 3], atol=0.004)
    np.testing.assert_allclose(cv2.Rodrigues(rvec)[0], T_cam_board[:3, :3], atol=0.01)
    np.testing.assert_allclose(view.T_world_board, rig.T_world_cam @ T_cam_board)


def test_charuco_pair_is_detected_with_ids():
    rig = StereoRig.zed2i()
    board = CharucoBoard()
    T_cam_board = calibration_poses(rig, board, n=1, seed=3)[0]
    view = render_board_pair(rig, board, T_cam_board, blur_sigma_px=0.6, noise_sigma=1.0, seed=2)
    detector = cv2.aruco.CharucoDetector(board.cv_board)
    for image, truth in ((view.left, view.corners_left_px), (view.right, view.corners_right_px)):
        corners, ids, _, _ = detector.detectBoard(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
        assert ids is not None and len(ids) == len(truth)
        assert np.abs(corners.reshape(-1, 2) - truth[ids.ravel()]).max() < 0.3


def test_board_at_a_world_pose_and_determinism():
    rig = StereoRig.zed2i()
    board = Checkerboard()
    T_world_board = rig.T_world_cam @ board_pose(board, 1.5)
    a = render_board_pair(rig, board, T_world_board=T_world_board, noise_sigma=3.0, seed=9)
    b = render_board_pair(rig, board, T_world_board=T_world_board, noise_sigma=3.0, seed=9)
    c = render_board_pair(rig, board, T_world_board=T_world_board, noise_sigma=3.0, seed=10)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    assert not np.array_equal(a.left, c.left)
    np.testing.assert_allclose(a.T_cam_board, board_pose(board, 1.5), atol=1e-12)


def test_calibration_poses_fit_both_eyes():
    rig = StereoRig.zed2i()
    board = Checkerboard()
    poses = calibration_poses(rig, board, n=8, seed=1)
    assert len(poses) == 8
    tilts = [np.degrees(np.arccos(np.clip(T[2, 2], -1, 1))) for T in poses]
    assert max(tilts) > 10  # a varied session, not eight frontal shots
    with pytest.raises(SimError, match="exactly one"):
        render_board_pair(rig, board)
