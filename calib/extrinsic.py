"""The camera-to-gantry extrinsic `T_world_cam` from a board held at known gantry poses (solvePnP).

The board is clamped to the gantry tool, so its pose in the world is the tool position the MCU reports
(a Cartesian gantry does not rotate) times a fixed mount: T_world_board = Trans(tool_world_m) @ T_tool_board.
We give the board's ORIGIN in world metres per view and one board orientation for all views. The default
orientation faces the camera on the default mount: board x -> world +X, board y (rows, down) -> world -Z,
board z (into the board) -> world +Y.

Several views at different gantry positions are solved as ONE PnP problem over all their corners in world
coordinates: the points are then not coplanar, which pins down the camera's position far better than a
single flat board does.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.board import BoardDetector, BoardSpec
from calib.calibfile import Calibration
from calib.errors import CalibrationError

# Board axes expressed in the world frame for a board facing a camera that looks along +Y.
R_WORLD_BOARD_FACING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def rotation_deg(rx: float, ry: float, rz: float) -> np.ndarray:
    """Rz @ Ry @ Rx from angles in degrees, about the world axes (3, 3)."""
    a, b, c = np.radians([rx, ry, rz])
    r_x = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    r_y = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    r_z = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return r_z @ r_y @ r_x


def board_pose_world(origin_world_m, rot_world_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """T_world_board (4, 4): the board origin at origin_world_m, the facing orientation turned by rot_world_deg."""
    T = np.eye(4)
    T[:3, :3] = rotation_deg(*rot_world_deg) @ R_WORLD_BOARD_FACING
    T[:3, 3] = np.asarray(origin_world_m, np.float64).reshape(3)
    return T


@dataclass(frozen=True)
class ExtrinsicResult:
    """The solved transform and how well it fits."""

    T_world_cam: np.ndarray  # (4, 4) left raw camera -> world
    rms_px: float  # reprojection RMS over every corner of every view
    n_views: int
    n_points: int

    @property
    def camera_world_m(self) -> np.ndarray:
        """The left camera's optical centre in the world frame (3,) m."""
        return self.T_world_cam[:3, 3]


def solve_extrinsic(cal: Calibration, views, spec: BoardSpec) -> ExtrinsicResult:
    """T_world_cam from [(name, left BGR image (raw, unrectified), T_world_board (4, 4))] views."""
    detector = BoardDetector(spec)
    obj_world, img = [], []
    for name, left, T_world_board in views:
        cal.check_image_size(left.shape[1], left.shape[0], what=f"extrinsic view {name}")
        corners = detector.detect(left)
        if corners is None:
            raise CalibrationError(f"extrinsic view {name}: the board ({spec.describe()}) was not found in the "
                                   "left image; check --board/--square/--kind and that the whole board is visible")
        pts_board = spec.object_points[corners.ids]
        T = np.asarray(T_world_board, np.float64)
        obj_world.append(pts_board @ T[:3, :3].T + T[:3, 3])
        img.append(corners.xy_px)
    if not obj_world:
        raise CalibrationError("extrinsic calibration needs at least one view of the board")
    obj = np.concatenate(obj_world).astype(np.float64)
    uv = np.concatenate(img).astype(np.float64)
    # World coordinates are far from the origin; solve around their centroid for a well-conditioned start.
    centre = obj.mean(axis=0)
    flag = cv2.SOLVEPNP_IPPE if len(obj_world) == 1 else cv2.SOLVEPNP_SQPNP
    ok, rvec, tvec = cv2.solvePnP(obj - centre, uv, cal.K1, cal.D1, flags=flag)
    if not ok:
        raise CalibrationError("solvePnP failed on the extrinsic views (degenerate board geometry?)")
    rvec, tvec = cv2.solvePnPRefineLM(obj - centre, uv, cal.K1, cal.D1, rvec, tvec)
    proj, _ = cv2.projectPoints(obj - centre, rvec, tvec, cal.K1, cal.D1)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - uv) ** 2, axis=1))))
    R_cam_c, _ = cv2.Rodrigues(rvec)
    T_cam_world = np.eye(4)
    T_cam_world[:3, :3] = R_cam_c
    T_cam_world[:3, 3] = tvec.ravel() - R_cam_c @ centre
    T_world_cam = np.linalg.inv(T_cam_world)
    T_world_cam[3] = (0.0, 0.0, 0.0, 1.0)
    return ExtrinsicResult(T_world_cam, rms, len(obj_world), len(obj))
