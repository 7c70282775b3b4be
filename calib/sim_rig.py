"""The synthetic rig's exact calibration as a coldpick calibration file (the loop's embedded default)."""

from __future__ import annotations

from calib.calibfile import Calibration


def sim_calibration(rig=None) -> Calibration:
    """A Calibration holding the sim rig's true parameters (default: StereoRig.zed2i())."""
    from sim.rig import StereoRig

    rig = StereoRig.zed2i() if rig is None else rig
    t = rig.true_calibration()
    w, h = t["image_size"]
    return Calibration.from_stereo(
        t["image_size"], t["K_left"], t["D_left"], t["K_right"], t["D_right"], t["R"], t["T"],
        T_world_cam=t["T_world_cam"],
        quality={"exact": True, "extrinsic_source": "exact, from the sim rig"},
        source=f"sim rig (ZED 2i-like, {w}x{h}, fx {t['K_left'][0, 0]:.1f} px, baseline "
               f"{t['baseline_m'] * 1000:.1f} mm): exact, not measured",
    )
