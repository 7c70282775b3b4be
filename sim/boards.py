"""Calibration targets seen by the simulated rig: checkerboard and ChArUco image PAIRS with the true pose.

Board frames follow OpenCV, so that `cv2.solvePnP(board.object_points_m(), corners, K, D)` recovers the
returned pose exactly: x along the board's columns, y along its rows, z into the board (a board facing the
camera squarely has R_cam_board = I).
  - Checkerboard: the origin is the first inner corner; inner corner (i, j) is at (i, j) * square_m,
    ordered row by row (x fastest), as cv2.findChessboardCorners reports them for an upright board.
  - ChArUco: OpenCV's CharucoBoard frame, the origin at the outer corner of the square grid.

Rendering is supersampled (2x, area-downsampled) so that corners land where the geometry says, to a few
hundredths of a pixel; distortion is applied afterwards with the rig's own maps.

    rig = StereoRig.zed2i()
    board = Checkerboard(cols=9, rows=6, square_m=0.06)
    views = [render_board_pair(rig, board, T) for T in calibration_poses(rig, board, n=15, seed=1)]
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from sim.errors import SimError
from sim.planar import supersample_K, texture_homography
from sim.rig import EYES, StereoRig, make_pose, rotation_xyz_deg, transform_points

SUPERSAMPLE = 2


@dataclass(frozen=True)
class Checkerboard:
    """A printed checkerboard: `cols` x `rows` INNER corners (OpenCV's patternSize), white margin around it."""

    cols: int = 9
    rows: int = 6
    square_m: float = 0.06
    margin_squares: float = 1.0  # white border, in squares: detectors need a quiet zone

    def __post_init__(self):
        if self.cols < 2 or self.rows < 2 or self.square_m <= 0:
            raise SimError(f"checkerboard needs >= 2x2 inner corners and square_m > 0, got {self}")

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows) inner corners, as cv2.findChessboardCorners wants it."""
        return (self.cols, self.rows)

    def object_points_m(self) -> np.ndarray:
        """Inner corners in the board frame (N, 3) m, row by row."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], axis=1) * self.square_m

    def extent_m(self) -> tuple[float, float, float, float]:
        """The printed sheet (x_min, y_min, x_max, y_max) in the board frame, metres."""
        edge = (1.0 + self.margin_squares) * self.square_m
        return (-edge, -edge, (self.cols - 1) * self.square_m + edge, (self.rows - 1) * self.square_m + edge)

    def texture(self, px_per_square: int) -> tuple[np.ndarray, float, tuple[float, float]]:
        """The sheet as a gray raster, its texel size (m) and the plane position of its top-left edge."""
        margin_px = int(round(self.margin_squares * px_per_square))
        squares_x, squares_y = self.cols + 1, self.rows + 1
        cells = (np.add.outer(np.arange(squares_y), np.arange(squares_x)) % 2 == 0).astype(np.uint8)
        pattern = np.kron(1 - cells, np.ones((px_per_square, px_per_square), np.uint8)) * 255
        sheet = cv2.copyMakeBorder(pattern, margin_px, margin_px, margin_px, margin_px, cv2.BORDER_CONSTANT, value=255)
        texel_m = self.square_m / px_per_square
        edge_m = -self.square_m - margin_px * texel_m
        return sheet, texel_m, (edge_m, edge_m)


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board (OpenCV 5 cv2.aruco API): squares_x x squares_y squares, ArUco markers in the white ones."""

    squares_x: int = 8
    squares_y: int = 6
    square_m: float = 0.06
    marker_m: float = 0.045
    dictionary: str = "DICT_5X5_100"
    margin_squares: float = 0.5

    def __post_init__(self):
        if self.squares_x < 3 or self.squares_y < 3 or not 0 < self.marker_m < self.square_m:
            raise SimError(f"charuco board needs >= 3x3 squares and 0 < marker_m < square_m, got {self}")
        if not hasattr(cv2.aruco, self.dictionary):
            raise SimError(f"unknown ArUco dictionary {self.dictionary!r} (expected e.g. 'DICT_5X5_100')")

    @functools.cached_property
    def cv_board(self) -> "cv2.aruco.CharucoBoard":
        """The matching cv2.aruco.CharucoBoard, for detection."""
        aruco_dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, aruco_dict)

    def object_points_m(self) -> np.ndarray:
        """ChArUco inner corners in the board frame (N, 3) m, in OpenCV's corner-id order."""
        return np.asarray(self.cv_board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def extent_m(self) -> tuple[float, float, float, float]:
        edge = self.margin_squares * self.square_m
        return (-edge, -edge, self.squares_x * self.square_m + edge, self.squares_y * self.square_m + edge)

    def texture(self, px_per_square: int) -> tuple[np.ndarray, float, tuple[float, float]]:
        margin_px = int(round(self.margin_squares * px_per_square))
        size = (self.squares_x * px_per_square + 2 * margin_px, self.squares_y * px_per_square + 2 * margin_px)
        sheet = self.cv_board.generateImage(size, marginSize=margin_px, borderBits=1)
        texel_m = self.square_m / px_per_square
        return sheet, texel_m, (-margin_px * texel_m, -margin_px * texel_m)


Board = Checkerboard | CharucoBoard


@dataclass(frozen=True, eq=False)
class BoardView:
    """One rendered stereo pair of a board, with the truth."""

    left: np.ndarray  # (H, W, 3) uint8 BGR
    right: np.ndarray  # (H, W, 3) uint8 BGR
    T_cam_board: np.ndarray  # (4, 4) board -> left camera
    T_world_board: np.ndarray  # (4, 4) board -> world
    corners_left_px: np.ndarray  # (N, 2) true projections of board.object_points_m(), with distortion
    corners_right_px: np.ndarray
    visible_left: np.ndarray  # (N,) bool, corner at least 2 px inside the image
    visible_right: np.ndarray

    @property
    def fully_visible(self) -> bool:
        return bool(self.visible_left.all() and self.visible_right.all())


def render_board_pair(
    rig: StereoRig,
    board: Board,
    T_cam_board: np.ndarray | None = None,
    *,
    T_world_board: np.ndarray | None = None,
    noise_sigma: float = 0.0,
    blur_sigma_px: float = 0.0,
    gain: float = 1.0,
    seed: int = 0,
) -> BoardView:
    """Render a board at a pose (give exactly one of T_cam_board, T_world_board) in both eyes.

    noise_sigma is Gaussian sensor noise in grey levels, blur_sigma_px a Gaussian defocus, gain scales the
    light (0.3 = a dim cold store). The same arguments give identical images.
    """
    if (T_cam_board is None) == (T_world_board is None):
        raise SimError("render_board_pair needs exactly one of T_cam_board and T_world_board")
    if T_cam_board is None:
        T_cam_board = rig.T_eye_world("left") @ np.asarray(T_world_board, dtype=np.float64)
    T_cam_board = np.asarray(T_cam_board, dtype=np.float64)
    if T_cam_board.shape != (4, 4):
        raise SimError(f"board pose must be 4x4, got shape {T_cam_board.shape}")
    rng = np.random.default_rng(seed)
    images, corners, visible = [], [], []
    for eye in EYES:
        T_eye_board = T_cam_board if eye == "left" else rig.T_right_left @ T_cam_board
        _check_in_front(board, T_eye_board, eye)
        image = _render_eye(rig, board, T_eye_board, eye, rng)
        image = _camera_effects(image, noise_sigma, blur_sigma_px, gain, rng)
        images.append(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
        pts = rig.project(transform_points(T_eye_board, board.object_points_m()), eye)
        corners.append(pts)
        visible.append(_inside(pts, rig.image_size, margin_px=2.0))
    return BoardView(
        left=images[0],
        right=images[1],
        T_cam_board=T_cam_board,
        T_world_board=rig.T_world_cam @ T_cam_board,
        corners_left_px=corners[0],
        corners_right_px=corners[1],
        visible_left=visible[0],
        visible_right=visible[1],
    )


def board_pose(
    board: Board, distance_m: float, tilt_x_deg=0.0, tilt_y_deg=0.0, roll_deg=0.0, offset_cam_m=(0.0, 0.0)
) -> np.ndarray:
    """T_cam_board: the board's centre at (offset, distance) in the left camera frame, tilted about its centre."""
    x_min, y_min, x_max, y_max = board.extent_m()
    centre_board = np.array([(x_min + x_max) / 2, (y_min + y_max) / 2, 0.0])
    rotation = rotation_xyz_deg(tilt_x_deg, tilt_y_deg, roll_deg)
    position = np.array([offset_cam_m[0], offset_cam_m[1], distance_m])
    return make_pose(rotation, position - rotation @ centre_board)


def calibration_poses(
    rig: StereoRig, board: Board, n: int = 15, seed: int = 0, distance_m=(0.8, 2.0), max_tilt_deg: float = 35.0
) -> list[np.ndarray]:
    """n varied board poses (T_cam_board) whose every corner is visible in both eyes: a calibration session."""
    if n < 1:
        raise SimError(f"calibration_poses needs n >= 1, got {n}")
    rng = np.random.default_rng(seed)
    poses: list[np.ndarray] = []
    for _ in range(200 * n):
        if len(poses) == n:
            break
        z = rng.uniform(*distance_m)
        half_w = 0.5 * rig.width / rig.focal_px * z
        half_h = 0.5 * rig.height / rig.K_left[1, 1] * z
        pose = board_pose(
            board,
            z,
            tilt_x_deg=rng.uniform(-max_tilt_deg, max_tilt_deg),
            tilt_y_deg=rng.uniform(-max_tilt_deg, max_tilt_deg),
            roll_deg=rng.uniform(-20.0, 20.0),
            offset_cam_m=(rng.uniform(-0.6, 0.6) * half_w, rng.uniform(-0.6, 0.6) * half_h),
        )
        if _all_corners_visible(rig, board, pose, margin_px=15.0):
            poses.append(pose)
    if len(poses) < n:
        raise SimError(f"only {len(poses)} of {n} board poses fit the image at {distance_m} m; use a smaller board")
    return poses


def _all_corners_visible(rig: StereoRig, board: Board, T_cam_board: np.ndarray, margin_px: float) -> bool:
    sheet = _sheet_corners(board)
    for eye in EYES:
        T_eye_board = T_cam_board if eye == "left" else rig.T_right_left @ T_cam_board
        xyz = transform_points(T_eye_board, sheet)
        if np.any(xyz[:, 2] < 0.1) or not _inside(rig.project(xyz, eye), rig.image_size, margin_px).all():
            return False
    return True


def _sheet_corners(board: Board) -> np.ndarray:
    """The printed sheet's four corners in the board frame (4, 3) m."""
    x_min, y_min, x_max, y_max = board.extent_m()
    return np.array([[x_min, y_min, 0], [x_max, y_min, 0], [x_max, y_max, 0], [x_min, y_max, 0]], dtype=np.float64)


def _inside(pts_px: np.ndarray, image_size, margin_px: float) -> np.ndarray:
    w, h = image_size
    return (
        (pts_px[:, 0] >= margin_px - 0.5)
        & (pts_px[:, 0] <= w - 0.5 - margin_px)
        & (pts_px[:, 1] >= margin_px - 0.5)
        & (pts_px[:, 1] <= h - 0.5 - margin_px)
    )


def _check_in_front(board: Board, T_eye_board: np.ndarray, eye: str) -> None:
    sheet = _sheet_corners(board)
    z = transform_points(T_eye_board, sheet)[:, 2]
    if np.any(z < 0.05):
        raise SimError(f"board is behind or too close to the {eye} camera (nearest corner z = {z.min():.3f} m)")


def _render_eye(rig: StereoRig, board: Board, T_eye_board: np.ndarray, eye: str, rng) -> np.ndarray:
    """The board over a dim wall, ideal pinhole at 2x, area-downsampled, then distorted (H, W) uint8."""
    pad_left, pad_top, canvas_w, canvas_h = rig.ideal_canvas(eye)  # a distorted eye sees past the ideal frame
    K_canvas = rig.K(eye).copy()
    K_canvas[:2, 2] += (pad_left, pad_top)
    K_ss = supersample_K(K_canvas, SUPERSAMPLE)
    # Texel density: at least one texel per supersampled pixel at the board's nearest point.
    sheet = _sheet_corners(board)
    z_min = transform_points(T_eye_board, sheet)[:, 2].min()
    px_per_square = int(np.clip(np.ceil(1.2 * K_ss[0, 0] * board.square_m / z_min), 8, 400))
    sheet_img, texel_m, origin_m = board.texture(px_per_square)
    H = texture_homography(K_ss, T_eye_board, texel_m, origin_m)
    size_ss = (canvas_w * SUPERSAMPLE, canvas_h * SUPERSAMPLE)
    # Paper is not pure white under cold-store lighting: print at 30..225 grey.
    paper = cv2.convertScaleAbs(sheet_img, alpha=195.0 / 255.0, beta=30.0)
    warped = cv2.warpPerspective(paper, H, size_ss, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    coverage = cv2.warpPerspective(
        np.full(sheet_img.shape, 255, np.uint8), H, size_ss, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )
    wall = _wall(size_ss, rng)
    alpha = coverage.astype(np.float32) / 255.0
    image_ss = wall * (1.0 - alpha) + warped.astype(np.float32) * alpha
    image = cv2.resize(image_ss, (canvas_w, canvas_h), interpolation=cv2.INTER_AREA)
    maps = rig.canvas_maps(eye)
    if maps is not None:
        image = cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.clip(image + 0.5, 0, 255).astype(np.uint8)


def _wall(size, rng) -> np.ndarray:
    """A smooth, dim, uneven background (H, W) float32 grey levels."""
    w, h = size
    coarse = rng.normal(0.0, 1.0, (9, 16)).astype(np.float32)
    mottled = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    ramp = np.linspace(-1.0, 1.0, w, dtype=np.float32)[None, :] * rng.uniform(-12, 12)
    return np.clip(95.0 + 10.0 * mottled + ramp, 20, 200).astype(np.float32)


def _camera_effects(image: np.ndarray, noise_sigma: float, blur_sigma_px: float, gain: float, rng) -> np.ndarray:
    if gain <= 0 or noise_sigma < 0 or blur_sigma_px < 0:
        raise SimError(f"board effects need gain > 0, noise_sigma >= 0, blur_sigma_px >= 0; got {gain}, "
                       f"{noise_sigma}, {blur_sigma_px}")
    if blur_sigma_px == 0 and noise_sigma == 0 and gain == 1.0:
        return image
    out = image.astype(np.float32) * gain
    if blur_sigma_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        out += rng.normal(0.0, noise_sigma, out.shape).astype(np.float32)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


__all__ = [
    "Board",
    "BoardView",
    "CharucoBoard",
    "Checkerboard",
    "board_pose",
    "calibration_poses",
    "render_board_pair",
]
