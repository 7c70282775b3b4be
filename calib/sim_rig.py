"""The synthetic rigs' exact calibrations as coldpick calibration files (the loop's embedded default).

Two rigs render scenes and boards: "zed2i", ideal (no distortion, eyes aligned: raw images are already
rectified), the loop's default; and "distorted", a ZED-like rig that is not ideal (barrel distortion,
slightly different eyes, a little toe-in and vertical offset), on which calibration and rectification
have real work to do.
"""

from __future__ import annotations

import numpy as np

from calib.calibfile import Calibration
from calib.errors import CalibrationError

RIGS = ("zed2i", "distorted")


def sim_rig(name: str = "zed2i"):
    """The named sim.rig.StereoRig (see RIGS)."""
    import cv2

    from sim.rig import StereoRig

    if name == "zed2i":
        return StereoRig.zed2i()
    if name == "distorted":
        return StereoRig(
            image_size=(1280, 720),
            K_left=np.array([[702.0, 0, 641.0], [0, 701.0, 357.5], [0, 0, 1]]),
            D_left=np.array([-0.06, 0.025, 0.0, 0.0, 0.0]),
            K_right=np.array([[699.0, 0, 637.0], [0, 698.5, 361.0], [0, 0, 1]]),
            D_right=np.array([-0.055, 0.022, 0.0, 0.0, 0.0]),
            R=cv2.Rodrigues(np.array([0.001, -0.003, 0.0005]))[0],
            T=np.array([-0.1199, 0.0004, 0.0003]),
        )
    raise CalibrationError(f"unknown sim rig {name!r}; expected one of {', '.join(RIGS)}")


def sim_calibration(rig=None) -> Calibration:
    """A Calibration holding a sim rig's true parameters (default: StereoRig.zed2i())."""
    rig = sim_rig() if rig is None else rig
    t = rig.true_calibration()
    w, h = t["image_size"]
    return Calibration.from_stereo(
        t["image_size"], t["K_left"], t["D_left"], t["K_right"], t["D_right"], t["R"], t["T"],
        T_world_cam=t["T_world_cam"],
        quality={"exact": True, "extrinsic_source": "exact, from the sim rig"},
        source=f"sim rig (ZED 2i-like, {w}x{h}, fx {t['K_left'][0, 0]:.1f} px, baseline "
               f"{t['baseline_m'] * 1000:.1f} mm): exact, not measured",
    )
