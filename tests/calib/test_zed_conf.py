"""Importing a ZED factory calibration file (SN<serial>.conf)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.errors import CalibrationError
from calib.zed_conf import read_zed_conf

CONF = (Path(__file__).parent / "data" / "SN31234567.conf").read_text()


def _write(tmp_path, text, name="SN31234567.conf"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_hd_section_is_imported(tmp_path):
    cal = read_zed_conf(_write(tmp_path, CONF), "HD")
    assert cal.image_size == (1280, 720)
    assert cal.K1[0, 0] == 533.05 and cal.K2[1, 2] == 359.9
    np.testing.assert_allclose(cal.D1, [-0.0569, 0.0289, 0.0002, -0.0003, -0.0107])
    assert cal.baseline_m == pytest.approx(np.linalg.norm([0.11993, 0.00021, -0.00035]), rel=1e-9)
    R_expected = cv2.Rodrigues(np.array([-0.0011, 0.0042, 0.0006]))[0]
    np.testing.assert_allclose(cal.R, R_expected)
    # The right eye's centre, seen from the left eye, is +Baseline along x: T = -R C.
    np.testing.assert_allclose(-cal.R.T @ cal.T_m, [0.11993, 0.00021, -0.00035], atol=1e-12)
    assert "SN31234567" in cal.source and cal.quality["zed_resolution"] == "HD"
    assert cal.quality["rectify_invalid_fraction"] == 0.0
    # Rectified rows agree: a point at 2 m lands on the same row in both rectified eyes.
    X = np.array([[0.3, -0.2, 2.0]])
    pl = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cal.K1, cal.D1)[0]
    pr = cv2.projectPoints(X, cv2.Rodrigues(cal.R)[0], cal.T_m, cal.K2, cal.D2)[0]
    yl = cv2.undistortPoints(pl, cal.K1, cal.D1, R=cal.rect.R1, P=cal.rect.P1)[0, 0, 1]
    yr = cv2.undistortPoints(pr, cal.K2, cal.D2, R=cal.rect.R2, P=cal.rect.P2)[0, 0, 1]
    assert abs(yl - yr) < 1e-6


def test_missing_resolution_section_is_named(tmp_path):
    with pytest.raises(CalibrationError, match=r"missing section \[RIGHT_CAM_2K\]"):
        read_zed_conf(_write(tmp_path, CONF), "2K")


def test_missing_baseline_is_named(tmp_path):
    with pytest.raises(CalibrationError, match=r"missing key Baseline in \[STEREO\]"):
        read_zed_conf(_write(tmp_path, CONF.replace("Baseline=119.93\n", "")), "HD")


def test_fisheye_model_is_refused(tmp_path):
    text = CONF.replace("p1=0.0002\np2=-0.0003\nk3=-0.0107\n\n[RIGHT_CAM_HD]", "k3=0.01\nk4=0.002\n\n[RIGHT_CAM_HD]")
    with pytest.raises(CalibrationError, match=r"\[LEFT_CAM_HD\] is a fisheye"):
        read_zed_conf(_write(tmp_path, text), "HD")


def test_not_a_number_and_not_a_conf(tmp_path):
    with pytest.raises(CalibrationError, match=r"\[LEFT_CAM_HD\] fx = 'abc' is not a number"):
        read_zed_conf(_write(tmp_path, CONF.replace("fx=533.05", "fx=abc")), "HD")
    with pytest.raises(CalibrationError, match=r"not a ZED .conf file"):
        read_zed_conf(_write(tmp_path, "fx=1\n"), "HD")
    with pytest.raises(CalibrationError, match=r"unknown ZED resolution 'HD1080'"):
        read_zed_conf(_write(tmp_path, CONF), "HD1080")
