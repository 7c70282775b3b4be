"""Disparity measured on the rendered images themselves (a test helper, independent of the renderer).

Integer search by normalized cross-correlation along the row, then Gauss-Newton refinement of an affine
disparity d(x, y) = d0 + a x + b y and a photometric gain and offset over a window centred on whole pixels.
A tilted face's disparity varies across the window; fitting the slope keeps the value AT (u, v) unbiased,
and the gain and offset absorb vignetting, which differs between the eyes at the same scene point.

The right image is sampled with Keys cubic convolution in float64, along rows only (the pair is rectified).
cv2.remap is not used on purpose: it rounds sample positions to 1/32 px, a 0.03 px bias on its own.
"""

import cv2
import numpy as np


def _keys_weights(t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Cubic convolution (a = -0.5) weights of the samples at offsets -1, 0, 1, 2 for fractions t in [0, 1)."""
    a = -0.5

    def kernel(x):
        x = np.abs(x)
        near = (a + 2) * x**3 - (a + 3) * x**2 + 1
        far = a * x**3 - 5 * a * x**2 + 8 * a * x - 4 * a
        return np.where(x <= 1, near, np.where(x < 2, far, 0.0))

    return kernel(t + 1), kernel(t), kernel(1 - t), kernel(2 - t)


def sample_along_rows(image: np.ndarray, xs: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """image[rows, xs] for fractional xs and integer rows, cubic along x, float64."""
    x0 = np.floor(xs).astype(np.int64)
    out = np.zeros(xs.shape, np.float64)
    for offset, weight in zip(range(-1, 3), _keys_weights(xs - x0)):
        out += weight * image[rows, x0 + offset]
    return out


def measure_disparity(left_grey: np.ndarray, right_grey: np.ndarray, u: float, v: float, half: int = 20,
                      max_disp: int = 200) -> float:
    """Disparity (px) at left pixel (u, v): the d with right(x - d(x, y), y) ~ gain * left(x, y) + offset."""
    left = left_grey.astype(np.float64)
    right = right_grey.astype(np.float64)
    ui, vi = int(round(u)), int(round(v))
    template = left[vi - half : vi + half + 1, ui - half : ui + half + 1]
    lo = max(0, ui - half - max_disp)
    strip = right[vi - half : vi + half + 1, lo : ui + half + 1]
    scores = cv2.matchTemplate(strip.astype(np.float32), template.astype(np.float32), cv2.TM_CCOEFF_NORMED)[0]
    d_int = float(ui - (lo + int(np.argmax(scores)) + half))
    dy, dx = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float64)
    xs, rows = dx + ui, (dy + vi).astype(np.int64)
    grad_x = np.zeros_like(right)
    grad_x[:, 1:-1] = (right[:, 2:] - right[:, :-2]) / 2.0
    # params: d0, slope x, slope y (disparity), gain, offset (photometric: gain * warped + offset = template)
    params = np.array([d_int, 0.0, 0.0, 1.0, 0.0])
    ones = np.ones_like(dx)
    for _ in range(50):
        shift = params[0] + params[1] * dx + params[2] * dy
        warped = sample_along_rows(right, xs - shift, rows)
        gx = sample_along_rows(grad_x, xs - shift, rows)
        residual = (params[3] * warped + params[4] - template).ravel()
        dwarp = -params[3] * gx  # d(gain * warped)/d(shift)
        J = np.stack([dwarp, dwarp * dx, dwarp * dy, warped, ones], axis=-1).reshape(-1, 5)
        step = np.linalg.lstsq(J, -residual, rcond=None)[0]
        params += step
        if abs(step[0]) < 1e-7:
            break
    return float(params[0] + params[1] * (u - ui) + params[2] * (v - vi))
