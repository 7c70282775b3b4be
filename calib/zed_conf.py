"""Import a ZED factory calibration (`SN<serial>.conf`, as the ZED tools download it) as a coldpick calibration.

The file is INI: `[LEFT_CAM_HD]` / `[RIGHT_CAM_HD]` hold fx fy cx cy (px at that resolution) and k1 k2 p1 p2
k3 (OpenCV plumb-bob order); `[STEREO]` holds Baseline, TY, TZ (millimetres) and per-resolution rotations
`CV_HD`, `RX_HD`, `RZ_HD` (radians). What we assume, since Stereolabs documents it only by example code:

  - Baseline, TY, TZ are the right eye's optical centre in the left eye's frame, in millimetres (Baseline is
    positive: the right eye is at +x). OpenCV's T (left -> right) is therefore -R @ (Baseline, TY, TZ) / 1000.
  - (RX, CV, RZ) is a Rodrigues vector (rotation about x, y, z) giving OpenCV's R (left -> right); CV is the
    "convergence" about y. Stereolabs' own OpenCV sample builds R = Rodrigues((RX, CV, RZ)) the same way.
  - A section with k4 but no p1/p2 is a fisheye (equidistant) model (ZED X); that is refused, not guessed.
  - Keys missing from [STEREO] (TY, TZ, or a resolution's rotation) are 0.

The world extrinsic is not in the file: the result carries the default mount (`calib.calibfile`) until
`coldpick calib extrinsic` replaces it.
"""

from __future__ import annotations

import configparser
from pathlib import Path

import cv2
import numpy as np

from calib.calibfile import Calibration
from calib.errors import CalibrationError
from edge_runtime.errors import read_text

# ZED resolution names in the .conf -> per-eye image size (width, height).
RESOLUTIONS = {"2K": (2208, 1242), "FHD": (1920, 1080), "HD": (1280, 720), "VGA": (672, 376)}


def read_zed_conf(path: str | Path, resolution: str = "HD") -> Calibration:
    """Parse a ZED SN<serial>.conf for one resolution (2K, FHD, HD, VGA) into a Calibration."""
    path = Path(path)
    res = resolution.upper()
    if res not in RESOLUTIONS:
        raise CalibrationError(f"unknown ZED resolution {resolution!r}; expected one of {', '.join(RESOLUTIONS)}")
    parser = configparser.ConfigParser()
    parser.optionxform = str  # keys are case-sensitive in practice (Baseline, CV_HD)
    text = read_text(path, "ZED calibration", CalibrationError)
    try:
        parser.read_string(text, source=str(path))
    except configparser.Error as exc:
        raise CalibrationError(f"{path}: not a ZED .conf file ({exc.message.splitlines()[0]})") from None
    K1, D1 = _eye(parser, f"LEFT_CAM_{res}", path)
    K2, D2 = _eye(parser, f"RIGHT_CAM_{res}", path)
    stereo = _section(parser, "STEREO", path)
    baseline_mm = _float(stereo, "Baseline", path)
    if not 10.0 < baseline_mm < 1000.0:
        raise CalibrationError(f"{path}: [STEREO] Baseline = {baseline_mm} is not a plausible baseline in "
                               "millimetres (expected 10-1000)")
    ty_mm = _float(stereo, "TY", path, default=0.0)
    tz_mm = _float(stereo, "TZ", path, default=0.0)
    rvec = np.array([_float(stereo, f"RX_{res}", path, default=0.0),
                     _float(stereo, f"CV_{res}", path, default=0.0),
                     _float(stereo, f"RZ_{res}", path, default=0.0)])
    R, _ = cv2.Rodrigues(rvec)
    centre_right_m = np.array([baseline_mm, ty_mm, tz_mm]) / 1000.0
    T_m = -R @ centre_right_m
    serial = path.stem[2:] if path.stem.upper().startswith("SN") else path.stem
    return Calibration.from_stereo(
        RESOLUTIONS[res], K1, D1, K2, D2, R, T_m,
        quality={"imported_from": str(path.name), "zed_serial": serial, "zed_resolution": res},
        source=f"ZED factory calibration SN{serial} at {res}",
    )


def _section(parser: configparser.ConfigParser, name: str, path: Path) -> configparser.SectionProxy:
    if not parser.has_section(name):
        have = ", ".join(parser.sections()) or "none"
        raise CalibrationError(f"{path}: missing section [{name}] (sections present: {have})")
    return parser[name]


def _float(section: configparser.SectionProxy, key: str, path: Path, default: float | None = None) -> float:
    if key not in section:
        if default is not None:
            return default
        raise CalibrationError(f"{path}: missing key {key} in [{section.name}]")
    try:
        return float(section[key])
    except ValueError:
        raise CalibrationError(f"{path}: [{section.name}] {key} = {section[key]!r} is not a number") from None


def _eye(parser: configparser.ConfigParser, name: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    sec = _section(parser, name, path)
    if "k4" in sec and "p1" not in sec:
        raise CalibrationError(f"{path}: [{name}] is a fisheye (k1-k4, no p1/p2) model, which coldpick does not "
                               "import; calibrate with a board instead")
    fx, fy, cx, cy = (_float(sec, k, path) for k in ("fx", "fy", "cx", "cy"))
    if fx <= 0 or fy <= 0:
        raise CalibrationError(f"{path}: [{name}] fx and fy must be positive, got {fx}, {fy}")
    dist = np.array([_float(sec, k, path, default=0.0) for k in ("k1", "k2", "p1", "p2", "k3")])
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, dist
