"""Disparity measured on the rendered images themselves (a test helper, independent of the renderer).

Integer search by normalized cross-correlation along the row, then Gauss-Newton refinement of an affine
disparity d(x, y) = d0 + a (x - u) + b (y - v) over the window: a tilted face's disparity varies across the
window, and fitting the slope keeps d0, the value AT the centre, unbiased.
"""

import cv2
import numpy as np


def measure_disparity(left_grey: np.ndarray, right_grey: np.ndarray, u: float, v: float, half: int = 20,
                      max_disp: int = 200) -> float:
    """Disparity (px) at left pixel (u, v): the d0 with right(x - d(x, y), y) = left(x, y) around it."""
    left = left_grey.astype(np.float32)
    right = right_grey.astype(np.float32)
    ui, vi = int(round(u)), int(round(v))
    template = left[vi - half : vi + half + 1, ui - half : ui + half + 1]
    lo = max(0, ui - half - max_disp)
    strip = right[vi - half : vi + half + 1, lo : ui + half + 1]
    scores = cv2.matchTemplate(strip, template, cv2.TM_CCOEFF_NORMED)[0]
    d0 = float(ui - (lo + int(np.argmax(scores)) + half))
    dy, dx = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float32)
    xs, ys = dx + np.float32(u), dy + np.float32(v)
    ref = cv2.remap(left, xs, ys, cv2.INTER_CUBIC)
    grad_x = cv2.Sobel(right, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    params = np.array([d0, 0.0, 0.0])
    basis = np.stack([np.ones_like(dx), dx, dy], axis=-1).reshape(-1, 3).astype(np.float64)
    for _ in range(30):
        shift = (params[0] + params[1] * dx + params[2] * dy).astype(np.float32)
        warped = cv2.remap(right, xs - shift, ys, cv2.INTER_CUBIC).reshape(-1).astype(np.float64)
        gx = cv2.remap(grad_x, xs - shift, ys, cv2.INTER_CUBIC).reshape(-1).astype(np.float64)
        residual = warped - ref.reshape(-1)
        J = -gx[:, None] * basis  # d(warped)/d(params)
        step = np.linalg.lstsq(J, -residual, rcond=None)[0]
        params += step
        if abs(step[0]) < 1e-5:
            break
    return float(params[0])
