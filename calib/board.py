"""Calibration boards (checkerboard and ChArUco) and finding their corners in an image.

Sizes follow OpenCV: a checkerboard "9x6" has 9 x 6 INNER corners (10 x 7 squares); a ChArUco "7x5" has
7 x 5 SQUARES (6 x 4 inner corners, each with an id). Board coordinates are metres in the board plane
(z = 0), origin at the first inner corner (checkerboard) or the board's outer corner (ChArUco, OpenCV's
convention), x along the columns, y along the rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.errors import CalibrationError

KINDS = ("checkerboard", "charuco")


@dataclass(frozen=True)
class BoardSpec:
    """A board's geometry: kind, cols x rows (see module docstring), square and marker size in metres."""

    kind: str
    cols: int
    rows: int
    square_m: float
    marker_m: float = 0.0  # ChArUco only; default 0.75 * square_m
    dictionary: str = "DICT_4X4_50"  # ChArUco only

    def __post_init__(self):
        if self.kind not in KINDS:
            raise CalibrationError(f"unknown board kind {self.kind!r}; expected one of {', '.join(KINDS)}")
        if self.cols < 3 or self.rows < 3:
            raise CalibrationError(f"board {self.cols}x{self.rows} is too small; need at least 3x3")
        if not 0.001 <= self.square_m <= 1.0:
            raise CalibrationError(f"board square {self.square_m} m is implausible; expected 0.001-1 m "
                                   "(give --square in metres, e.g. 0.025)")
        if self.kind == "charuco":
            if self.marker_m == 0.0:
                object.__setattr__(self, "marker_m", 0.75 * self.square_m)
            if not 0 < self.marker_m < self.square_m:
                raise CalibrationError(f"ChArUco marker {self.marker_m} m must be smaller than the square {self.square_m} m")
            if not hasattr(cv2.aruco, self.dictionary):
                raise CalibrationError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_4X4_50, DICT_5X5_100)")

    @classmethod
    def parse(cls, kind: str, size: str, square_m: float, marker_m: float = 0.0,
              dictionary: str = "DICT_4X4_50") -> "BoardSpec":
        """Build from CLI text such as ('checkerboard', '9x6', 0.025)."""
        try:
            cols, rows = (int(v) for v in size.lower().split("x"))
        except ValueError:
            raise CalibrationError(f"board size {size!r} must look like 9x6 (cols x rows)") from None
        return cls(kind, cols, rows, float(square_m), float(marker_m), dictionary)

    @property
    def object_points(self) -> np.ndarray:
        """(N, 3) corner positions in the board frame, metres, in detection-id order."""
        if self.kind == "checkerboard":
            gx, gy = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
            pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1) * self.square_m
            return pts.astype(np.float64)
        return np.asarray(self.charuco_board().getChessboardCorners(), np.float64).reshape(-1, 3)

    def charuco_board(self):
        """The OpenCV CharucoBoard object for this spec."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, dictionary)

    def describe(self) -> str:
        """Human-readable board description for reports and the calibration file's `source`."""
        if self.kind == "checkerboard":
            return f"checkerboard {self.cols}x{self.rows} inner corners, {self.square_m * 1000:.1f} mm squares"
        return (f"ChArUco {self.cols}x{self.rows} squares, {self.square_m * 1000:.1f} mm squares, "
                f"{self.marker_m * 1000:.1f} mm {self.dictionary} markers")


@dataclass(frozen=True)
class Corners:
    """Detected corners: ids (N,) into BoardSpec.object_points, pixel positions (N, 2)."""

    ids: np.ndarray
    xy_px: np.ndarray


class BoardDetector:
    """Finds a board's corners with sub-pixel accuracy; returns None when the board is not (fully) seen."""

    def __init__(self, spec: BoardSpec, min_charuco_corners: int = 8):
        self.spec = spec
        self.min_charuco_corners = min_charuco_corners
        self._charuco = cv2.aruco.CharucoDetector(spec.charuco_board()) if spec.kind == "charuco" else None

    def detect(self, image: np.ndarray) -> Corners | None:
        """Corners in a BGR or grey image, or None."""
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        if self._charuco is not None:
            return self._detect_charuco(gray)
        return self._detect_checkerboard(gray)

    def _detect_checkerboard(self, gray: np.ndarray) -> Corners | None:
        size = (self.spec.cols, self.spec.rows)
        # Find the grid cheaply, then refine every corner at full resolution with cornerSubPix: on rendered
        # noisy boards that is as accurate as the sector-based detector's own refinement (0.035 px mean).
        # The classic detector at half resolution is ~10 ms; at full resolution it can take seconds when a
        # board of another size is in view, so the sector-based detector is the fallback instead.
        half = cv2.resize(gray, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        found, pts = cv2.findChessboardCorners(half, size, flags=flags)
        if found:
            pts = (pts.astype(np.float32) + 0.5) * 2.0 - 0.5  # half-resolution pixel centres -> full
        else:
            found, pts = cv2.findChessboardCornersSB(gray, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not found:
                return None
        grid = pts.reshape(self.spec.rows, self.spec.cols, 2)
        square_px = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
                        np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
        # The search window must stay inside the corner's own four squares.
        win = int(np.clip(0.35 * square_px, 2, 11))
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        pts = cv2.cornerSubPix(gray, pts.astype(np.float32), (win, win), (-1, -1), criteria)
        xy = _canonical_order(pts.reshape(-1, 2).astype(np.float64), self.spec.cols, self.spec.rows)
        return Corners(np.arange(len(xy)), xy)

    def _detect_charuco(self, gray: np.ndarray) -> Corners | None:
        corners, ids, _marker_corners, _marker_ids = self._charuco.detectBoard(gray)
        if ids is None or len(ids) < self.min_charuco_corners:
            return None
        return Corners(ids.ravel().astype(np.int64), corners.reshape(-1, 2).astype(np.float64))


def _canonical_order(xy: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Put the first corner at the image's top-left side so both eyes number a checkerboard the same way.

    A symmetric checkerboard can be reported starting from either end; the two eyes of a stereo pair see
    almost the same view, so ordering both by the same image-space rule makes their ids correspond.
    """
    grid = xy.reshape(rows, cols, 2)
    first, last = grid[0, 0], grid[-1, -1]
    if first[0] + first[1] > last[0] + last[1]:
        grid = grid[::-1, ::-1]
    return grid.reshape(-1, 2)
