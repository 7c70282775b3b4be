"""Stereo calibration from board image pairs: per-eye intrinsics, R and T, per-pair errors, outlier rejection.

Pipeline: find the board in both eyes of every pair, keep the corners seen in both, calibrate each eye
alone (a good start), then refine everything jointly with cv2.stereoCalibrateExtended, which also gives each
pair's RMS reprojection error. Pairs whose error stands out (robust z-score on the median/MAD, or above an
absolute ceiling) are dropped and the fit is repeated, a bounded number of rounds. The epipolar error of a
pair is the mean |y_left - y_right| of its corners after rectification: what stereo matching actually sees.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.board import BoardDetector, BoardSpec, Corners
from calib.calibfile import Calibration
from calib.errors import CalibrationError
from calib.rectification import FULL_FRAME

log = logging.getLogger("coldpick.calib")


@dataclass(frozen=True)
class StereoOptions:
    """How to fit. Defaults suit a ZED-class rig with moderate radial distortion."""

    free_k3: bool = False  # k3 is poorly constrained unless boards reach the image corners
    max_pair_rms_px: float = 1.0  # absolute ceiling for a pair's RMS reprojection error
    outlier_z: float = 3.5  # robust z-score (median/MAD) above which a pair is an outlier
    max_rounds: int = 3  # rejection rounds
    min_pairs: int = 5  # fewer usable pairs than this is an error
    give_up_after: int = 5  # no board in any of the first N pairs: the board spec is wrong, stop early
    roi_frac: tuple[float, float, float, float] = FULL_FRAME  # the detector's region (no black borders there)


@dataclass
class PairReport:
    """What happened to one image pair."""

    name: str
    status: str  # "used", "rejected", "no-board-left", "no-board-right", "too-few-common-corners"
    n_corners: int = 0
    rms_left_px: float = float("nan")
    rms_right_px: float = float("nan")
    epipolar_px: float = float("nan")

    def as_dict(self) -> dict:
        """JSON-ready form for the calibration file's quality section."""
        return {k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in self.__dict__.items()}


@dataclass
class StereoResult:
    """The fitted calibration and the per-pair report."""

    calibration: Calibration
    pairs: list[PairReport] = field(default_factory=list)

    @property
    def used(self) -> list[PairReport]:
        """The pairs the final fit used."""
        return [p for p in self.pairs if p.status == "used"]


def detect_pairs(pairs, spec: BoardSpec, give_up_after: int = 0) -> tuple[list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], list[PairReport], tuple[int, int]]:
    """Find the board in each (name, left, right); returns matched (name, obj (N,3), left (N,2), right (N,2))."""
    detector = BoardDetector(spec)
    object_points = spec.object_points
    matched, reports, image_size = [], [], None
    for name, left, right in pairs:
        size = (left.shape[1], left.shape[0])
        if (right.shape[1], right.shape[0]) != size:
            raise CalibrationError(f"pair {name}: left is {size[0]}x{size[1]} but right is "
                                   f"{right.shape[1]}x{right.shape[0]}; both eyes must have the same size")
        if image_size is None:
            image_size = size
        elif size != image_size:
            raise CalibrationError(f"pair {name} is {size[0]}x{size[1]}, but earlier pairs are "
                                   f"{image_size[0]}x{image_size[1]}; all pairs must have one size")
        cl = detector.detect(left)
        if cl is None:
            reports.append(PairReport(name, "no-board-left"))
            if give_up_after and not matched and len(reports) >= give_up_after:
                raise CalibrationError(
                    f"the board ({spec.describe()}) was not found in any of the first {len(reports)} pairs; "
                    "check --board (inner corners for a checkerboard, squares for ChArUco), --kind and --square")
            continue
        cr = detector.detect(right)
        if cr is None:
            reports.append(PairReport(name, "no-board-right"))
            continue
        ids, il, ir = _common(cl, cr)
        if len(ids) < 6:
            reports.append(PairReport(name, "too-few-common-corners", len(ids)))
            continue
        matched.append((name, object_points[ids], il, ir))
        reports.append(PairReport(name, "used", len(ids)))
    if image_size is None:
        raise CalibrationError("no image pairs were given")
    return matched, reports, image_size


def calibrate_stereo(pairs, spec: BoardSpec, options: StereoOptions = StereoOptions(), source: str = "") -> StereoResult:
    """Calibrate a stereo rig from an iterable of (name, left BGR, right BGR) board pairs."""
    matched, reports, image_size = detect_pairs(pairs, spec, options.give_up_after)
    by_name = {r.name: r for r in reports}
    if len(matched) < options.min_pairs:
        missing = ", ".join(f"{r.name} ({r.status})" for r in reports if r.status != "used")[:400]
        raise CalibrationError(
            f"the board ({spec.describe()}) was found in only {len(matched)} of {len(reports)} pairs; need at least "
            f"{options.min_pairs}. Check --board and --square. Pairs without it: {missing or 'none'}"
        )
    flags_eye = cv2.CALIB_FIX_K3 if not options.free_k3 else 0
    active = list(matched)

    def reject(names_errs, why: str) -> None:
        for name, e_left, e_right in names_errs:
            rep = by_name[name]
            rep.status, rep.rms_left_px, rep.rms_right_px = "rejected", e_left, e_right
            log.info("pair %s rejected (%s)", name, why)

    # A pair whose two eyes disagree about the rig (a swapped or mismatched image, a board that moved
    # between the two exposures) looks fine to each eye alone but poisons the joint fit: screen it first.
    mono = _fit_mono(active, image_size, flags_eye)
    off = _pose_disagreement(mono)
    bad = off > max(0.005, 0.05 * float(np.median(np.linalg.norm(mono["T_each"], axis=1))))
    if bad.any() and len(active) - int(bad.sum()) >= options.min_pairs:
        reject([(n, float("nan"), float("nan")) for (n, *_), b in zip(active, bad) if b], "eyes disagree on the rig")
        active = [m for m, b in zip(active, bad) if not b]
    for round_no in range(options.max_rounds + 1):
        fit = _fit(active, image_size, flags_eye)
        errs = np.maximum(fit["per_view"][:, 0], fit["per_view"][:, 1])
        med = float(np.median(errs))
        mad = float(np.median(np.abs(errs - med))) * 1.4826 + 1e-6
        # A pair must stand out both statistically and in size: a tight set has a tiny MAD.
        bad = ((errs - med) / mad > options.outlier_z) & (errs > 2.0 * med)
        over = errs > options.max_pair_rms_px
        if len(active) - int((bad | over).sum()) >= options.min_pairs:
            bad |= over
        if not bad.any() or round_no == options.max_rounds or len(active) - int(bad.sum()) < options.min_pairs:
            break
        reject([(n, float(pv[0]), float(pv[1])) for (n, *_), b, pv in zip(active, bad, fit["per_view"]) if b],
               f"RMS above the rest (median {med:.3f} px)")
        active = [m for m, b in zip(active, bad) if not b]
    cal = Calibration.from_stereo(
        image_size, fit["K1"], fit["D1"], fit["K2"], fit["D2"], fit["R"], fit["T"],
        source=source or f"stereo calibration, {spec.describe()}", roi_frac=options.roi_frac,
    )
    epi = epipolar_errors(cal, [(il, ir) for _n, _o, il, ir in active])
    for (name, *_), pv, e in zip(active, fit["per_view"], epi):
        rep = by_name[name]
        rep.rms_left_px, rep.rms_right_px, rep.epipolar_px = float(pv[0]), float(pv[1]), float(e)
    quality = {
        "rms_px": fit["rms"],
        "left_rms_px": fit["rms1"],
        "right_rms_px": fit["rms2"],
        "epipolar_mean_px": float(np.mean(epi)),
        "epipolar_max_px": float(np.max(epi)),
        "n_pairs_used": len(active),
        "n_pairs_given": len(reports),
        "board": spec.describe(),
        "per_pair": [r.as_dict() for r in reports],
    }
    cal = cal.with_extrinsic(cal.T_world_cam, quality)
    return StereoResult(cal, reports)


CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-9)


def _points(active):
    obj = [o.astype(np.float32) for _n, o, _l, _r in active]
    il = [l.astype(np.float32).reshape(-1, 1, 2) for _n, _o, l, _r in active]
    ir = [r.astype(np.float32).reshape(-1, 1, 2) for _n, _o, _l, r in active]
    return obj, il, ir


def _fit_mono(active, image_size, flags_eye) -> dict:
    """Each eye calibrated alone, with every pair's board pose in both eyes and the rig each pair implies."""
    obj, il, ir = _points(active)
    rms1, K1, D1, rv1, tv1 = cv2.calibrateCamera(obj, il, image_size, None, None, flags=flags_eye, criteria=CRITERIA)
    rms2, K2, D2, rv2, tv2 = cv2.calibrateCamera(obj, ir, image_size, None, None, flags=flags_eye, criteria=CRITERIA)
    R_each, T_each = [], []
    for a, b, c, d in zip(rv1, tv1, rv2, tv2):
        R_l, R_r = cv2.Rodrigues(a)[0], cv2.Rodrigues(c)[0]
        R_rl = R_r @ R_l.T  # right-from-left, as this pair alone sees it
        R_each.append(R_rl)
        T_each.append(d.ravel() - R_rl @ b.ravel())
    return {"rms1": float(rms1), "rms2": float(rms2), "K1": K1, "D1": D1, "K2": K2, "D2": D2,
            "R_each": np.array(R_each), "T_each": np.array(T_each)}


def _pose_disagreement(mono: dict) -> np.ndarray:
    """Per pair, how far (m) its own right-from-left translation is from the median of all pairs."""
    return np.linalg.norm(mono["T_each"] - np.median(mono["T_each"], axis=0), axis=1)


def _fit(active, image_size, flags_eye) -> dict:
    obj, il, ir = _points(active)
    mono = _fit_mono(active, image_size, flags_eye)
    rms1, K1, D1, rms2, K2, D2 = (mono[k] for k in ("rms1", "K1", "D1", "rms2", "K2", "D2"))
    out = cv2.stereoCalibrateExtended(
        obj, il, ir, K1, D1, K2, D2, image_size, None, None,
        flags=cv2.CALIB_USE_INTRINSIC_GUESS | flags_eye, criteria=CRITERIA,
    )
    rms, K1, D1, K2, D2, R, T = out[:7]
    per_view = np.asarray(out[-1], np.float64).reshape(-1, 2)
    return {"rms": float(rms), "rms1": float(rms1), "rms2": float(rms2), "K1": K1, "D1": D1.ravel(),
            "K2": K2, "D2": D2.ravel(), "R": R, "T": T.ravel(), "per_view": per_view}


def epipolar_errors(cal: Calibration, corner_pairs) -> np.ndarray:
    """Mean |y_left - y_right| (px) after rectification, one value per (left (N,2), right (N,2)) pair."""
    out = []
    for il, ir in corner_pairs:
        yl = cv2.undistortPoints(il.reshape(-1, 1, 2), cal.K1, cal.D1, R=cal.rect.R1, P=cal.rect.P1).reshape(-1, 2)
        yr = cv2.undistortPoints(ir.reshape(-1, 1, 2), cal.K2, cal.D2, R=cal.rect.R2, P=cal.rect.P2).reshape(-1, 2)
        out.append(float(np.mean(np.abs(yl[:, 1] - yr[:, 1]))))
    return np.asarray(out)


def _common(cl: Corners, cr: Corners) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ids, il_idx, ir_idx = np.intersect1d(cl.ids, cr.ids, return_indices=True)
    return ids, cl.xy_px[il_idx], cr.xy_px[ir_idx]
