"""How good is a calibration file? Its stored figures, plus an optional test on fresh board pairs.

The fresh-pair test is what catches a rig that moved since calibration: the epipolar error (rows of the
same corner differ after rectification) and the metric scale (adjacent corners triangulated through Q
should be one square apart; a wrong baseline or focal length shows up as a scale error).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.board import BoardDetector, BoardSpec
from calib.calibfile import Calibration

# Limits for the verdict. A ZED-class rig calibrated well reaches ~0.1-0.3 px; 0.5 px still locates to cm.
GOOD_RMS_PX = 0.5
GOOD_EPIPOLAR_PX = 0.5
GOOD_SCALE_ERROR = 0.005
# The extrinsic fit's reprojection: corners found to a few tenths of a pixel fit their stated world positions to
# well under 1 px. Tens of px mean a --view's X,Y,Z (or --board-rot-deg) is not where the board was.
GOOD_EXTRINSIC_RMS_PX = 1.0


@dataclass
class CheckReport:
    """Lines to print and whether everything is within the limits."""

    lines: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when nothing exceeded a limit."""
        return not self.problems


def summarize(cal: Calibration) -> CheckReport:
    """The stored figures of a calibration, with a verdict on each."""
    rep = CheckReport()
    w, h = cal.image_size
    q = cal.quality
    rep.lines += [
        f"source           {cal.source or '(not recorded)'}",
        f"created          {cal.created_utc}   format version {cal.version}",
        f"image size       {w}x{h} per eye",
        f"left  fx fy      {cal.K1[0, 0]:.2f} {cal.K1[1, 1]:.2f} px   cx cy {cal.K1[0, 2]:.2f} {cal.K1[1, 2]:.2f} px",
        f"right fx fy      {cal.K2[0, 0]:.2f} {cal.K2[1, 1]:.2f} px   cx cy {cal.K2[0, 2]:.2f} {cal.K2[1, 2]:.2f} px",
        f"distortion L     {np.array2string(cal.D1, precision=5, separator=' ')}",
        f"distortion R     {np.array2string(cal.D2, precision=5, separator=' ')}",
        f"baseline         {cal.baseline_m * 1000:.2f} mm   "
        f"eye rotation {np.degrees(np.linalg.norm(cv2.Rodrigues(cal.R)[0])):.3f} deg",
        f"rectified f      {cal.rect.P1[0, 0]:.2f} px   alpha {cal.rect.alpha:.3f}   "
        f"black border in detector region {100 * q.get('rectify_invalid_fraction', 0.0):.3f} %",
    ]
    cam = cal.T_world_cam[:3, 3]
    view = cal.T_world_cam[:3, 2]
    origin = q.get("extrinsic_source", "default mount: no extrinsic calibration yet")
    rep.lines.append(f"camera in world  ({cam[0]:.3f}, {cam[1]:.3f}, {cam[2]:.3f}) m, looking along "
                     f"({view[0]:+.3f}, {view[1]:+.3f}, {view[2]:+.3f})   ({origin})")
    if "extrinsic_rms_px" in q:
        rep.lines.append(f"extrinsic RMS    {q['extrinsic_rms_px']:.3f} px over {q.get('extrinsic_views', '?')} view(s)")
        if q["extrinsic_rms_px"] > GOOD_EXTRINSIC_RMS_PX:
            rep.problems.append(f"extrinsic RMS {q['extrinsic_rms_px']:.3f} px exceeds {GOOD_EXTRINSIC_RMS_PX} px: "
                                "the board positions given do not match the images")
    if q.get("exact"):
        rep.lines.append("errors           none: the synthetic rig's exact parameters, not a measurement")
    if "rms_px" in q and not q.get("exact"):
        rep.lines.append(f"stereo RMS       {q['rms_px']:.3f} px (left {q.get('left_rms_px', float('nan')):.3f}, "
                         f"right {q.get('right_rms_px', float('nan')):.3f}) from {q.get('n_pairs_used', '?')} of "
                         f"{q.get('n_pairs_given', '?')} pairs")
        if q["rms_px"] > GOOD_RMS_PX:
            rep.problems.append(f"stereo RMS {q['rms_px']:.3f} px exceeds {GOOD_RMS_PX} px")
    if "epipolar_mean_px" in q and not q.get("exact"):
        rep.lines.append(f"epipolar error   mean {q['epipolar_mean_px']:.3f} px, worst pair {q['epipolar_max_px']:.3f} px")
        if q["epipolar_mean_px"] > GOOD_EPIPOLAR_PX:
            rep.problems.append(f"epipolar error {q['epipolar_mean_px']:.3f} px exceeds {GOOD_EPIPOLAR_PX} px")
    for pair in q.get("per_pair", []):
        if pair.get("status") != "used":
            rep.lines.append(f"  pair {pair.get('name')}: {pair.get('status')}")
    if q.get("rectify_invalid_fraction", 0.0) > 0:
        rep.problems.append("the rectified images have black borders inside the detector's region")
    return rep


def check_pairs(cal: Calibration, pairs, spec: BoardSpec, rep: CheckReport | None = None) -> CheckReport:
    """Test the calibration on fresh (name, left, right) board pairs: epipolar error and metric scale."""
    rep = rep or CheckReport()
    detector = BoardDetector(spec)
    epi_all, scale_all = [], []
    for name, left, right in pairs:
        cal.check_image_size(left.shape[1], left.shape[0], what=f"pair {name}")
        cl, cr = detector.detect(left), detector.detect(right)
        if cl is None or cr is None:
            rep.lines.append(f"  pair {name}: board not found in the {'left' if cl is None else 'right'} image")
            continue
        ids, il, ir = np.intersect1d(cl.ids, cr.ids, return_indices=True)
        pl = cv2.undistortPoints(cl.xy_px[il].reshape(-1, 1, 2), cal.K1, cal.D1, R=cal.rect.R1, P=cal.rect.P1).reshape(-1, 2)
        pr = cv2.undistortPoints(cr.xy_px[ir].reshape(-1, 1, 2), cal.K2, cal.D2, R=cal.rect.R2, P=cal.rect.P2).reshape(-1, 2)
        epi = float(np.mean(np.abs(pl[:, 1] - pr[:, 1])))
        pts = np.column_stack([pl, pl[:, 0] - pr[:, 0], np.ones(len(pl))]) @ cal.rect.Q.T
        xyz = pts[:, :3] / pts[:, 3:4]
        obj = spec.object_points[ids]
        # Every pair of corners one square apart on the board, measured in 3D.
        d_obj = np.linalg.norm(obj[:, None] - obj[None], axis=2)
        i, j = np.nonzero(np.isclose(d_obj, spec.square_m, rtol=1e-6) & (np.arange(len(obj))[:, None] < np.arange(len(obj))))
        scale = float(np.median(np.linalg.norm(xyz[i] - xyz[j], axis=1)) / spec.square_m - 1.0) if len(i) else float("nan")
        epi_all.append(epi)
        scale_all.append(scale)
        rep.lines.append(f"  pair {name}: epipolar {epi:.3f} px, scale error {100 * scale:+.3f} % "
                         f"at {np.median(xyz[:, 2]):.2f} m")
    if not epi_all:
        rep.problems.append("the board was found in none of the check pairs")
        return rep
    epi_mean, scale_med = float(np.mean(epi_all)), float(np.nanmedian(scale_all))
    rep.lines.append(f"check pairs      {len(epi_all)}: epipolar mean {epi_mean:.3f} px, scale error {100 * scale_med:+.3f} %")
    if epi_mean > GOOD_EPIPOLAR_PX:
        rep.problems.append(f"fresh pairs show {epi_mean:.3f} px epipolar error (> {GOOD_EPIPOLAR_PX} px): the rig moved?")
    if abs(scale_med) > GOOD_SCALE_ERROR:
        rep.problems.append(f"fresh pairs show a {100 * scale_med:+.2f} % scale error (> {100 * GOOD_SCALE_ERROR:.1f} %)")
    return rep
