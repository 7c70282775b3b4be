"""The rectify stage: raw stereo pair -> row-aligned pair, with maps built once from the calibration file.

After rectification a point on the left image's row v sits on the same row of the right image, shifted
left by its disparity; detection boxes and `*_px` coordinates everywhere downstream are in the LEFT
RECTIFIED image. When the calibration is exactly identity (no distortion, eyes already aligned, P = K, as
for the default synthetic rig, which renders ideal images), the maps would copy pixels unchanged, so the
stage passes the frames through without a copy: `identity` says so and costs nothing.

    rectifier = Rectifier(calibration)
    left_rect, right_rect = rectifier.rectify(frame.left, frame.right)   # (H, W, 3) uint8 each
"""

from __future__ import annotations

import cv2
import numpy as np

from calib.calibfile import Calibration


class Rectifier:
    """Undistort-and-rectify maps for both eyes (fixed-point maps: the fastest cv2.remap path)."""

    def __init__(self, calibration: Calibration, interpolation: int = cv2.INTER_LINEAR):
        self.calibration = calibration
        self.interpolation = interpolation
        cal = calibration
        self.identity = _is_identity(cal.K1, cal.D1, cal.rect.R1, cal.rect.P1) and _is_identity(
            cal.K2, cal.D2, cal.rect.R2, cal.rect.P2)
        self._maps = None
        if not self.identity:
            self._maps = [
                cv2.initUndistortRectifyMap(K, D, R, P, cal.image_size, cv2.CV_16SC2)
                for K, D, R, P in ((cal.K1, cal.D1, cal.rect.R1, cal.rect.P1), (cal.K2, cal.D2, cal.rect.R2, cal.rect.P2))
            ]

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw (H, W, 3) pair -> rectified (H, W, 3) pair; refuses images of the wrong size."""
        for eye, image in (("left", left), ("right", right)):
            h, w = image.shape[:2]
            if (w, h) != self.calibration.image_size:
                self.calibration.check_image_size(w, h, what=f"{eye} camera images")
        if self.identity:
            return left, right
        out = []
        for image, (m1, m2) in zip((left, right), self._maps):
            out.append(cv2.remap(image, m1, m2, self.interpolation, borderMode=cv2.BORDER_CONSTANT))
        return out[0], out[1]

    def raw_to_rect_px(self, xy_raw_px: np.ndarray, eye: str = "left") -> np.ndarray:
        """Raw (distorted) pixels (N, 2) of one eye -> rectified pixels (N, 2); e.g. to map sim truth boxes."""
        cal = self.calibration
        K, D, R, P = ((cal.K1, cal.D1, cal.rect.R1, cal.rect.P1) if eye == "left"
                      else (cal.K2, cal.D2, cal.rect.R2, cal.rect.P2))
        pts = np.asarray(xy_raw_px, np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        return cv2.undistortPoints(pts, K, D, R=R, P=P).reshape(-1, 2)


def _is_identity(K, D, R, P, tol: float = 1e-9) -> bool:
    return bool(not np.any(np.abs(D) > tol) and np.allclose(R, np.eye(3), atol=tol)
                and np.allclose(P[:, :3], K, atol=1e-7))
