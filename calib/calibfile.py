"""The versioned calibration file: one JSON document per stereo rig, validated on load.

Frames: `K1 D1` is the left eye, `K2 D2` the right. `R, T_m` map a point from the left camera frame to the
right one (OpenCV's stereoCalibrate convention: X_right = R @ X_left + T_m, metres). The rectification
(R1 R2 P1 P2 Q) is OpenCV's stereoRectify output. `T_world_cam` (4x4, metres) maps a point in the LEFT RAW
camera frame (the physical left camera, OpenCV axes) into the gantry world frame; a point reprojected with Q
is in the left RECTIFIED frame and goes to the raw frame through R1^T first (`Calibration.rect_to_cam`).

Example, as written by `coldpick calib from-sim`:

    {"format": "coldpick-calibration", "version": 1, "created_utc": "2026-12-13T07:00:00Z",
     "source": "sim rig ...", "image_size": {"width": 1280, "height": 720},
     "left": {"K": [[700, 0, 640], ...], "dist": [0, 0, 0, 0, 0]}, "right": {...},
     "stereo": {"R": [[1, 0, 0], ...], "T_m": [-0.12, 0, 0]},
     "rectification": {"alpha": 0.0, "R1": ..., "R2": ..., "P1": ..., "P2": ..., "Q": ...},
     "T_world_cam": [[1, 0, 0, 1.2], [0, 0, 1, 0], [0, -1, 0, 1.0], [0, 0, 0, 1]],
     "quality": {"rms_px": 0.12, "epipolar_mean_px": 0.05, ...}}
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from calib.errors import CalibrationError
from calib.rectification import FULL_FRAME, Rectification, choose_alpha
from edge_runtime.errors import read_text

FORMAT = "coldpick-calibration"
VERSION = 1
SUPPORTED_VERSIONS = (1,)
# The synthetic rig's exact calibration, shipped with the package: the loop's default (`coldpick calib from-sim`).
DEFAULT_SIM_CALIB = Path(__file__).with_name("default_sim_calib.json")
# Distortion vectors OpenCV accepts: plumb-bob (4, 5), rational (8), thin prism (12), tilted (14).
DIST_LENGTHS = (4, 5, 8, 12, 14)


def default_T_world_cam() -> np.ndarray:
    """The default mount: camera at world (1.20, 0.00, 1.00) m looking along +Y (cam x->+X, y->-Z, z->+Y)."""
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = (1.20, 0.00, 1.00)
    return T


@dataclass(frozen=True)
class Calibration:
    """Everything the runtime needs from a stereo rig; see the module docstring for frames and units."""

    image_size: tuple[int, int]  # (width, height) px, per eye
    K1: np.ndarray  # (3, 3) left intrinsics
    D1: np.ndarray  # (N,) left distortion, OpenCV order k1 k2 p1 p2 [k3 ...]
    K2: np.ndarray  # (3, 3) right intrinsics
    D2: np.ndarray  # (N,) right distortion
    R: np.ndarray  # (3, 3) left -> right rotation
    T_m: np.ndarray  # (3,) left -> right translation, metres
    rect: Rectification
    T_world_cam: np.ndarray = field(default_factory=default_T_world_cam)  # (4, 4) left raw camera -> world
    quality: dict[str, Any] = field(default_factory=dict)  # rms_px, epipolar_*_px, per_pair, ...
    source: str = ""
    created_utc: str = ""
    version: int = VERSION

    @classmethod
    def from_stereo(cls, image_size, K1, D1, K2, D2, R, T_m, *, T_world_cam=None, quality=None,
                    source: str = "", roi_frac=FULL_FRAME) -> "Calibration":
        """Build a calibration from stereo intrinsics/extrinsics, choosing the rectification alpha."""
        size = (int(image_size[0]), int(image_size[1]))
        rect, bad = choose_alpha(K1, D1, K2, D2, R, T_m, size, roi_frac)
        q = dict(quality or {})
        q["rectify_invalid_fraction"] = bad
        return cls(
            image_size=size, K1=np.asarray(K1, np.float64), D1=np.asarray(D1, np.float64).ravel(),
            K2=np.asarray(K2, np.float64), D2=np.asarray(D2, np.float64).ravel(), R=np.asarray(R, np.float64),
            T_m=np.asarray(T_m, np.float64).ravel(), rect=rect,
            T_world_cam=default_T_world_cam() if T_world_cam is None else np.asarray(T_world_cam, np.float64),
            quality=q, source=source, created_utc=_utc_now(),
        )

    def with_extrinsic(self, T_world_cam: np.ndarray, quality_extra: dict | None = None) -> "Calibration":
        """The same rig with a new camera-to-world transform (and extra quality entries)."""
        q = dict(self.quality)
        q.update(quality_extra or {})
        return dataclasses.replace(self, T_world_cam=np.asarray(T_world_cam, np.float64), quality=q,
                                   created_utc=_utc_now())

    @property
    def baseline_m(self) -> float:
        """Distance between the two optical centres, metres."""
        return float(np.linalg.norm(self.T_m))

    @property
    def rect_to_cam(self) -> np.ndarray:
        """(3, 3) rotation from the left rectified frame to the left raw camera frame (R1^T)."""
        return self.rect.R1.T

    def check_image_size(self, width: int, height: int, what: str = "images") -> None:
        """Refuse images whose size is not the calibrated one."""
        if (int(width), int(height)) != self.image_size:
            w, h = self.image_size
            raise CalibrationError(
                f"calibration {self.source or ''} is for {w}x{h} images, but the {what} are {width}x{height}; "
                f"recalibrate at this resolution or set the camera to {w}x{h}"
            )

    def to_json_dict(self) -> dict[str, Any]:
        """The JSON document (plain lists and floats)."""
        w, h = self.image_size
        return {
            "format": FORMAT,
            "version": self.version,
            "created_utc": self.created_utc or _utc_now(),
            "source": self.source,
            "image_size": {"width": w, "height": h},
            "left": {"K": _lst(self.K1), "dist": _lst(self.D1)},
            "right": {"K": _lst(self.K2), "dist": _lst(self.D2)},
            "stereo": {"R": _lst(self.R), "T_m": _lst(self.T_m)},
            "rectification": {"alpha": self.rect.alpha, "R1": _lst(self.rect.R1), "R2": _lst(self.rect.R2),
                              "P1": _lst(self.rect.P1), "P2": _lst(self.rect.P2), "Q": _lst(self.rect.Q)},
            "T_world_cam": _lst(self.T_world_cam),
            "quality": _jsonable(self.quality),
        }

    def save(self, path: str | Path) -> Path:
        """Write the JSON atomically (temp file + rename), so a crash never leaves half a calibration."""
        path = Path(path)
        if path.parent and not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(_dumps(self.to_json_dict()) + "\n")
        os.replace(tmp, path)
        return path


def load(path: str | Path, expect_image_size: tuple[int, int] | None = None) -> Calibration:
    """Read and validate a calibration file; refuse a wrong image size, a missing key, or an unknown version."""
    path = Path(path)
    text = read_text(path, "calibration file", CalibrationError)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}: not valid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})") from None
    cal = from_json_dict(doc, where=str(path))
    if expect_image_size is not None:
        cal.check_image_size(*expect_image_size, what="images")
    return cal


def load_or_default(path: str | Path | None, expect_image_size: tuple[int, int] | None = None) -> Calibration:
    """load(path), or the shipped synthetic-rig calibration when path is empty or None."""
    return load(path if path else DEFAULT_SIM_CALIB, expect_image_size)


def from_json_dict(doc: Any, where: str = "calibration") -> Calibration:
    """Validate a parsed JSON document and build the Calibration; errors name the key and what was expected."""
    r = _Reader(doc, where)
    if not isinstance(doc, dict):
        raise CalibrationError(f"{where}: expected a JSON object at the top level, got {type(doc).__name__}")
    fmt = doc.get("format")
    if fmt != FORMAT:
        raise CalibrationError(f"{where}: key 'format' is {fmt!r}, expected {FORMAT!r}; is this a calibration file?")
    version = r.get("version")
    if not isinstance(version, int) or version not in SUPPORTED_VERSIONS:
        raise CalibrationError(
            f"{where}: unknown calibration format version {version!r}; this coldpick reads version(s) "
            f"{', '.join(map(str, SUPPORTED_VERSIONS))}"
        )
    width = r.integer("image_size.width", 16, 16384)
    height = r.integer("image_size.height", 16, 16384)
    K1 = r.intrinsics("left.K")
    D1 = r.dist("left.dist")
    K2 = r.intrinsics("right.K")
    D2 = r.dist("right.dist")
    R = r.rotation("stereo.R")
    T_m = r.matrix("stereo.T_m", (3,))
    if not 0.001 < float(np.linalg.norm(T_m)) < 10.0:
        raise CalibrationError(f"{where}: key 'stereo.T_m' gives a baseline of {np.linalg.norm(T_m):.4g} m; "
                               "expected 0.001-10 m (is it in millimetres?)")
    rect = Rectification(
        R1=r.rotation("rectification.R1"), R2=r.rotation("rectification.R2"),
        P1=r.matrix("rectification.P1", (3, 4)), P2=r.matrix("rectification.P2", (3, 4)),
        Q=r.matrix("rectification.Q", (4, 4)), alpha=r.number("rectification.alpha", 0.0, 1.0),
    )
    T_world_cam = r.matrix("T_world_cam", (4, 4))
    if not np.allclose(T_world_cam[3], (0, 0, 0, 1), atol=1e-9):
        raise CalibrationError(f"{where}: key 'T_world_cam' last row must be [0, 0, 0, 1], got {T_world_cam[3].tolist()}")
    _check_rotation(T_world_cam[:3, :3], "T_world_cam", where)
    quality = doc.get("quality", {})
    if not isinstance(quality, dict):
        raise CalibrationError(f"{where}: key 'quality' must be an object, got {type(quality).__name__}")
    return Calibration(
        image_size=(width, height), K1=K1, D1=D1, K2=K2, D2=D2, R=R, T_m=T_m, rect=rect,
        T_world_cam=T_world_cam, quality=quality, source=str(doc.get("source", "")),
        created_utc=str(r.get("created_utc")), version=version,
    )


class _Reader:
    """Typed access to dotted keys of the JSON document, raising CalibrationError that names the key."""

    def __init__(self, doc: Any, where: str):
        self.doc, self.where = doc, where

    def get(self, key: str) -> Any:
        node = self.doc
        for i, part in enumerate(key.split(".")):
            if not isinstance(node, dict) or part not in node:
                parent = ".".join(key.split(".")[:i]) or "the top level"
                raise CalibrationError(f"{self.where}: missing key '{key}' (no '{part}' in {parent})")
            node = node[part]
        return node

    def number(self, key: str, lo: float, hi: float) -> float:
        value = self.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise CalibrationError(f"{self.where}: key '{key}' must be a finite number, got {value!r}")
        if not lo <= value <= hi:
            raise CalibrationError(f"{self.where}: key '{key}' is {value}, expected {lo}..{hi}")
        return float(value)

    def integer(self, key: str, lo: int, hi: int) -> int:
        value = self.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise CalibrationError(f"{self.where}: key '{key}' must be an integer, got {value!r}")
        if not lo <= value <= hi:
            raise CalibrationError(f"{self.where}: key '{key}' is {value}, expected {lo}..{hi}")
        return value

    def matrix(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        value = self.get(key)
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise CalibrationError(f"{self.where}: key '{key}' must be a numeric array of shape {shape}") from None
        if arr.shape != shape:
            raise CalibrationError(f"{self.where}: key '{key}' must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise CalibrationError(f"{self.where}: key '{key}' contains NaN or infinity")
        return arr

    def intrinsics(self, key: str) -> np.ndarray:
        K = self.matrix(key, (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], (0, 0, 1)) or K[1, 0] != 0:
            raise CalibrationError(f"{self.where}: key '{key}' is not a camera matrix "
                                   "[[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        return K

    def dist(self, key: str) -> np.ndarray:
        value = self.get(key)
        arr = np.asarray(value, dtype=np.float64).ravel() if isinstance(value, list) else None
        if arr is None or len(arr) not in DIST_LENGTHS or not np.all(np.isfinite(arr)):
            raise CalibrationError(f"{self.where}: key '{key}' must be a list of {DIST_LENGTHS} finite "
                                   f"distortion coefficients, got {value!r}")
        return arr

    def rotation(self, key: str) -> np.ndarray:
        R = self.matrix(key, (3, 3))
        _check_rotation(R, key, self.where)
        return R


def _check_rotation(R: np.ndarray, key: str, where: str) -> None:
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise CalibrationError(f"{where}: key '{key}' is not a rotation (R R^T != I or det < 0)")


def _lst(a: np.ndarray) -> list:
    return np.asarray(a, np.float64).tolist()


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _dumps(doc: dict) -> str:
    """Indented JSON with each innermost list of numbers on one line (matrices read row by row)."""
    text = json.dumps(doc, indent=1)
    return re.sub(r"\[\s+([-+0-9.eE,\s]+?)\s+\]",
                  lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]", text)


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
