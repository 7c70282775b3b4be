"""The simulated stereo rig, modelled on a ZED 2i, and its true calibration.

Conventions (shared by every coldpick part):
  - `*_cam_m` is the OpenCV camera frame of the LEFT eye (x right, y down, z forward), metres.
  - `R`, `T` are OpenCV's stereo extrinsics: a point in the right eye's frame is `R @ x_left + T`.
    A right eye 0.120 m to the right of the left one therefore has `T = (-0.120, 0, 0)`.
  - `T_world_cam` (4x4) maps left-camera coordinates to the gantry (world) frame: +X along the rail,
    +Y toward the stack, +Z up. The default camera sits at world (1.20, 0.00, 1.00) m looking along +Y,
    so its rotation columns are cam x -> +X, cam y -> -Z, cam z -> +Y.
  - Pixel coordinates follow OpenCV: the centre of pixel (u, v) is at (u, v).

With the default settings (identical intrinsics, no distortion, R = I) the rendered images are already
rectified, so `*_px` in the left image are left-rectified pixels too.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np

from sim.errors import SimError

EYES = ("left", "right")

# cam x -> world +X, cam y -> world -Z, cam z -> world +Y (camera looking horizontally along +Y).
R_WORLD_CAM_LEVEL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def rotation_xyz_deg(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    """Rotation matrix Rz @ Ry @ Rx for angles in degrees (3, 3)."""
    rx, ry, rz = np.radians([rx_deg, ry_deg, rz_deg])
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    r_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    r_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    r_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return r_z @ r_y @ r_x


def make_pose(rotation: np.ndarray, translation_m) -> np.ndarray:
    """A 4x4 rigid transform from a (3, 3) rotation and a (3,) translation in metres."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.asarray(translation_m, dtype=np.float64).reshape(3)
    return pose


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """The inverse of a 4x4 rigid transform."""
    inv = np.eye(4)
    inv[:3, :3] = pose[:3, :3].T
    inv[:3, 3] = -pose[:3, :3].T @ pose[:3, 3]
    return inv


def transform_points(pose: np.ndarray, xyz_m: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to points (N, 3) -> (N, 3)."""
    xyz_m = np.asarray(xyz_m, dtype=np.float64).reshape(-1, 3)
    return xyz_m @ pose[:3, :3].T + pose[:3, 3]


def camera_pose_world(
    position_world_m=(1.20, 0.00, 1.00), pitch_down_deg: float = 0.0, yaw_deg: float = 0.0, roll_deg: float = 0.0
) -> np.ndarray:
    """T_world_cam for a camera at a world position, looking along +Y, then pitched down / yawed / rolled.

    pitch_down_deg > 0 tilts the view toward the floor; yaw_deg > 0 turns it toward +X; roll about the view axis.
    """
    # Rotations expressed in the camera frame: pitch about cam x, yaw about cam y, roll about cam z.
    r_cam = rotation_xyz_deg(-pitch_down_deg, yaw_deg, roll_deg)
    return make_pose(R_WORLD_CAM_LEVEL @ r_cam, position_world_m)


def intrinsics(fx_px: float, fy_px: float, cx_px: float, cy_px: float) -> np.ndarray:
    """A 3x3 pinhole camera matrix."""
    return np.array([[fx_px, 0.0, cx_px], [0.0, fy_px, cy_px], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class StereoRig:
    """A calibrated stereo pair: per-eye intrinsics and distortion, the stereo extrinsics, and T_world_cam."""

    image_size: tuple[int, int]  # (width, height) px, both eyes
    K_left: np.ndarray  # (3, 3)
    D_left: np.ndarray  # (5,) OpenCV k1 k2 p1 p2 k3 (or longer, as OpenCV accepts)
    K_right: np.ndarray
    D_right: np.ndarray
    R: np.ndarray  # (3, 3) right-from-left rotation
    T: np.ndarray  # (3,) right-from-left translation, metres
    T_world_cam: np.ndarray = field(default_factory=lambda: camera_pose_world())  # (4, 4) left cam -> world

    def __post_init__(self):
        width, height = (int(v) for v in self.image_size)
        if width < 16 or height < 16:
            raise SimError(f"rig image_size must be at least 16x16 px, got {self.image_size}")
        object.__setattr__(self, "image_size", (width, height))
        for name in ("K_left", "K_right", "R"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (3, 3):
                raise SimError(f"rig {name} must be 3x3, got shape {value.shape}")
            object.__setattr__(self, name, value)
        for name in ("D_left", "D_right"):
            value = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if value.size not in (4, 5, 8, 12, 14):
                raise SimError(f"rig {name} must have 4, 5, 8, 12 or 14 coefficients, got {value.size}")
            object.__setattr__(self, name, value)
        T = np.asarray(self.T, dtype=np.float64).reshape(-1)
        if T.size != 3 or np.linalg.norm(T) < 1e-3:
            raise SimError(f"rig T must be a 3-vector with a baseline of at least 1 mm, got {self.T!r}")
        object.__setattr__(self, "T", T)
        pose = np.asarray(self.T_world_cam, dtype=np.float64)
        if pose.shape != (4, 4):
            raise SimError(f"rig T_world_cam must be 4x4, got shape {pose.shape}")
        object.__setattr__(self, "T_world_cam", pose)
        for name, rot in (("R", self.R), ("T_world_cam rotation", pose[:3, :3])):
            if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
                raise SimError(f"rig {name} is not a proper rotation matrix")

    @classmethod
    def zed2i(
        cls,
        width: int = 1280,
        height: int = 720,
        fx_px: float | None = None,
        fy_px: float | None = None,
        cx_px: float | None = None,
        cy_px: float | None = None,
        baseline_m: float = 0.120,
        D_left=None,
        D_right=None,
        K_right: np.ndarray | None = None,
        R: np.ndarray | None = None,
        T_world_cam: np.ndarray | None = None,
    ) -> "StereoRig":
        """The default rig: a ZED 2i at HD (4 mm lens), ideal and rectified unless told otherwise.

        fx defaults to 700 px at 1280 wide and scales with the width. The right eye copies the left
        intrinsics unless K_right is given.
        """
        fx = 700.0 * width / 1280.0 if fx_px is None else fx_px
        fy = fx if fy_px is None else fy_px
        cx = (width - 1) / 2.0 if cx_px is None else cx_px
        cy = (height - 1) / 2.0 if cy_px is None else cy_px
        K = intrinsics(fx, fy, cx, cy)
        zeros = np.zeros(5)
        return cls(
            image_size=(width, height),
            K_left=K,
            D_left=zeros if D_left is None else D_left,
            K_right=K.copy() if K_right is None else K_right,
            D_right=zeros if D_right is None else D_right,
            R=np.eye(3) if R is None else R,
            T=np.array([-baseline_m, 0.0, 0.0]),
            T_world_cam=camera_pose_world() if T_world_cam is None else T_world_cam,
        )

    # --- geometry --------------------------------------------------------------------------------

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    @property
    def baseline_m(self) -> float:
        """Distance between the eyes' optical centres, metres."""
        return float(np.linalg.norm(self.T))

    @property
    def focal_px(self) -> float:
        """The left eye's horizontal focal length, px."""
        return float(self.K_left[0, 0])

    @property
    def is_rectified(self) -> bool:
        """True when the raw images are already rectified (no distortion, R = I, same K, pure x baseline)."""
        return bool(
            not np.any(self.D_left)
            and not np.any(self.D_right)
            and np.allclose(self.R, np.eye(3))
            and np.allclose(self.K_left, self.K_right)
            and abs(self.T[1]) < 1e-12
            and abs(self.T[2]) < 1e-12
        )

    def K(self, eye: str = "left") -> np.ndarray:
        return self.K_left if _check_eye(eye) == "left" else self.K_right

    def D(self, eye: str = "left") -> np.ndarray:
        return self.D_left if _check_eye(eye) == "left" else self.D_right

    @functools.cached_property
    def T_right_left(self) -> np.ndarray:
        """4x4 transform from the left camera frame to the right camera frame."""
        return make_pose(self.R, self.T)

    def T_world_eye(self, eye: str = "left") -> np.ndarray:
        """4x4 transform from an eye's camera frame to the world frame."""
        if _check_eye(eye) == "left":
            return self.T_world_cam
        return self.T_world_cam @ invert_pose(self.T_right_left)

    def T_eye_world(self, eye: str = "left") -> np.ndarray:
        """4x4 transform from the world frame to an eye's camera frame."""
        return invert_pose(self.T_world_eye(eye))

    def world_to_cam(self, xyz_world_m: np.ndarray, eye: str = "left") -> np.ndarray:
        """World points (N, 3) m -> that eye's camera frame (N, 3) m."""
        return transform_points(self.T_eye_world(eye), xyz_world_m)

    def cam_to_world(self, xyz_cam_m: np.ndarray, eye: str = "left") -> np.ndarray:
        """An eye's camera-frame points (N, 3) m -> world (N, 3) m."""
        return transform_points(self.T_world_eye(eye), xyz_cam_m)

    def left_to_right(self, xyz_cam_m: np.ndarray) -> np.ndarray:
        """Left camera-frame points (N, 3) m -> right camera frame (N, 3) m."""
        return transform_points(self.T_right_left, xyz_cam_m)

    def project(self, xyz_eye_m: np.ndarray, eye: str = "left", distort: bool = True) -> np.ndarray:
        """Points in an eye's own camera frame (N, 3) m -> that eye's pixels (N, 2), with its distortion.

        Points must be in front of the camera (z > 0); distort=False gives the ideal pinhole projection.
        """
        xyz = np.asarray(xyz_eye_m, dtype=np.float64).reshape(-1, 3)
        if xyz.size == 0:
            return np.zeros((0, 2))
        D = self.D(eye) if distort else np.zeros(5)
        if not np.any(D):
            uvw = xyz @ self.K(eye).T
            return uvw[:, :2] / uvw[:, 2:3]
        px, _ = cv2.projectPoints(xyz.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K(eye), D)
        return px.reshape(-1, 2)

    def project_world(self, xyz_world_m: np.ndarray, eye: str = "left", distort: bool = True) -> np.ndarray:
        """World points (N, 3) m -> an eye's pixels (N, 2)."""
        return self.project(self.world_to_cam(xyz_world_m, eye), eye, distort)

    def disparity_px(self, z_cam_m) -> np.ndarray:
        """Ideal rectified disparity f*B/z for left-camera depths z (m)."""
        return self.focal_px * self.baseline_m / np.asarray(z_cam_m, dtype=np.float64)

    def backproject(self, u_px, v_px, z_cam_m, eye: str = "left") -> np.ndarray:
        """Ideal (undistorted) pixels and depths -> camera-frame points (N, 3) m."""
        u = np.asarray(u_px, dtype=np.float64).reshape(-1)
        v = np.asarray(v_px, dtype=np.float64).reshape(-1)
        z = np.asarray(z_cam_m, dtype=np.float64).reshape(-1)
        K = self.K(eye)
        x = (u - K[0, 2]) / K[0, 0] * z
        y = (v - K[1, 2]) / K[1, 1] * z
        return np.stack([x, y, z], axis=1)

    def distortion_maps(self, eye: str = "left") -> tuple[np.ndarray, np.ndarray] | None:
        """cv2.remap maps that turn an ideal pinhole render into the eye's distorted image, or None.

        For every distorted output pixel the maps hold where that ray lands in the ideal image (same K).
        """
        return self._distortion_maps[0 if _check_eye(eye) == "left" else 1]

    def ideal_canvas(self, eye: str = "left") -> tuple[int, int, int, int]:
        """(pad_left, pad_top, width, height) px: the ideal pinhole image a distorted eye is resampled from.

        Barrel distortion shows more than the ideal image of the same K holds, so the ideal render must
        reach past the frame by this much; a rig without distortion gives (0, 0, width, height).
        """
        return self._canvases[0 if _check_eye(eye) == "left" else 1][0]

    def canvas_maps(self, eye: str = "left") -> tuple[np.ndarray, np.ndarray] | None:
        """distortion_maps(eye) in the coordinates of ideal_canvas(eye) (shifted by its pads), or None."""
        return self._canvases[0 if _check_eye(eye) == "left" else 1][1]

    @functools.cached_property
    def _canvases(self):
        out = []
        for maps in self._distortion_maps:
            if maps is None:
                out.append(((0, 0, self.width, self.height), None))
                continue
            # One pixel beyond the furthest sample keeps bilinear lookups off the canvas border.
            left = max(0, int(np.ceil(-float(maps[0].min()))) + 1)
            top = max(0, int(np.ceil(-float(maps[1].min()))) + 1)
            right = max(0, int(np.ceil(float(maps[0].max()) - (self.width - 1))) + 1)
            bottom = max(0, int(np.ceil(float(maps[1].max()) - (self.height - 1))) + 1)
            canvas = (left, top, self.width + left + right, self.height + top + bottom)
            out.append((canvas, (maps[0] + np.float32(left), maps[1] + np.float32(top))))
        return tuple(out)

    @functools.cached_property
    def _distortion_maps(self):
        maps = []
        for eye in EYES:
            D = self.D(eye)
            if not np.any(D):
                maps.append(None)
                continue
            u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
            pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
            ideal = cv2.undistortPoints(pts, self.K(eye), D, P=self.K(eye)).reshape(self.height, self.width, 2)
            maps.append((ideal[..., 0].astype(np.float32), ideal[..., 1].astype(np.float32)))
        return tuple(maps)

    # --- the truth, for the calibration helper ---------------------------------------------------

    def true_calibration(self) -> dict:
        """The rig's exact calibration as plain arrays (what a perfect calibration would recover).

        Keys: K_left, D_left, K_right, D_right (float64 arrays), R (3, 3), T (3,) metres,
        image_size (width, height), T_world_cam (4, 4), baseline_m.
        """
        return {
            "K_left": self.K_left.copy(),
            "D_left": self.D_left.copy(),
            "K_right": self.K_right.copy(),
            "D_right": self.D_right.copy(),
            "R": self.R.copy(),
            "T": self.T.copy(),
            "image_size": tuple(self.image_size),
            "T_world_cam": self.T_world_cam.copy(),
            "baseline_m": self.baseline_m,
        }


def _check_eye(eye: str) -> str:
    if eye not in EYES:
        raise SimError(f"eye must be 'left' or 'right', got {eye!r}")
    return eye
