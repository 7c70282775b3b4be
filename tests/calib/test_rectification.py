"""Rectification alpha: the widest view with no black pixels in the detector's region."""

import cv2
import pytest
import numpy as np

from calib.rectification import choose_alpha, invalid_fraction, rectify_at

K = np.array([[700.0, 0, 639.5], [0, 700.0, 359.5], [0, 0, 1]])
SIZE = (1280, 720)


def _black_share(K_, D, rect, eye_R, eye_P, roi=(0, 0, 1280, 720)):
    mx, my = cv2.initUndistortRectifyMap(K_, D, eye_R, eye_P, SIZE, cv2.CV_32FC1)
    white = np.full((SIZE[1], SIZE[0]), 255, np.uint8)
    out = cv2.remap(white, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    x0, y0, x1, y1 = roi
    return float(np.mean(out[y0:y1, x0:x1] == 0))


def test_distorted_rig_gets_no_black_border():
    D1 = np.array([-0.12, 0.05, 0.0005, -0.0003, 0.0])
    D2 = np.array([-0.11, 0.045, -0.0002, 0.0004, 0.0])
    R, _ = cv2.Rodrigues(np.array([0.002, -0.004, 0.001]))
    T = np.array([-0.12, 0.0008, 0.0005])
    rect, bad = choose_alpha(K, D1, K, D2, R, T, SIZE)
    assert bad == 0.0
    assert _black_share(K, D1, rect, rect.R1, rect.P1) == 0.0
    assert _black_share(K, D2, rect, rect.R2, rect.P2) == 0.0
    # alpha = 1 on the same rig does leave black borders: the check can fail.
    wide = rectify_at(K, D1, K, D2, R, T, SIZE, 1.0)
    assert _black_share(K, D1, wide, wide.R1, wide.P1) > 0.001
    assert invalid_fraction(K, D1, wide.R1, wide.P1, SIZE) > 0.001


def test_smaller_detector_region_allows_a_wider_alpha():
    D = np.array([0.08, 0.0, 0.0, 0.0, 0.0])  # pincushion: the corners go black first
    R, _ = cv2.Rodrigues(np.array([0.0, 0.003, 0.0]))
    T = np.array([-0.12, 0.0, 0.0])
    full, _ = choose_alpha(K, D, K, D, R, T, SIZE)
    centre, _ = choose_alpha(K, D, K, D, R, T, SIZE, roi_frac=(0.2, 0.2, 0.8, 0.8))
    assert centre.alpha > full.alpha


def test_ideal_rig_is_identity():
    rect, bad = choose_alpha(K, np.zeros(5), K, np.zeros(5), np.eye(3), np.array([-0.12, 0, 0]), SIZE)
    assert bad == 0.0
    np.testing.assert_allclose(rect.R1, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rect.P1[:, :3], K, atol=1e-9)
    assert rect.Q[2, 3] / (rect.Q[3, 2] * 84.0) == pytest.approx(1.0)  # 84 px of disparity is 1 m away
