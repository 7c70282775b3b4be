"""Homographies for textured planes: where each texel of a flat texture lands in an eye's ideal image.

A texture is a raster laid on a plane: texel (i, j) (column, row) has its centre at plane coordinates
(x0 + (i + 0.5) * texel_m, y0 + (j + 0.5) * texel_m, 0), where (x0, y0) is the plane position of the
texture's top-left edge. The plane's pose in the eye's camera frame is T_eye_plane (4x4).
"""

from __future__ import annotations

import numpy as np


def texel_to_plane(texel_m: float, origin_m=(0.0, 0.0)) -> np.ndarray:
    """3x3 map from texel coordinates (i, j, 1) to plane coordinates (x, y, 1), metres."""
    x0, y0 = origin_m
    return np.array([[texel_m, 0.0, x0 + 0.5 * texel_m], [0.0, texel_m, y0 + 0.5 * texel_m], [0.0, 0.0, 1.0]])


def plane_to_image(K: np.ndarray, T_eye_plane: np.ndarray) -> np.ndarray:
    """3x3 homography from plane coordinates (x, y, 1) m to ideal (undistorted) pixels."""
    Rt = np.column_stack([T_eye_plane[:3, 0], T_eye_plane[:3, 1], T_eye_plane[:3, 3]])
    return K @ Rt


def supersample_K(K: np.ndarray, factor: int) -> np.ndarray:
    """The camera matrix of the same eye rendered `factor` times larger, so that area-downsampling gives K back.

    Pixel centre u of the final image is the mean of supersampled centres factor*u ... factor*u + factor - 1.
    """
    S = np.array([[factor, 0.0, (factor - 1) / 2.0], [0.0, factor, (factor - 1) / 2.0], [0.0, 0.0, 1.0]])
    return S @ K


def texture_homography(K: np.ndarray, T_eye_plane: np.ndarray, texel_m: float, origin_m=(0.0, 0.0)) -> np.ndarray:
    """3x3 homography from texel coordinates to ideal pixels (for cv2.warpPerspective)."""
    return plane_to_image(K, T_eye_plane) @ texel_to_plane(texel_m, origin_m)
