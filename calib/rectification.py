"""Stereo rectification with the widest view that still leaves no black border where the detector looks.

`cv2.stereoRectify` trades field of view against invalid (black) pixels with `alpha`: 0 keeps only valid
pixels, 1 keeps every source pixel. The detector is trained on full frames without black corners, so we
search for the largest alpha whose rectified images are fully valid inside the detector's region.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Fraction of the rectified image (x0, y0, x1, y1) the detector sees: the whole frame by default.
FULL_FRAME = (0.0, 0.0, 1.0, 1.0)


@dataclass(frozen=True)
class Rectification:
    """Rectifying rotations R1 R2 (3x3), projections P1 P2 (3x4), reprojection Q (4x4), and the alpha used."""

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    alpha: float


def rectify_at(K1, D1, K2, D2, R, T, image_size: tuple[int, int], alpha: float) -> Rectification:
    """stereoRectify at one alpha, zero-disparity principal points; image_size is (width, height)."""
    R1, R2, P1, P2, Q, _roi1, _roi2 = cv2.stereoRectify(
        np.asarray(K1, np.float64), np.asarray(D1, np.float64), np.asarray(K2, np.float64),
        np.asarray(D2, np.float64), tuple(int(v) for v in image_size), np.asarray(R, np.float64),
        np.asarray(T, np.float64).reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=float(alpha),
    )
    return Rectification(R1, R2, P1, P2, Q, float(alpha))


def invalid_fraction(K, D, R_rect, P, image_size: tuple[int, int], roi_frac=FULL_FRAME) -> float:
    """Share of the roi_frac outline's rectified pixels whose source lies outside the raw image.

    Black borders grow inward from the region's outline (the valid area is one blob around the centre),
    so checking every pixel of the outline finds any border at all, at a fraction of the cost of a full map.
    """
    w, h = image_size
    x0, y0, x1, y1 = (roi_frac[0] * (w - 1), roi_frac[1] * (h - 1), roi_frac[2] * (w - 1), roi_frac[3] * (h - 1))
    xs = np.linspace(x0, x1, max(2, int(round(x1 - x0)) + 1))
    ys = np.linspace(y0, y1, max(2, int(round(y1 - y0)) + 1))
    outline = np.concatenate([
        np.column_stack([xs, np.full_like(xs, y0)]), np.column_stack([xs, np.full_like(xs, y1)]),
        np.column_stack([np.full_like(ys, x0), ys]), np.column_stack([np.full_like(ys, x1), ys]),
    ])  # (N, 2) rectified pixels
    src = rect_to_raw_px(outline, K, D, R_rect, P)
    # Bilinear sampling outside [0, size - 1] blends in the black border.
    bad = (src[:, 0] < 0) | (src[:, 0] > w - 1) | (src[:, 1] < 0) | (src[:, 1] > h - 1)
    return float(bad.mean())


def rect_to_raw_px(pts_rect_px: np.ndarray, K, D, R_rect, P) -> np.ndarray:
    """Map rectified pixels (N, 2) back to raw (distorted) pixels (N, 2): the map remap() samples."""
    pts = np.asarray(pts_rect_px, np.float64).reshape(-1, 2)
    fx, fy, cx, cy = P[0, 0], P[1, 1], P[0, 2], P[1, 2]
    rays = np.stack([(pts[:, 0] - cx) / fx, (pts[:, 1] - cy) / fy, np.ones(len(pts))], axis=1)
    rays_raw = rays @ np.asarray(R_rect, np.float64)  # R_rect^T applied to each row: rectified -> raw camera
    src, _ = cv2.projectPoints(rays_raw.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                               np.asarray(K, np.float64), np.asarray(D, np.float64))
    return src.reshape(-1, 2)


def choose_alpha(K1, D1, K2, D2, R, T, image_size: tuple[int, int], roi_frac=FULL_FRAME,
                 tol: float = 1e-3) -> tuple[Rectification, float]:
    """The largest alpha in [0, 1] with no black pixels in roi_frac of either eye, and the invalid share left.

    When even alpha=0 leaves a border, the focal length is raised slightly (zoom) until none is left; the
    invalid share returned is 0 unless that fails too (extreme distortion), and callers report it.
    """

    def worst(rect: Rectification) -> float:
        return max(invalid_fraction(K1, D1, rect.R1, rect.P1, image_size, roi_frac),
                   invalid_fraction(K2, D2, rect.R2, rect.P2, image_size, roi_frac))

    best = rectify_at(K1, D1, K2, D2, R, T, image_size, 0.0)
    if worst(best) > 0.0:
        # OpenCV's alpha=0 still leaves a sliver of border with strong distortion: zoom in until it is gone.
        for step in range(1, 51):
            zoomed = zoom(best, 1.0 + 0.002 * step)
            if worst(zoomed) == 0.0:
                return zoomed, 0.0
        return best, worst(best)
    top = rectify_at(K1, D1, K2, D2, R, T, image_size, 1.0)
    if worst(top) == 0.0:
        return top, 0.0
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        cand = rectify_at(K1, D1, K2, D2, R, T, image_size, mid)
        if worst(cand) == 0.0:
            lo, best = mid, cand
        else:
            hi = mid
    return best, 0.0


def zoom(rect: Rectification, factor: float) -> Rectification:
    """The same rectification with both focal lengths scaled by factor about the principal points."""
    P1, P2, Q = rect.P1.copy(), rect.P2.copy(), rect.Q.copy()
    for P in (P1, P2):
        P[0, 0] *= factor
        P[1, 1] *= factor
        P[0, 3] *= factor  # P2[0, 3] = f * Tx
        P[1, 3] *= factor
    Q[2, 3] *= factor  # Q[2, 3] = f; the baseline terms do not change
    return Rectification(rect.R1, rect.R2, P1, P2, Q, rect.alpha)
