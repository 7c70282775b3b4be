"""T_world_cam from a board clamped to the gantry at known positions, against the sim rig's true mount."""

import numpy as np
import pytest

from calib.board import BoardSpec
from calib.errors import CalibrationError
from calib.extrinsic import board_pose_world, solve_extrinsic
from calib.sim_rig import sim_calibration
from sim.boards import Checkerboard, render_board_pair
from sim.rig import StereoRig, camera_pose_world

# A mount that is not the default: shifted, pitched down 4 degrees and yawed.
RIG = StereoRig.zed2i(T_world_cam=camera_pose_world((1.05, 0.04, 1.12), pitch_down_deg=4.0, yaw_deg=-2.5))
BOARD = Checkerboard(9, 6, 0.06)
SPEC = BoardSpec("checkerboard", 9, 6, 0.06)
ORIGINS = [(0.85, 1.6, 1.25), (1.25, 1.6, 0.95), (0.95, 2.3, 1.15)]


def _views(n, rot=(0.0, 0.0, 0.0)):
    views = []
    for i, origin in enumerate(ORIGINS[:n]):
        T = board_pose_world(origin, rot)
        views.append((f"v{i}", render_board_pair(RIG, BOARD, T_world_board=T, noise_sigma=3.0, seed=i).left, T))
    return views


def _angle_deg(Ra, Rb):
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def test_three_gantry_positions_recover_the_mount():
    cal = sim_calibration(RIG)
    result = solve_extrinsic(cal, _views(3), SPEC)
    assert np.linalg.norm(result.camera_world_m - RIG.T_world_cam[:3, 3]) < 0.002
    assert _angle_deg(result.T_world_cam[:3, :3], RIG.T_world_cam[:3, :3]) < 0.05
    assert result.rms_px < 0.3 and result.n_points == 3 * 54


def test_one_position_is_rougher_but_close():
    result = solve_extrinsic(sim_calibration(RIG), _views(1), SPEC)
    assert np.linalg.norm(result.camera_world_m - RIG.T_world_cam[:3, 3]) < 0.02


def test_turned_board():
    result = solve_extrinsic(sim_calibration(RIG), _views(3, rot=(0.0, 0.0, 20.0)), SPEC)
    assert np.linalg.norm(result.camera_world_m - RIG.T_world_cam[:3, 3]) < 0.003


def test_board_not_found_names_the_view():
    blank = np.full((720, 1280, 3), 90, np.uint8)
    with pytest.raises(CalibrationError, match=r"extrinsic view empty: the board .* was not found"):
        solve_extrinsic(sim_calibration(RIG), [("empty", blank, np.eye(4))], SPEC)


def test_wrong_image_size_names_the_view():
    small = np.zeros((360, 640, 3), np.uint8)
    with pytest.raises(CalibrationError, match=r"1280x720 images, but the extrinsic view tiny are 640x360"):
        solve_extrinsic(sim_calibration(RIG), [("tiny", small, np.eye(4))], SPEC)


def test_check_calls_a_poor_extrinsic_fit_a_problem():
    from calib.check import summarize

    cal = sim_calibration(RIG)
    good = cal.with_extrinsic(RIG.T_world_cam, {"extrinsic_rms_px": 0.2, "extrinsic_views": 3})
    poor = cal.with_extrinsic(RIG.T_world_cam, {"extrinsic_rms_px": 38.5, "extrinsic_views": 2})
    assert not [p for p in summarize(good).problems if "extrinsic" in p]
    assert any("extrinsic RMS 38.500 px exceeds 1.0 px" in p for p in summarize(poor).problems)
