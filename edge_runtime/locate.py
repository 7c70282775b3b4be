"""The locate stage: each detection's carton-face centre in camera and gantry coordinates, with a confidence.

Input: the rectified pair and the detections `dets (M, 6)` = xyxy_px (left rectified), conf, cls.
Output `Located`, one row per detection: `xyz_cam_m (M, 3)` (left RAW camera frame, OpenCV axes, the frame
T_world_cam is defined on), `xyz_world_m (M, 3)`, `confidence (M,)` in [0, 1], `ok (M,)`, and why not.

Two depths of work per detection:
  coarse   (`refine=False`) an NCC search of the box's inner part on a downscaled crop: the disparity to
           about a pixel, the box centre as the face centre. Cheap (crops only, no whole-image work), and
           enough for the planner's row and travel-plane logic.
  refined  (`refine=True`, or `refine_one` for the one carton about to be picked) the full sub-pixel
           plane fit, the box cut back by the neighbouring detections that bound its front face (`_bounds`:
           the frame's other boxes; refine_one takes them as `neighbours=`), the front face narrowed inside
           that (edge_runtime.face_extent), the plane fitted again on the narrowed face, and the occlusion
           test. The pick uses this.

Per-box matching (method "box", the default). A carton's front face is a plane, so its disparity is one
number plus a small tilt. For each box:
  1. Template: the face's inner part (inner_frac of the box, away from the gap behind its edges).
  2. Coarse search: normalized cross-correlation (cv2.matchTemplate) of the template along the same rows
     of the right image, over the disparities the working depth range allows, on a crop downscaled so the
     template keeps about `coarse_area_px` pixels.
  3. Distinctiveness: the best peak against the best OTHER local peak. Rows of identical cartons repeat,
     and a repeat of equal score means we cannot tell which carton matched: that is rejected, not guessed.
  4. Sub-pixel: Gauss-Newton on a plane disparity d(x, y) = d0 + a*x + b*y at full resolution, with
     per-iteration normalization (gain/offset between eyes) and Huber weights (glare, occluders). d0 is the
     disparity at the box centre, so a tilted face still gives its centre's depth.
  5. The plane's centre disparity averaged with NCC matches of the final face (the coarse search at its
     level, the full-resolution peak), weighted by how fine a grid each takes its sub-pixel step on
     (`Locator._blended`), then checked against an NCC match of the face in x-gradient images: averaged in
     when close and strong, the face rejected as low-confidence when it matches more than 1 px apart
     (`Locator._gradient_checked`: stretch film in front, condensation in one eye). Where loose stretch
     film hangs in front of the face, its specular streaks and its sheet's edges (`film_streaks`,
     `film_edges`, on the face's inner part) are left out of steps 4 and 5: they lie nearer, and every
     estimate leaned to them. There the depth is kept only where the gradient match confirms it, else
     the face is rejected as low-confidence (a plain face seen through film has only the film to match).
  6. Confidence = final NCC x distinctiveness. Below `min_confidence`, ok is False.
Plain faces (no print, no label in the inner part) have too little texture there: the template then grows
to the whole box plus a margin, so the carton's own outline, tape and edges drive the match; if that is
still weak, the detection is rejected with reason "low-texture".

Dense disparity (method "sgbm") runs cv2.StereoSGBM on a downscaled pair and fits a plane to the valid
disparities inside each box: kept for comparison, `coldpick calib locate-bench` measures both (the
narrowing runs on its plane too).
A box that reaches the image border is rejected ("cut-off"): the face may go on outside the frame. A face
whose side is bounded by a nearer surface, or whose inner part another detection (not behind it) still
covers by half, is rejected ("occluded"): its extent, so its centre, is unknown.

    locator = Locator(calibration)
    located = locator.locate(left_rect, right_rect, dets)     # located.xyz_world_m[located.ok]
    cheap = locator.locate(left_rect, right_rect, dets, refine=False)
    one = locator.refine_one(left_rect, right_rect, dets[i], neighbours=dets)  # a Located of one row
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from calib.calibfile import Calibration
from edge_runtime import fastpath
from edge_runtime.face_extent import ExtentConfig, RectGeometry, face_extent, reach_rows
from edge_runtime.rectify import LazyEye

METHODS = ("box", "sgbm")
_NO_PLANE = (np.nan, np.nan, np.nan)
# The reasons of fastpath's coarse_plan codes 0..4 (its PLAN_* enum), in that order.
PLAN_REASONS = ("ok", "too-small", "outside-image", "cut-off", "out-of-range")
# The reasons of fastpath's coarse_frame codes: PLAN_REASONS, then why a searched box is not located.
FRAME_REASONS = PLAN_REASONS + ("low-texture", "ambiguous", "low-confidence")
# Reasons a detection has no location (ok False); "ok" otherwise.
# "cut-off": the box reaches the image border, so the face may continue outside it and its centre is unknown.
# "occluded": a nearer surface bounds the face on a side, so again its extent and centre are unknown.
REASONS = ("ok", "low-texture", "ambiguous", "low-confidence", "out-of-range", "too-small", "outside-image",
           "cut-off", "occluded")


@dataclass(frozen=True)
class Located:
    """Per-detection results (M rows) and the stage's cost."""

    xyz_cam_m: np.ndarray  # (M, 3) left raw camera frame, metres; NaN where not ok
    xyz_world_m: np.ndarray  # (M, 3) gantry frame, metres; NaN where not ok
    confidence: np.ndarray  # (M,) 0..1
    ok: np.ndarray  # (M,) bool
    disparity_px: np.ndarray  # (M,) at the box centre, rectified px; NaN where not ok
    reason: tuple[str, ...]  # (M,) one of REASONS
    t_ms: float  # wall time of the whole call, milliseconds
    method: str
    face_xyxy_px: np.ndarray | None = None  # (M, 4) the front face's box the centre comes from (narrowed)
    refined: np.ndarray | None = None  # (M,) bool: sub-pixel fit and narrowing done (else coarse)

    def __len__(self) -> int:
        return len(self.ok)


@dataclass(frozen=True)
class _Match:
    """One box's result before the confidence threshold: plane about the box centre, confidence, reason."""

    plane: tuple[float, float, float]
    confidence: float
    reason: str
    face: np.ndarray  # (4,) the box the face centre is computed from
    refined: bool = False
    distinct: float = 0.0  # the coarse search's distinctiveness, which the refined confidence keeps


class Locator:
    """Stereo localization of detections; build once per calibration, call per frame."""

    def __init__(self, calibration: Calibration, method: str = "box", *, z_range_m: tuple[float, float] = (0.5, 4.0),
                 inner_frac: float = 0.7, outline_frac: float = 0.08, min_confidence: float = 0.5,
                 coarse_area_px: int = 3000, sgbm_scale: float = 0.5, narrow: bool = True,
                 extent: ExtentConfig = ExtentConfig(), max_refine_shift_px: float = 0.25,
                 above_overlap: float = 0.5, above_inside: float = 0.5, above_behind_m: float = 0.05,
                 beside_overlap: float = 0.5, cover_frac: float = 0.5, coarse_min_confidence: float | None = None,
                 blend_px: float = 0.5, blend_min_confidence: float = 0.5, border_px: float = 8.0,
                 grad_radius_px: int = 8,
                 grad_min_ncc: float = 0.4, grad_weight: float = 3.0, grad_reject_px: float = 1.0,
                 grad_reject_ncc: float = 0.2, film_mask: bool = True, film_confirm: bool = True,
                 fast: bool | None = None):
        if method not in METHODS:
            raise ValueError(f"locate method must be one of {METHODS}, got {method!r}")
        if not 0 < z_range_m[0] < z_range_m[1]:
            raise ValueError(f"z_range_m must be 0 < near < far, got {z_range_m}")
        self.calibration = calibration
        self.method = method
        self._kernels = fastpath.use(fast)  # the compiled coarse search (edge_runtime.fastpath), or None
        self.inner_frac = inner_frac
        self.min_confidence = min_confidence
        # A coarse match is ok from this confidence (default: min_confidence); a refined one from min_confidence,
        # below which the refine first tries the carton's outline (the loop: planner.min_coarse_confidence).
        self.coarse_min_confidence = min_confidence if coarse_min_confidence is None else coarse_min_confidence
        self.coarse_area_px = coarse_area_px
        self.outline_frac = outline_frac
        self.sgbm_scale = sgbm_scale
        self.narrow = narrow
        # A box within border_px of the image edge is "cut-off": a detector's box edge stops a few px short of
        # the frame edge that cuts a carton (the shipped model's, of a bottom row: 5-9 cm high at 1 px).
        self.border_px = border_px
        self.max_refine_shift_px = max_refine_shift_px
        self.blend_px, self.blend_min_confidence = blend_px, blend_min_confidence
        # The gradient-domain check of the blended depth (`_gradient_checked`); grad_radius_px 0 turns it off.
        self.grad_radius_px, self.grad_min_ncc, self.grad_weight = grad_radius_px, grad_min_ncc, grad_weight
        self.grad_reject_px, self.grad_reject_ncc = grad_reject_px, grad_reject_ncc
        # What stretch film marks (its streaks, its sheet's edges) left out of the refined matches (`_film`).
        self.film_mask = film_mask
        # A face with film's marks on it keeps its depth only where the gradient match confirms it (within
        # blend_px, NCC >= grad_min_ncc); else it is rejected as low-confidence (`_gradient_checked`).
        self.film_confirm = film_confirm
        self._baseline_m = 1.0 / abs(float(calibration.rect.Q[3, 2]))  # Q[3, 2] = -1 / baseline
        self.above_overlap, self.above_inside, self.above_behind_m = above_overlap, above_inside, above_behind_m
        self.beside_overlap, self.cover_frac = beside_overlap, cover_frac
        self.extent = extent
        Q = calibration.rect.Q
        self._Q = Q
        self._R_cam_rect = calibration.rect_to_cam
        self._T_world_cam = calibration.T_world_cam
        up_rect = (self._T_world_cam[:3, :3] @ self._R_cam_rect).T @ np.array([0.0, 0.0, 1.0])  # world +Z
        self._geometry = RectGeometry(Q, up_rect)
        # The same, as rows of Python floats, for _located_flat
        self._Q_rows = [tuple(map(float, row)) for row in np.asarray(Q, np.float64)]
        self._R_cam_rect_rows = [tuple(map(float, row)) for row in np.asarray(self._R_cam_rect, np.float64)]
        self._R_world_cam_rows = [tuple(map(float, row)) for row in np.asarray(self._T_world_cam, np.float64)[:3, :3]]
        self._t_world_cam = tuple(map(float, np.asarray(self._T_world_cam, np.float64)[:3, 3]))
        # And as fastpath.coarse_frame takes them: Q, R_cam_rect, R_world_cam, t_world_cam, row-major
        T = np.asarray(self._T_world_cam, np.float64)
        self._frame_geometry = np.concatenate([np.asarray(Q, np.float64).ravel(),
                                               np.asarray(self._R_cam_rect, np.float64).ravel(),
                                               T[:3, :3].ravel(), T[:3, 3]])
        # Q maps (u, v, d, 1) to homogeneous XYZW: Z = Q[2,3] / (Q[3,2] d + Q[3,3]); invert for the d range.
        self.d_min_px = max(1.0, self.disparity_at(z_range_m[1]))
        self.d_max_px = self.disparity_at(z_range_m[0])
        self._sgbm = None

    def disparity_at(self, z_m: float) -> float:
        """The rectified disparity (px) of a point at depth z_m."""
        Q = self._Q
        return float((Q[2, 3] / z_m - Q[3, 3]) / Q[3, 2])

    # --- the stage ---------------------------------------------------------------------------------

    def locate(self, left_rect: np.ndarray, right_rect: np.ndarray, dets: np.ndarray, refine: bool = True,
               half: tuple[np.ndarray, LazyEye] | None = None) -> Located:
        """Face centres for dets (M, >=4) xyxy_px in the left rectified image; coarse only if not refine.

        half: the pair rectified at exactly half size (rectify.RectifiedPair.half). Without refine, the coarse
        search of a box at level 1 or more then reads it instead of averaging the full-resolution eyes (what the
        loop does with a real calibration, so that it remaps only the right eye's strips, and at a quarter of
        the pixels); with refine it is not used.
        """
        t0 = time.monotonic()
        dets = np.asarray(dets, np.float64)
        dets = dets.reshape(-1, dets.shape[-1] if dets.ndim == 2 else 6)
        if (self.method == "box" and not refine and half is None and self._kernels is not None
                and type(left_rect) is np.ndarray and type(right_rect) is np.ndarray and left_rect.ndim == 3):
            return self._coarse_frame(left_rect, right_rect, dets, t0)
        m = len(dets)
        # The half-size pair serves the coarse pass alone: with refine, the coarse starts are the full-resolution
        # ones, as refine_one's are, so that the two give the same faces.
        pair = _Pair(left_rect, right_rect, None if refine else half)
        if self.method == "box":
            # Python floats, not numpy rows: the coarse pass is per-box scalar work right after inference,
            # where every numpy scalar call is paid cold.
            matches = self._coarse_boxes(pair, dets[:, :4].tolist())
            if refine:
                d = np.array([mt.plane[0] for mt in matches])
                matches = [self._refine_box(pair, dets[i, :4], matches[i],
                                            self._bounds(dets[i, :4], d[i], dets[:, :4], d, skip=i))
                           for i in range(m)]
        else:
            dmap = self._dense(*pair.whole()) if m else None
            matches = [self._sgbm_box(pair, dmap, dets[i, :4], refine) for i in range(m)]
        return self._located(matches, t0)

    def refine_one(self, left_rect: np.ndarray, right_rect: np.ndarray, det: np.ndarray,
                   neighbours: np.ndarray | None = None) -> Located:
        """The full (refined) result for one detection (>=4,) xyxy_px: a Located of one row.

        neighbours (N, >=4) xyxy_px: the frame's other detections (det itself may be among them). A carton
        sitting on this one, or beside it, bounds its front face (see `_bounds`); without them only the
        stereo does, and `locate(refine=True)` on the same detections gives the same result as passing them here.
        """
        det = np.asarray(det, np.float64).reshape(-1)
        if self.method != "box" or not self.narrow or neighbours is None or not len(neighbours):
            # (Without the narrowing, a front-face detector's boxes, the neighbours bound nothing.)
            return self.locate(left_rect, right_rect, det.reshape(1, -1), refine=True)
        t0 = time.monotonic()
        pair = _Pair(left_rect, right_rect)
        boxes = np.asarray(neighbours, np.float64).reshape(len(neighbours), -1)[:, :4]
        boxes = boxes[~np.all(np.abs(boxes - det[:4]) < 1e-6, axis=1)]
        coarse = self._coarse_box(pair, det[:4])
        near = np.unique(np.concatenate(self._bounding(det[:4], boxes)))  # over, of the unbounded box, takes in all
        d = np.full(len(boxes), np.nan)
        if not np.isnan(coarse.plane[0]):
            d[near] = [self._coarse_box(pair, boxes[j]).plane[0] for j in near]  # only those that may bound it
        bounded = self._bounds(det[:4], coarse.plane[0], boxes, d)
        return self._located([self._refine_box(pair, det[:4], coarse, bounded)], t0)

    def _coarse_frame(self, left_rect: np.ndarray, right_rect: np.ndarray, dets: np.ndarray, t0: float) -> Located:
        """locate(refine=False) on full-resolution BGR arrays (the ideal rig's pass-through eyes) in one compiled
        call: every box's plan, search, score and flat face centre (fastpath.coarse_frame). What _coarse_boxes
        and _located_flat do, to the same values (tests/edge_runtime/test_fastpath.py), without their per-box
        Python: 0.1-0.15 ms a frame of cold code after inference."""
        m = len(dets)
        out = np.empty((m, 13))
        self._kernels.coarse_frame(np.ascontiguousarray(dets[:, :4]), left_rect, right_rect, float(self.border_px),
                                   float(self.inner_frac), float(self.coarse_area_px), float(self.d_min_px),
                                   float(self.d_max_px), float(self.coarse_min_confidence), self._frame_geometry, out)
        reasons = tuple(FRAME_REASONS[int(code)] for code in out[:, 12].tolist())
        return Located(out[:, 0:3], out[:, 3:6], out[:, 6], out[:, 12] == 0, out[:, 7], reasons,
                       (time.monotonic() - t0) * 1e3, self.method, out[:, 8:12], np.zeros(m, bool))

    def _located(self, matches: list[_Match], t0: float) -> Located:
        if all(not mt.refined and (mt.reason != "ok" or mt.plane[1] == 0.0 and mt.plane[2] == 0.0) for mt in matches):
            return self._located_flat(matches, t0)
        return self._located_arrays(matches, t0)

    def _located_flat(self, matches: list[_Match], t0: float) -> Located:
        """_located_arrays for coarse matches (flat planes, none refined) in Python floats.

        The face centre is then the box centre's point (face_centre's flat case): a handful of products a
        box, where the arrays' two dozen small numpy calls, paid cold right after inference, were 0.2 ms of
        the loop's frame. tests/edge_runtime/test_locate.py holds the two to the same result.
        """
        q0, q1, q2, q3 = self._Q_rows
        r0, r1, r2 = self._R_cam_rect_rows
        w0, w1, w2 = self._R_world_cam_rows
        tx, ty, tz = self._t_world_cam
        nan = math.nan
        cam, world, disparity, conf, faces, ok, reasons = [], [], [], [], [], [], []
        for mt in matches:
            reason, c = mt.reason, float(mt.confidence)
            if reason == "ok" and c < self.coarse_min_confidence:
                reason = "low-confidence"
            reasons.append(reason)
            conf.append(c)
            ok.append(reason == "ok")
            if reason != "ok":
                cam.append((nan, nan, nan))
                world.append((nan, nan, nan))
                disparity.append(nan)
                faces.append((nan, nan, nan, nan))
                continue
            x0, y0, x1, y1 = (float(v) for v in mt.face)
            u, v, d = (x0 + x1) / 2, (y0 + y1) / 2, float(mt.plane[0])
            w = q3[0] * u + q3[1] * v + q3[2] * d + q3[3]
            px, py, pz = ((q[0] * u + q[1] * v + q[2] * d + q[3]) / w for q in (q0, q1, q2))
            cx, cy, cz = (r[0] * px + r[1] * py + r[2] * pz for r in (r0, r1, r2))
            cam.append((cx, cy, cz))
            world.append(tuple(g[0] * cx + g[1] * cy + g[2] * cz + t for g, t in ((w0, tx), (w1, ty), (w2, tz))))
            disparity.append(d)
            faces.append((x0, y0, x1, y1))
        m = len(matches)
        return Located(np.array(cam, np.float64).reshape(m, 3), np.array(world, np.float64).reshape(m, 3),
                       np.array(conf, np.float64), np.array(ok, bool), np.array(disparity, np.float64),
                       tuple(reasons), (time.monotonic() - t0) * 1e3, self.method,
                       np.array(faces, np.float64).reshape(m, 4), np.zeros(m, bool))

    def _located_arrays(self, matches: list[_Match], t0: float) -> Located:
        """The Located of any matches (refined, or with sloped planes), in arrays."""
        m = len(matches)
        plane = np.array([mt.plane for mt in matches], np.float64).reshape(m, 3)
        conf = np.array([mt.confidence for mt in matches], np.float64)
        faces = np.array([mt.face for mt in matches], np.float64).reshape(m, 4)
        reasons = [mt.reason for mt in matches]
        for i in range(m):
            bar = self.min_confidence if matches[i].refined else self.coarse_min_confidence
            if reasons[i] == "ok" and conf[i] < bar:
                reasons[i] = "low-confidence"
        ok = np.array([r == "ok" for r in reasons], dtype=bool)
        plane[~ok] = np.nan
        faces[~ok] = np.nan
        xyz_cam = self.face_centre(faces, plane) if m else np.zeros((0, 3))
        xyz_world = xyz_cam @ self._T_world_cam[:3, :3].T + self._T_world_cam[:3, 3]
        return Located(xyz_cam, xyz_world, conf, ok, plane[:, 0].copy(), tuple(reasons),
                       (time.monotonic() - t0) * 1e3, self.method, faces,
                       np.array([mt.refined for mt in matches], dtype=bool))

    def face_centre(self, xyxy_px: np.ndarray, plane: np.ndarray) -> np.ndarray:
        """3D face centres (M, 3) m (left raw camera frame) from boxes (M, 4) and disparity planes (M, 3).

        The box centre is not the face centre's image when the face is turned: the near side looks bigger.
        The face's vertical edges project onto the box's left and right sides, so X and Z are the mean of
        the face plane's points on the rays through the middles of those sides; the box's top and bottom
        on its NEAR side are face corners, so Y is the mean of those two. Exact for a face turned about the
        vertical axis (a carton yawed on the pallet); for a face square to the camera it is the box centre.
        The plane is about the centre of the box given here.
        """
        x0, y0, x1, y1 = (xyxy_px[:, k] for k in range(4))
        uc, vc = (x0 + x1) / 2, (y0 + y1) / 2
        d0, gu, gv = plane[:, 0], plane[:, 1], plane[:, 2]
        if not (np.nanmax(np.abs(plane[:, 1:]), initial=0.0) > 0):
            # Flat planes (the coarse pass; NaN rows are not located): the box centre's point, in 1 call of 4.
            return self.to_rect(np.column_stack([uc, vc]), d0) @ self._R_cam_rect.T

        def point(u, v):  # the face plane's point on the ray through rectified pixel (u, v)
            return self.to_rect(np.column_stack([u, v]), d0 + gu * (u - uc) + gv * (v - vc))

        xz = (point(x0, vc) + point(x1, vc)) / 2
        near_u = np.where(gu >= 0, x1, x0)  # disparity grows toward the nearer side
        y = (point(near_u, y0)[:, 1] + point(near_u, y1)[:, 1]) / 2
        centre_rect = np.column_stack([xz[:, 0], y, xz[:, 2]])
        return centre_rect @ self._R_cam_rect.T

    def to_cam(self, uv_rect_px: np.ndarray, disparity_px: np.ndarray) -> np.ndarray:
        """Rectified pixels (N, 2) and disparities (N,) -> left raw camera frame points (N, 3) m."""
        return self.to_rect(uv_rect_px, disparity_px) @ self._R_cam_rect.T

    def to_rect(self, uv_rect_px: np.ndarray, disparity_px: np.ndarray) -> np.ndarray:
        """Rectified pixels (N, 2) and disparities (N,) -> left RECTIFIED frame points (N, 3) m, through Q."""
        uv = np.asarray(uv_rect_px, np.float64).reshape(-1, 2)
        return self._geometry.point(uv[:, 0], uv[:, 1], disparity_px)

    # --- per-box matching --------------------------------------------------------------------------

    def _check_box(self, xyxy, w: float, h: float) -> str:
        """"ok", or why the box cannot be located at all."""
        x0, y0, x1, y1 = (float(v) for v in xyxy)
        if not (math.isfinite(x0 + y0 + x1 + y1) and x1 > x0 and y1 > y0):
            return "too-small"
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        if cx < 0 or cx >= w or cy < 0 or cy >= h:
            return "outside-image"
        if _cut_off(xyxy, w, h, self.border_px):
            return "cut-off"
        return "ok"

    def _inner(self, xyxy, frac: float, w: int, h: int):
        x0, y0, x1, y1 = xyxy
        cx, cy, bw, bh = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
        return _clip_box((cx - frac * bw / 2, cy - frac * bh / 2, cx + frac * bw / 2, cy + frac * bh / 2), w, h)

    def _coarse_box(self, pair: "_Pair", xyxy) -> _Match:
        """The coarse match of one box's inner part: a plane (d, 0, 0), the coarse confidence, the reason."""
        face, why, inner = self._coarse_region(pair, xyxy)
        if why != "ok":
            return _Match(_NO_PLANE, 0.0, why, face)
        return self._coarse_match(pair, inner, face)

    def _coarse_boxes(self, pair: "_Pair", boxes: list) -> list[_Match]:
        """_coarse_box of each box. With the compiled kernels, in three steps: every box's plan (whether it
        is searched, at which level, over which disparities) in one call (coarse_plan, the arithmetic of
        _coarse_region and _coarse_call), what the searches read rectified, then the frame's searches in one
        call (coarse_many). Per box that leaves a few Python lines, where the box-by-box pass spent about
        25 us of cold Python on each (tests/edge_runtime/test_fastpath.py holds the two to the same matches).

        (On two threads, the odd searches on a second one made per call, the 5 searches of a sim frame took
        95-160 us against 155-162 on one, and the loop's locate stage 0.63 against 0.55 ms: no gain.)"""
        if self._kernels is None:
            return [self._coarse_box(pair, box) for box in boxes]
        faces = np.array(boxes, np.float64).reshape(-1, 4)
        h, w = pair.shape
        plan = np.empty((len(faces), 8), np.int64)
        self._kernels.coarse_plan(faces, w, h, float(self.border_px), float(self.inner_frac),
                                  float(self.coarse_area_px), float(self.d_min_px), float(self.d_max_px), plan)
        matches: list[_Match | None] = []
        waiting: list[tuple[int, np.ndarray, float]] = []
        searches = []
        for i, (code, *search) in enumerate(plan.tolist()):
            face = faces[i]
            if code:
                matches.append(_Match(_NO_PLANE, 0.0, PLAN_REASONS[code], face))
                continue
            args, factor = self._search_args(pair, *search)
            if factor is None:  # grey eyes: the reference's search
                matches.append(self._match_from(self._scored(*_coarse_scores(pair, *args)), face))
            else:
                matches.append(None)
                searches.append(args)
                waiting.append((i, face, factor))
        if searches:
            for (i, face, factor), (d, c1, c2) in zip(waiting, self._kernels.coarse_many(searches)):
                matches[i] = self._match_from(self._scored(d * factor, c1, c2), face)
        return matches

    def _coarse_region(self, pair: "_Pair", xyxy) -> tuple[np.ndarray, str, tuple | None]:
        """A box as the coarse pass takes it: (the box as an array, "ok" or why it cannot be located, the inner
        part its search matches)."""
        h, w = pair.shape
        face = np.asarray(xyxy, np.float64)
        why = self._check_box(xyxy, w, h)
        inner = self._inner(xyxy, self.inner_frac, w, h) if why == "ok" else None
        if why == "ok" and inner is None:
            why = "too-small"
        return face, why, inner

    def _coarse_match(self, pair: "_Pair", region, face) -> _Match:
        return self._match_from(self._coarse(pair, region), face)

    def _match_from(self, coarse: tuple[float, float, float] | None, face) -> _Match:
        """The coarse _Match of a search's (disparity, NCC, distinctiveness), or of None (no disparity range)."""
        if coarse is None:
            return _Match(_NO_PLANE, 0.0, "out-of-range", face)
        d, ncc, distinct = coarse
        if ncc < 0.3:
            return _Match(_NO_PLANE, 0.0, "low-texture", face)
        if distinct <= 0.0:
            return _Match(_NO_PLANE, 0.0, "ambiguous", face)
        reason = "ok" if distinct >= 0.5 else "ambiguous"
        return _Match((d, 0.0, 0.0), min(max(ncc, 0.0), 1.0) * distinct, reason, face, distinct=distinct)

    def _bounding(self, xyxy, boxes: np.ndarray) -> tuple[np.ndarray, ...]:
        """Which boxes (N, 4) may bound this one's front face: (above, below, right, left, over) index arrays.

        above: a carton sitting on it, over most of its width (or the other's), mostly above it,
        overlapping only its upper half, and with its bottom edge below the image centre's row (above it,
        that carton's side and bottom faces recede downward and its box reaches down past its front).
        below: the same, mirrored, for a carton this one sits on, above the image centre's row (a bottom
        face seen from below reaches down over the front of a narrower carton underneath).
        over: any box that overlaps this one's inner part (what the match is made on; see _bounds). right / left: a neighbour beside it across its centre row, whose
        near edge is inside this box on that side and lies on the image centre's side of it (see _bounds).
        """
        x0, y0, x1, y1 = xyxy
        none = np.zeros(0, int)
        if not len(boxes):
            return none, none, none, none, none
        bx0, by0, bx1, by1 = boxes.T
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        ow = np.minimum(x1, bx1) - np.maximum(x0, bx0)
        oh = np.minimum(y1, by1) - np.maximum(y0, by0)
        u0, v0 = -self._Q[0, 3], -self._Q[1, 3]  # the principal point: where lines going back in depth converge
        above = (ow > 0) & (oh > 0) & (ow >= oh) & (ow >= self.above_overlap * np.minimum(x1 - x0, bx1 - bx0)) \
            & (oh <= self.above_inside * (by1 - by0)) & (by1 < cy) & (by0 < y0) & (by1 > v0)
        below = (ow > 0) & (oh > 0) & (ow >= oh) & (ow >= self.above_overlap * np.minimum(x1 - x0, bx1 - bx0)) \
            & (oh <= self.above_inside * (by1 - by0)) & (by0 > cy) & (by1 > y1) & (by0 < v0)
        beside = (oh >= self.beside_overlap * np.minimum(y1 - y0, by1 - by0)) & (by0 < cy) & (by1 > cy)
        right = beside & (bx0 > cx) & (bx0 < x1) & (bx0 < u0)
        left = beside & (bx1 < cx) & (bx1 > x0) & (bx1 > u0)
        ix0, iy0, ix1, iy1 = self._inner_f(xyxy)
        over = (np.minimum(ix1, bx1) > np.maximum(ix0, bx0)) & (np.minimum(iy1, by1) > np.maximum(iy0, by0))
        return (np.flatnonzero(above), np.flatnonzero(below), np.flatnonzero(right), np.flatnonzero(left),
                np.flatnonzero(over))

    def _inner_f(self, xyxy) -> tuple[float, float, float, float]:
        """The box's inner part (inner_frac of it, about its centre), unclipped float px."""
        x0, y0, x1, y1 = xyxy
        cx, cy, hw, hh = (x0 + x1) / 2, (y0 + y1) / 2, self.inner_frac * (x1 - x0) / 2, self.inner_frac * (y1 - y0) / 2
        return cx - hw, cy - hh, cx + hw, cy + hh

    def _bounds(self, xyxy, d_self: float, boxes: np.ndarray, d: np.ndarray, skip: int = -1) -> tuple[np.ndarray, bool]:
        """The box (4,) cut back to the edges of the neighbouring detections that bound its front face, and
        whether another detection, not behind it, still covers much of what is left (`cover_frac` of the
        inner part): the match is then as likely the other's front as this one's (a carton in front of
        it), and the face is rejected as occluded.

        The faces that go back from the front (a top face seen from above, a side face) recede toward the
        image centre, so a carton's visible box reaches over its neighbours on the centre's side: over the
        front of the carton sitting on it (a top face seen beside a narrower or set-back one) and, along
        its top face's back edge, over the next carton in the row. Those fronts are at (nearly) the face's
        own depth, so the stereo cannot tell them apart, but their detections can: the bottom edge of a
        carton above bounds the top (above the image centre, the top edge of the carton below bounds the
        bottom), and the near edge of a neighbour on the centre's side bounds that side (the neighbour's
        own box does not reach over this one there). On 40 sim scenes' true boxes so
        bounded, the top face left in the box went from 11.7 to 3.1 px mean, the side from 14-17 to 7 px.
        A detection clearly behind this face (`above_behind_m`) or of unknown depth bounds nothing: what
        overlaps may be either carton's.
        """
        out = np.asarray(xyxy, np.float64).copy()
        if np.isnan(d_self):
            return out, False
        z_self = self.depth_at(d_self)
        x0, y0, x1, y1 = out
        ok = lambda j: j != skip and np.isfinite(d[j]) and self.depth_at(d[j]) <= z_self + self.above_behind_m  # noqa: E731
        above, below, right, left, _ = self._bounding(out, boxes)
        cut = self.extent.max_cut
        for j in filter(ok, above):
            out[1] = max(out[1], min(float(boxes[j, 3]), y0 + cut * (y1 - y0)))
        for j in filter(ok, below):
            out[3] = min(out[3], max(float(boxes[j, 1]), y1 - cut * (y1 - y0)))
        for j in filter(ok, right):
            out[2] = min(out[2], max(float(boxes[j, 0]), x1 - cut * (x1 - x0)))
        for j in filter(ok, left):
            out[0] = max(out[0], min(float(boxes[j, 2]), x0 + cut * (x1 - x0)))
        ix0, iy0, ix1, iy1 = self._inner_f(out)
        covered = False
        for j in filter(ok, self._bounding(out, boxes)[4]):
            bx0, by0, bx1, by1 = boxes[j]
            share = (min(ix1, bx1) - max(ix0, bx0)) * (min(iy1, by1) - max(iy0, by0)) / ((ix1 - ix0) * (iy1 - iy0))
            covered = covered or share > self.cover_frac
        return out, covered

    def depth_at(self, d_px: float) -> float:
        """The depth (m) of a rectified disparity d_px."""
        Q = self._Q
        return float(Q[2, 3] / (Q[3, 2] * d_px + Q[3, 3]))

    def _refine_box(self, pair: "_Pair", xyxy, coarse: _Match,
                    bounded: tuple[np.ndarray, bool] | None = None) -> _Match:
        """Sub-pixel plane, narrowing to the front face, the plane again on it, and the occlusion test;
        bounded: the box (4,) cut back by the neighbouring detections, where the narrowing starts, and
        whether another detection covers it (`_bounds`)."""
        h, w = pair.shape
        if coarse.reason in ("too-small", "outside-image", "cut-off"):
            return coarse  # the box itself is unusable
        x0, y0, x1, y1 = xyxy
        bw, bh = x1 - x0, y1 - y0
        reach = reach_rows(xyxy, self.extent)
        gl, gr = pair.rows(min(reach[0], int(np.floor(y0 - self.outline_frac * bh)) - 2),
                           max(reach[1], int(np.ceil(y1 + self.outline_frac * bh)) + 2))
        inner = self._inner(xyxy, self.inner_frac, w, h)
        # Without the narrowing the box is the front face (a front-face detector's), and a long straight line
        # across its inner part is the film's. A whole carton's box also holds the carton's own creases and
        # edges and its neighbours' outlines: there the film is looked for on the narrowed face only.
        film = None if self.narrow else self._film(gl, inner, coarse.plane[0])
        best = (self._kept(self._fit(gl, gr, xyxy, inner, coarse, film), coarse, film)
                if not np.isnan(coarse.plane[0]) else coarse)
        if best.confidence < self.min_confidence:
            # A plain face has nothing to match inside: let the carton's outline, tape and edges carry it.
            grown = _clip_box((x0 - self.outline_frac * bw, y0 - self.outline_frac * bh,
                               x1 + self.outline_frac * bw, y1 + self.outline_frac * bh), w, h)
            if grown is not None:
                start = self._coarse_match(pair, grown, np.asarray(xyxy, np.float64))
                # Checked against the inner part's coarse peak when there is one. Not against the grown
                # region's own: it takes in what is around the carton, which the fit leaves out (see
                # _fit); on sim scenes 1000-1039 and 2000-2039 dropping that check moved no figure by more
                # than 0.1 cm but the face-box 3D p95 (1.69 -> 1.59 cm, seeds 1000-1039).
                fit = self._fit(gl, gr, xyxy, grown, start, film) if not np.isnan(start.plane[0]) else start
                outline = self._kept(fit, coarse, film) if coarse.reason == "ok" else fit
                if coarse.reason == "ok" and fit.reason == "ok" and abs(fit.plane[0] - coarse.plane[0]) > 3.0:
                    # The outline and the inner part match at different disparities (not one peak refined):
                    # neither is the face's for sure (seed 1031 carton 14, a plain dark face: inner peak 32
                    # px off, outline right; taking either put a face 45-65 cm off through the bar).
                    outline = best
                if outline.confidence > best.confidence:
                    best = outline
        if best.reason != "ok" or not self.narrow:
            return self._blended(pair, _Match(best.plane, best.confidence, best.reason, best.face, True, best.distinct),
                                 coarse, film)
        if bounded is not None and bounded[1]:
            return _Match(_NO_PLANE, best.confidence, "occluded", np.asarray(xyxy, np.float64), True, best.distinct)
        bounded = None if bounded is None else bounded[0]
        if bounded is not None and np.abs(bounded - np.asarray(xyxy, np.float64)).max() > 0.25:
            # Neighbours bound the face: narrow inside the box they leave. The plane is about the box
            # centre, so it moves with it.
            best = _moved(best, xyxy, bounded)
            xyxy = bounded
        films: dict[tuple, FilmMask | None] = {}  # inner part -> what film marks there

        def refit(box, start: _Match) -> _Match:
            region = self._inner(box, self.inner_frac, w, h)
            films[region] = self._film(gl, region, start.plane[0])
            return self._fit(gl, gr, box, region, start, films[region])

        face = self._narrowed(gl, gr, xyxy, best, refit)
        if face.reason == "ok":
            region = self._inner(face.face, self.inner_frac, w, h)
            film = films[region] if region in films else self._film(gl, region, face.plane[0])
        return self._blended(pair, face, coarse, film)

    def _film(self, gl: np.ndarray, region, d_px: float) -> FilmMask | None:
        """What stretch film marks in region (x0, y0, x1, y1) of the left grey image, for a face at disparity
        d_px (a streak's thickness in px follows from it): its streaks and its sheet's edges, or None (no
        film seen, or the check is off)."""
        if not self.film_mask or region is None or not np.isfinite(d_px) or d_px <= 0:
            return None
        streaks = film_streaks(gl, region, STREAK_MAX_THICK_M * d_px / self._baseline_m)
        edges = film_edges(gl, region, FILM_MAX_SHIFT_PX)
        if streaks is None and edges is None:
            return None
        mask = np.zeros((region[3] - region[1], region[2] - region[0]), bool) if streaks is None else streaks
        if edges is not None:
            mask |= edges[None, :]
        return FilmMask(region[0], region[1], mask)

    def _blended(self, pair: "_Pair", fine: _Match, coarse_of_box: _Match | None = None,
                 film: FilmMask | None = None) -> _Match:
        """The refined plane with its centre disparity averaged with NCC matches of the final face
        (`_intensity_blend`), then checked against the face's match in the gradient domain
        (`_gradient_checked`). Both match the final face's inner part, which the blend does not move."""
        if fine.reason != "ok":
            return fine
        h, w = pair.shape
        inner = self._inner(fine.face, self.inner_frac, w, h)
        if inner is None:
            return fine
        return self._gradient_checked(pair, self._intensity_blend(pair, fine, inner, coarse_of_box, film), inner,
                                      film)

    def _intensity_blend(self, pair: "_Pair", fine: _Match, inner, coarse_of_box: _Match | None = None,
                         film: FilmMask | None = None) -> _Match:
        """The refined plane with its centre disparity averaged with NCC matches of the final face.

        inner: the final face's inner part (`_inner`), which the searches match.
        coarse_of_box: the coarse match of the detection's own box (`_coarse_box`), taken as the final
        face's coarse search when the face is still that box (the same inner part, so the same match).

        The full-resolution plane fit and the NCC searches (a template, a parabola through the peak) err
        largely apart, and an NCC search by more the further its template is downscaled. On the
        front-face boxes of sim scenes 1000-1039 (217 faces fitted on their inner part), depth error at
        the face centre, cm mean, coarse search / fine fit: 0.30 / 0.41 at level 0 (72 faces), 0.39 /
        0.29 at level 1 (131), 0.58 / 0.09 at level 2 (14). The sub-pixel step of a search at level L is
        taken on a grid 2**L px wide, so it weighs as a variance 4**L times the fine fit's: the coarse
        search on the face's inner part (`_coarse_match`) 1, 1/4 or 1/16, and the full-resolution NCC
        peak there (`_ncc_peak`) 1. Where the coarse search and the fine fit disagree by more than
        blend_px * 2**L the coarse one is kept, as `_kept` does for the first fit (the fine fit's tail:
        stretch film, condensation; within that a level-L search is only as sure as its grid: seed 1000
        carton 6, fine 0.02 px and coarse 0.53 px off at level 2). A coarse search that finds no clear
        match on the face (below blend_min_confidence: a plain face, a narrowed strip) or one further off
        than the fine fit's own 3 px leash is another match, not a second estimate, and leaves the fine
        plane as it is (seed 1011 carton 21: 0.23, 16 px off); so does a full-resolution peak more than
        blend_px off. A template of one disparity is biased on a turned face (a planar face turned 20
        degrees at 2.4 m, its plane spanning 1.4 px over the inner part: both searches 0.06 px off), so
        the full-resolution peak is left out where the plane spans more than 1 px. The coarse search is
        not: on the sim scenes a large fitted tilt is mostly a fit gone wrong, and leaving those faces to
        the fine plane, or taking the fitted tilt out of the searches, lost most of the gain (truth boxes,
        seeds 1000-1039: 3D p95 2.00 -> 2.19 cm).
        film: what stretch film marks on the face (`_film`). The coarse search (`_coarse_match`) sees the marks,
        so there only the NCC peak without them is averaged in, weight 1.
        """
        if self.blend_px <= 0:
            return fine
        if film is not None:
            # The coarse search matched the film's marks too (it sees them all): the masked NCC peak only.
            d0, gu, gv = fine.plane
            gl, gr = pair.rows(inner[1], inner[3])
            d_ncc = None if _turned(gu, gv, inner) else _ncc_peak(gl, gr, inner, d0, 2, film=film)
            if d_ncc is None or abs(d_ncc - d0) > self.blend_px:
                return fine
            return _Match(((d0 + d_ncc) / 2, gu, gv), fine.confidence, fine.reason, fine.face, True, fine.distinct)
        same_box = coarse_of_box is not None and np.array_equal(coarse_of_box.face, fine.face)
        coarse = coarse_of_box if same_box else self._coarse_match(pair, inner, fine.face)
        d0, gu, gv = fine.plane
        dc = coarse.plane[0]
        if coarse.reason != "ok" or coarse.confidence < self.blend_min_confidence or abs(dc - d0) > 3.0:
            return fine
        level = self._level(inner)
        if abs(dc - d0) > self.blend_px * 2.0 ** level:
            return _Match((dc, gu, gv), fine.confidence, fine.reason, fine.face, True, fine.distinct)
        d_sum, w_sum = d0 + 4.0 ** -level * dc, 1.0 + 4.0 ** -level
        gl, gr = pair.rows(inner[1], inner[3])
        d_ncc = None if _turned(gu, gv, inner) else _ncc_peak(gl, gr, inner, d0, 2, film=film)
        if d_ncc is not None and abs(d_ncc - d0) <= self.blend_px:
            d_sum, w_sum = d_sum + d_ncc, w_sum + 1.0
        d0 = d_sum / w_sum
        return _Match((d0, gu, gv), fine.confidence, fine.reason, fine.face, True, fine.distinct)

    def _gradient_checked(self, pair: "_Pair", blended: _Match, inner, film: FilmMask | None = None) -> _Match:
        """The blended depth checked against an NCC match of the final face's x-gradient images.

        Every estimate before it (the plane fit, the coarse search, the full-resolution NCC peak) matches
        grey levels, and on the depth tail of sim scenes 2000-2039 (face boxes) they err together: a sheet
        of stretch film hanging in front of the face (its milky mottle and its brightness are smooth, see-
        through, 1-10 px nearer; seed 2032 carton 47 was matched on the film, 27 cm near, all three
        estimates within 0.01 px of each other), droplets of condensation on one eye's window only, plain
        faces. The x-gradient (Sobel) of the two eyes keeps the sharp, vertical detail the depth is measured
        on and drops what is smooth (film, glare, mist, haze): its NCC peak is sharper, and on those scenes
        the closer one on printed faces, but on a plain face it follows noise (a peak NCC under 0.3). Hence:
        - a gradient peak of at least grad_min_ncc within blend_px of the blend is averaged in, weight
          grad_weight to the blend's 1;
        - one of at least grad_reject_ncc more than grad_reject_px from the blend means the face matches
          at two depths: the depth is not known, and the face is rejected as low-confidence (not guessed);
        - otherwise (a weak peak, or one at the end of the +-grad_radius_px search) the blend stands; so it
          does where the plane spans more than 1 px over the template (a turned face: a one-disparity
          template is biased there, as for the full-resolution peak in `_intensity_blend`; a planar face
          turned 20 degrees at 2.4 m came out 12 mm off with the gradient peak averaged in);
        - except on a face with film's marks (`film` given, film_confirm): there what is left after the mask
          may be the film's own haze, at the film's depth, so a blend the gradient match does not confirm is
          rejected as low-confidence. Seed 1011 carton 21 on the distorted rig with a measured calibration,
          a plain face at 2.33 m behind film, was located 37.9 cm near at 0.76 confidence; front boxes,
          `box-wide`, this rejects 4 / 4 / 3 of 241 / 270 / 251 faces on seeds 1000s / 2000s / 3000s.
        """
        if self.grad_radius_px <= 0:
            return blended
        d0, gu, gv = blended.plane
        gl, gr = pair.rows(inner[1] - 1, inner[3] + 1)
        peak = _gradient_peak(gl, gr, inner, d0, self.grad_radius_px, film)
        unconfirmed = _Match(blended.plane, 0.0, "low-confidence", blended.face, True, blended.distinct)
        must_confirm = film is not None and self.film_confirm  # what is left after the mask may be the film's
        if peak is None:
            return unconfirmed if must_confirm else blended
        d_grad, score = peak
        off = abs(d_grad - d0)
        if score >= self.grad_reject_ncc and off > self.grad_reject_px:
            return unconfirmed
        confirmed = score >= self.grad_min_ncc and off <= self.blend_px
        if confirmed and not _turned(gu, gv, inner):
            d0 = (d0 + self.grad_weight * d_grad) / (1.0 + self.grad_weight)
            return _Match((d0, gu, gv), blended.confidence, blended.reason, blended.face, True, blended.distinct)
        return unconfirmed if must_confirm and not confirmed else blended

    def _kept(self, fit: _Match, coarse: _Match, film: FilmMask | None = None) -> _Match:
        """The sub-pixel fit, or the coarse disparity when the fit left the coarse peak.

        Measured on front-face boxes of 40 sim scenes (265 faces): where the fit lands within 0.25 px of
        the coarse peak it is the closer one 57-73 % of the time; further out the coarse one is (58-69 %),
        and those fits hold the depth tail (stretch film over a face, condensation that differs between the
        eyes, a tilt gone wrong). Hence max_refine_shift_px = 0.25. Not where film marks the face (`_film`):
        the coarse search matched its marks too, and `_fit` keeps to the masked NCC peak instead.
        """
        if fit.reason != "ok" or coarse.reason != "ok" or film is not None:
            return fit
        if abs(fit.plane[0] - coarse.plane[0]) <= self.max_refine_shift_px:
            return fit
        return _Match(coarse.plane, fit.confidence, "ok", fit.face, True, fit.distinct)

    def _narrowed(self, gl, gr, xyxy, fit: _Match, refit) -> _Match:
        """Narrow the box to the front face under fit's plane, fit again there, and test for occluders."""
        xyxy = np.asarray(xyxy, np.float64)
        extent = face_extent(gl, gr, xyxy, fit.plane, self._geometry, self.extent)
        if extent.occluded:
            return _Match(_NO_PLANE, fit.confidence, "occluded", extent.xyxy_px, True, fit.distinct)
        face = extent.xyxy_px
        if not extent.narrowed:
            return _Match(fit.plane, fit.confidence, fit.reason, face, True, fit.distinct)
        moved = _moved(fit, xyxy, face)  # the first plane about the narrowed face's centre: where the refit starts
        again = refit(face, moved)
        if again.reason != "ok":
            return moved  # too little of the face left to fit alone: the first plane stands
        if again.confidence < 0.85 * fit.confidence:
            # The narrowed part alone matches clearly worse than the whole box did (a plain face, little
            # left): the first plane, moved to the narrowed face's centre, is the better estimate (on 20 sim
            # scenes taking the weaker refit instead located 6 fewer faces and doubled the depth p95).
            return moved
        return _Match(again.plane, again.confidence, "ok", face, True, fit.distinct)

    def _fit(self, gl, gr, xyxy, region, start: _Match, film: FilmMask | None = None) -> _Match:
        """Full-resolution NCC peak and plane fit of one template region, from a coarse match `start`, without
        the pixels film marks (`_film`) when given."""
        face = np.asarray(xyxy, np.float64)
        if region is None:
            return _Match(_NO_PLANE, 0.0, "too-small", face)
        d_int = _ncc_peak(gl, gr, region, start.plane[0], self.coarse_radius(region), film=film)
        if d_int is None:
            return _Match(_NO_PLANE, 0.0, "out-of-range", face)
        centre = ((face[0] + face[2]) / 2, (face[1] + face[3]) / 2)
        # The outline fallback's region takes in a margin around the carton (what lies behind it, at other
        # disparities): its fit uses the pixels inside the box only. On the front-face boxes of sim scenes
        # 1000-1039 the outline fits' depth error went from 1.73 to 1.18 cm mean (21 and 22 faces located).
        inside = face if region[0] < face[0] - 1 or region[2] > face[2] + 1 else None
        refined = _refine_plane(gl, gr, region, centre, d_int, select_px=inside, film=film)
        if refined is None:
            return _Match(_NO_PLANE, 0.0, "low-confidence", face)
        d_centre, gu, gv, ncc = refined
        if film is not None and abs(d_centre - d_int) > self.max_refine_shift_px:
            # Through film the fit has lost pixels and leaves the masked NCC peak as it leaves the coarse one
            # elsewhere (`_kept`): the peak is kept.
            d_centre, gu, gv = d_int, 0.0, 0.0
        if not self.d_min_px - 1 <= d_centre <= self.d_max_px + 1:
            return _Match(_NO_PLANE, 0.0, "out-of-range", face)
        distinct = start.distinct
        return _Match((d_centre, gu, gv), float(np.clip(ncc, 0, 1) * distinct),
                      "ok" if distinct >= 0.5 else "ambiguous", face, True, distinct)

    def _level(self, box) -> int:
        """Downscale level (factor 2**level) at which the box's template has about coarse_area_px pixels."""
        bx0, by0, bx1, by1 = box
        area = (bx1 - bx0) * (by1 - by0)
        return min(max(math.floor(0.5 * math.log2(max(area / self.coarse_area_px, 1.0)) + 0.5), 0), 3)

    def coarse_radius(self, box) -> int:
        """Full-resolution search radius (px) around a coarse disparity found at the box's level."""
        return 2 ** self._level(box) + 1

    def _coarse(self, pair: "_Pair", box) -> tuple[float, float, float] | None:
        """Disparity (full-res px, sub-pixel at its level) of the best NCC peak, its NCC, its distinctiveness.

        Works on the box's rows only: the template and the right-eye strip are cut out, made grey and
        downscaled by 2**level, so nothing is computed for the rest of the image. The compiled kernel
        (edge_runtime.fastpath) does the whole search in one call; `_coarse_scores` is its reference.
        """
        call = self._coarse_call(pair, box)
        if call is None:
            return None
        args, factor = call
        if factor is None:
            return self._scored(*_coarse_scores(pair, *args))
        d, c1, c2 = self._kernels.coarse(*args)
        return self._scored(d * factor, c1, c2)

    @staticmethod
    def _scored(d: float, c1: float, c2: float) -> tuple[float, float, float]:
        """(disparity, best NCC, runner-up NCC) -> (disparity, best NCC, distinctiveness)."""
        # Distinct when the runner-up is clearly lower; a repeated carton scores (nearly) the same.
        distinct = min(max((c1 - max(c2, 0.0)) / 0.15, 0.0), 1.0) if c1 > 0 else 0.0
        return d, c1, distinct

    def _coarse_call(self, pair: "_Pair", box) -> tuple[tuple, float | None] | None:
        """What the coarse search of a box runs, having rectified what it reads: None when the disparity range
        is empty; else (the kernel's arguments, the factor its disparity is scaled by), or, where the
        kernels are not used, (_coarse_scores's arguments after the pair, None)."""
        h, w = pair.shape
        level = self._level(box)
        s = 2 ** level
        tx0, ty0, tx1, ty1 = (int(round(v / s)) for v in box)
        tx1, ty1 = min(tx1, w // s), min(ty1, h // s)
        if tx1 - tx0 < 4 or ty1 - ty0 < 4:
            s = 1
            tx0, ty0, tx1, ty1 = box
        dmin = math.floor(self.d_min_px / s)  # (math, not numpy: Python floats, a numpy call each paid cold)
        dmax = min(math.ceil(self.d_max_px / s), tx0)  # the right image has no pixels further left
        if dmax - dmin < 2:
            return None
        return self._search_args(pair, tx0, ty0, tx1, ty1, s, dmin, dmax)

    def _search_args(self, pair: "_Pair", tx0: int, ty0: int, tx1: int, ty1: int, s: int, dmin: int,
                     dmax: int) -> tuple[tuple, float | None]:
        """The search of level box (tx0, ty0, tx1, ty1) at scale s over dmax..dmin as it runs, having
        rectified what it reads: (the kernel's arguments, the factor its disparity is scaled by), or, where
        the kernels are not used, (_coarse_scores's arguments after the pair, None)."""
        if self._kernels is not None and pair.half is not None and s >= 2:
            hs = s // 2  # the half-size pair: the same level grid, half the averaging
            pair.half[1].ensure(ty0 * hs, ty1 * hs, (tx0 - dmax) * hs, (tx1 - dmin) * hs)
            return (pair.half[0], pair.half[1].image, tx0, ty0, tx1, ty1, hs, dmin, dmax), 2.0
        if self._kernels is not None and pair.images[0].ndim == 3:
            pair.need(0, ty0 * s, ty1 * s, tx0 * s, tx1 * s)  # what the kernel reads of each eye
            pair.need(1, ty0 * s, ty1 * s, (tx0 - dmax) * s, (tx1 - dmin) * s)
            return (*pair.images, tx0, ty0, tx1, ty1, s, dmin, dmax), 1.0
        return (tx0, ty0, tx1, ty1, s, dmin, dmax), None

    # --- dense ----------------------------------------------------------------------------------

    def _dense(self, gl: np.ndarray, gr: np.ndarray) -> np.ndarray:
        """SGBM disparity (full-res px, NaN invalid) computed on a downscaled pair."""
        s = self.sgbm_scale
        small_l = cv2.resize(gl, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        small_r = cv2.resize(gr, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        if self._sgbm is None:
            dmin = int(np.floor(self.d_min_px * s))
            ndisp = int(np.ceil((self.d_max_px - self.d_min_px) * s / 16.0)) * 16
            block = 5
            self._sgbm = cv2.StereoSGBM_create(
                minDisparity=dmin, numDisparities=max(16, ndisp), blockSize=block,
                P1=8 * block * block, P2=32 * block * block, uniquenessRatio=10,
                speckleWindowSize=100, speckleRange=2, disp12MaxDiff=1, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
            )
        raw = self._sgbm.compute(small_l, small_r).astype(np.float32) / 16.0
        raw[raw < self._sgbm.getMinDisparity()] = np.nan
        return raw / s

    def _sgbm_box(self, pair: "_Pair", dmap: np.ndarray, xyxy, refine: bool) -> _Match:
        """The dense plane of one box; with refine, narrowed to the front face and fitted again there."""
        h, w = pair.shape
        face = np.asarray(xyxy, np.float64)
        why = self._check_box(xyxy, w, h)
        if why != "ok":
            return _Match(_NO_PLANE, 0.0, why, face)
        fit = self._box_from_dense(dmap, face)
        if not refine or fit.reason != "ok" or not self.narrow:
            return _Match(fit.plane, fit.confidence, fit.reason, face, refine, fit.distinct)
        gl, gr = pair.whole()
        return self._narrowed(gl, gr, face, fit, lambda box, start: self._box_from_dense(dmap, box))

    def _box_from_dense(self, dmap: np.ndarray, xyxy) -> _Match:
        s = self.sgbm_scale
        h, w = dmap.shape
        face = np.asarray(xyxy, np.float64)
        x0, y0, x1, y1 = xyxy
        cx, cy, bw, bh = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
        inner = _clip_box(tuple(v * s for v in (cx - self.inner_frac * bw / 2, cy - self.inner_frac * bh / 2,
                                                cx + self.inner_frac * bw / 2, cy + self.inner_frac * bh / 2)), w, h)
        if inner is None:
            return _Match(_NO_PLANE, 0.0, "too-small", face)
        patch = dmap[inner[1]:inner[3], inner[0]:inner[2]]
        rows, cols = np.nonzero(np.isfinite(patch))
        if rows.size < 0.1 * patch.size or rows.size < 8:
            return _Match(_NO_PLANE, float(rows.size / max(patch.size, 1)), "low-texture", face)
        d = patch[rows, cols]
        med = float(np.median(d))
        inlier = np.abs(d - med) < 1.0 / s
        # A plane through the inliers, in full-resolution pixels around the box centre.
        u = (cols[inlier] + inner[0] + 0.5) / s - 0.5 - cx
        v = (rows[inlier] + inner[1] + 0.5) / s - 0.5 - cy
        A = np.column_stack([np.ones(u.size), u, v])
        coef, *_ = np.linalg.lstsq(A, d[inlier], rcond=None)
        confidence = float(rows.size / patch.size) * float(inlier.mean())
        return _Match((float(coef[0]), float(coef[1]), float(coef[2])), confidence, "ok", face, False, 1.0)


def _moved(fit: _Match, from_xyxy, to_xyxy) -> _Match:
    """fit's plane taken from the centre of box from_xyxy (4,) to the centre of to_xyxy, now its face."""
    d0, gu, gv = fit.plane
    du = (to_xyxy[0] + to_xyxy[2] - from_xyxy[0] - from_xyxy[2]) / 2
    dv = (to_xyxy[1] + to_xyxy[3] - from_xyxy[1] - from_xyxy[3]) / 2
    return _Match((d0 + gu * du + gv * dv, gu, gv), fit.confidence, fit.reason, np.asarray(to_xyxy, np.float64), True,
                  fit.distinct)


class _Pair:
    """One rectified pair, made grey only where a box needs it: crops for the coarse search, rows for the fit.

    An eye may be a rectify.LazyEye: what is read of it is rectified first (`need`), and only that.
    """

    def __init__(self, left: np.ndarray | LazyEye, right: np.ndarray | LazyEye,
                 half: tuple[np.ndarray, LazyEye] | None = None):
        self.half = half
        self._lazy = tuple(e if isinstance(e, LazyEye) else None for e in (left, right))
        self.images = tuple(e.image if isinstance(e, LazyEye) else e for e in (left, right))
        self.shape = self.images[0].shape[:2]
        self._grey: list[np.ndarray | None] = [None, None]
        self._done = np.zeros(self.shape[0], bool)

    def need(self, eye: int, r0: int, r1: int, c0: int, c1: int) -> None:
        """Rows [r0, r1) x columns [c0, c1) of one eye are about to be read: rectify them if the eye is lazy."""
        if self._lazy[eye] is not None:
            self._lazy[eye].ensure(r0, r1, c0, c1)

    def crop(self, eye: int, r0: int, r1: int, c0: int, c1: int, s: int) -> np.ndarray:
        """Grey crop [r0, r1) x [c0, c1) of one eye (0 left, 1 right), downscaled by s; inside the image."""
        self.need(eye, r0, r1, c0, c1)
        part = self.images[eye][r0:r1, c0:c1]
        if s == 1:
            return _gray(part)
        # Downscaled first, then grey: both are linear, so this differs only in rounding, and cvtColor then
        # reads s*s times fewer pixels (it was 0.5 of the coarse pass's 1.7 ms a frame, resize 0.1).
        return _gray(cv2.resize(part, ((c1 - c0) // s, (r1 - r0) // s), interpolation=cv2.INTER_AREA))

    def rows(self, r0: int, r1: int) -> tuple[np.ndarray, np.ndarray]:
        """Full-size grey images (H, W) uint8 of both eyes, valid on rows [r0, r1) (clipped to the image)."""
        h = self.shape[0]
        r0, r1 = max(r0, 0), min(r1, h)
        for eye in (0, 1):
            self.need(eye, r0, r1, 0, self.shape[1])
        if self.images[0].ndim == 2:
            return self.images[0], self.images[1]
        if self._grey[0] is None:
            self._grey = [np.zeros(self.shape, np.uint8), np.zeros(self.shape, np.uint8)]
        todo = np.flatnonzero(~self._done[r0:r1])
        if len(todo):
            a, b = r0 + todo[0], r0 + todo[-1] + 1
            for eye in (0, 1):
                cv2.cvtColor(self.images[eye][a:b], cv2.COLOR_BGR2GRAY, dst=self._grey[eye][a:b])
            self._done[a:b] = True
        return self._grey[0], self._grey[1]

    def whole(self) -> tuple[np.ndarray, np.ndarray]:
        """Both eyes grey, every row."""
        return self.rows(0, self.shape[0])


# --- helpers (image-level) ------------------------------------------------------------------------

def _gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) BGR or (H, W) -> (H, W) uint8 grey. The searches run on uint8 (cheaper); the sub-pixel fit
    converts only its own crops to float (cv2.remap of uint8 would round its output to whole grey levels)."""
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def _cut_off(xyxy, w: float, h: float, edge_px: float = 1.0) -> bool:
    """True when the box reaches the image border: the face may go on outside, so its centre is unknown."""
    x0, y0, x1, y1 = xyxy
    return bool(x0 <= edge_px - 0.5 or y0 <= edge_px - 0.5 or x1 >= w - 0.5 - edge_px or y1 >= h - 0.5 - edge_px)


def _clip_box(box, w: int, h: int) -> tuple[int, int, int, int] | None:
    x0, y0, x1, y1 = box
    # Python scalars, not np.clip: this runs a few times per box on every frame, and numpy's scalar call
    # overhead was a tenth of the coarse pass.
    x0, y0 = min(max(math.floor(x0), 0), w), min(max(math.floor(y0), 0), h)
    x1, y1 = min(max(math.ceil(x1), 0), w), min(max(math.ceil(y1), 0), h)
    if x1 - x0 < 6 or y1 - y0 < 6:
        return None
    return x0, y0, x1, y1


def _turned(gu: float, gv: float, box) -> bool:
    """True when a disparity plane with slopes (gu, gv) px/px spans more than 1 px over box (x0, y0, x1, y1): a
    template matched at one disparity is biased on such a face, so its NCC peaks are left out there."""
    return abs(gu) * (box[2] - box[0]) + abs(gv) * (box[3] - box[1]) > 1.0


def _coarse_scores(pair: "_Pair", tx0: int, ty0: int, tx1: int, ty1: int, s: int, dmin: int,
                   dmax: int) -> tuple[float, float, float]:
    """The coarse search of box (tx0, ty0, tx1, ty1) at scale s (level px) over disparities dmax..dmin: the
    best NCC peak's disparity (full-res px, parabolic sub-sample), its NCC, and the best OTHER local peak's
    (not the best's shoulders, within 2 samples; the lowest score if there is none). The reference of
    edge_runtime._fastpath.coarse."""
    template = pair.crop(0, ty0 * s, ty1 * s, tx0 * s, tx1 * s, s)
    strip = pair.crop(1, ty0 * s, ty1 * s, (tx0 - dmax) * s, (tx1 - dmin) * s, s)
    scores = cv2.matchTemplate(strip, template, cv2.TM_CCOEFF_NORMED).ravel()  # index k -> d = dmax - k
    k = int(scores.argmax())
    c1 = float(scores[k])
    inner = scores[1:-1]
    peak = (inner >= scores[:-2]) & (inner >= scores[2:])  # local maxima, index i -> score i + 1
    peak[max(k - 3, 0):k + 2] = False  # not the best peak's own shoulders (|i - k| <= 2)
    c2 = float(inner.max(where=peak, initial=-np.inf)) if peak.any() else float(scores.min())
    return float((dmax - (k + _parabola(scores, k))) * s), c1, c2


def _parabola(scores: np.ndarray, k: int) -> float:
    """Sub-sample offset (-0.5..0.5) of a peak at index k from a parabola through it and its neighbours."""
    if 0 < k < len(scores) - 1:
        a, b, c = scores[k - 1], scores[k], scores[k + 1]
        denom = a - 2 * b + c
        if denom < 0:
            return float(min(max(0.5 * (a - c) / denom, -0.5), 0.5))
    return 0.0


# Specular streaks of loose stretch film: bright, thin lines of the sheet's folds, near horizontal (the film
# hangs from the wrap), 0.4-2 cm thick, crossing the whole sheet, so the face's inner part from side to side.
# The line's tilt, px/px, in steps of 0.075 (steps of 0.05 here and of 0.02 for the edges moved no figure).
STREAK_SLOPES = np.linspace(-0.15, 0.15, 5)
STREAK_MAX_THICK_M = 0.02
# How much nearer than the face a sheet of film may hang, px of disparity: 1-4 cm in front of the stack, and
# up to 10 px nearer than a back-row face.
FILM_MAX_SHIFT_PX = 10.0


@dataclass(frozen=True)
class FilmMask:
    """Pixels of a region the film's marks cover (`film_streaks`, `film_edges`): mask (h, w) bool at x0, y0."""

    x0: int
    y0: int
    mask: np.ndarray  # (h, w) bool

    def over(self, box) -> np.ndarray:
        """The mask on box (x0, y0, x1, y1) px, (y1 - y0, x1 - x0) bool, False outside this region."""
        bx0, by0, bx1, by1 = (int(v) for v in box)
        out = np.zeros((by1 - by0, bx1 - bx0), bool)
        h, w = self.mask.shape
        ax0, ay0 = max(bx0, self.x0), max(by0, self.y0)
        ax1, ay1 = min(bx1, self.x0 + w), min(by1, self.y0 + h)
        if ax1 > ax0 and ay1 > ay0:
            part = self.mask[ay0 - self.y0:ay1 - self.y0, ax0 - self.x0:ax1 - self.x0]
            out[ay0 - by0:ay1 - by0, ax0 - bx0:ax1 - bx0] = part
        return out


def film_streaks(gl: np.ndarray, region, thick_px: float, min_contrast: float = 8.0,
                 min_cover: float = 0.7) -> np.ndarray | None:
    """The bright near-horizontal lines across region (x0, y0, x1, y1) of the grey left image, or None.

    A vertical white top-hat (a structuring element taller than thick_px, the thickest streak at the face's
    depth) keeps what is brighter than the rows above and below it by min_contrast; a line of STREAK_SLOPES
    along which at least min_cover of the region's columns are so bright is a streak. A carton's own print
    does not do that: its words and labels are narrower than the face, and the bright gaps between lines of
    text are broken by the letters. Searched on the region averaged down to SEARCH_PX columns (the lines
    are near horizontal: the columns average, and the noise with them). Returns the streaks' pixels (h, w)
    bool, or None when there is none.
    """
    x0, y0, x1, y1 = region
    h, w = y1 - y0, x1 - x0
    kv = int(np.ceil(thick_px)) + 3 | 1
    if h < kv + 2 or w < 16:
        return None
    n = min(w, SEARCH_PX)
    narrow = cv2.resize(gl[y0:y1, x0:x1], (n, h), interpolation=cv2.INTER_AREA)  # (h, n) uint8
    top = cv2.morphologyEx(narrow, cv2.MORPH_TOPHAT, np.ones((kv, 1), np.uint8))
    hits = _lines(cv2.threshold(top, min_contrast, 255, cv2.THRESH_BINARY)[1], STREAK_SLOPES * (w / n), min_cover)
    if not hits:
        return None
    line = np.zeros((h, w), np.uint8)
    u = np.arange(w)
    for slope, rows in hits:
        v = np.rint(rows[:, None] + slope * n / w * (u - (w - 1) / 2)[None, :]).astype(int)  # (lines, w)
        inside = (v >= 0) & (v < h)
        line[v[inside], np.broadcast_to(u, v.shape)[inside]] = 1
    # The streak's full thickness (its bright pixels about the line), and 2 px more: the right eye sees the
    # film shifted along the line, so a tilted streak lands a little higher or lower there.
    bright = cv2.threshold(cv2.resize(top, (w, h), interpolation=cv2.INTER_NEAREST), min_contrast, 1,
                           cv2.THRESH_BINARY)[1]  # (h, w) uint8 0/1
    band = cv2.dilate(line, np.ones((kv, 3), np.uint8)) & bright
    return cv2.dilate(band, np.ones((5, 1), np.uint8)).astype(bool)


EDGE_SLOPES = np.linspace(-0.04, 0.04, 3)  # px/px, dx/dy: a sheet hangs plumb
SEARCH_PX = 48  # both searches average the region down to this many px along their lines
LINE_PIECES = 16  # and count a line on this many pieces of it


def film_edges(gl: np.ndarray, region, film_shift_px: float, min_step: float = 2.5,
               min_cover: float = 0.8) -> np.ndarray | None:
    """Columns (w,) bool of region (x0, y0, x1, y1) near a film sheet's vertical edge, or None.

    The sheet's side edge is a step in brightness (the film's haze starts) running straight down the whole
    face; a carton's print, label or tape is shorter. A near-vertical line of EDGE_SLOPES along which at least
    min_cover of the rows step by min_step grey levels a px is such an edge (searched on the region averaged
    down to SEARCH_PX rows). The columns masked are those the edge covers in either eye for a film up to
    film_shift_px nearer: in the right image it lies that much further left against the face (left of the
    edge in the template's coordinates).
    """
    x0, y0, x1, y1 = region
    h, w = y1 - y0, x1 - x0
    if h < 16 or w < 8:
        return None
    n = min(h, SEARCH_PX)
    short = cv2.resize(gl[y0:y1, x0:x1], (w, n), interpolation=cv2.INTER_AREA)  # (n, w) uint8
    gx = cv2.convertScaleAbs(cv2.Sobel(short, cv2.CV_16S, 1, 0), alpha=1 / 8.0)  # |d/dx|, grey levels / px
    hits = _lines(cv2.threshold(gx, min_step, 255, cv2.THRESH_BINARY)[1].T, EDGE_SLOPES * (h / n), min_cover)
    if not hits:
        return None
    cols = np.zeros(w, bool)
    for _slope, found in hits:
        for c in found:
            cols[max(c - int(np.ceil(film_shift_px)) - 3, 0):c + 4] = True
    return cols


def _lines(binary: np.ndarray, slopes: np.ndarray, min_cover: float) -> list[tuple[float, np.ndarray]]:
    """Straight lines v = r + slope (u - uc) across binary (h, w) uint8 0/255 (one per row r) on which at
    least min_cover of the pixels are set: [(slope, rows r)], only the slopes that have any.

    Counted on LINE_PIECES pieces of the width, each the share of its pixels set on the line's row (or one
    beside it) at the piece's centre: within a piece the line drifts under a px.
    """
    h, w = binary.shape
    k = min(w, LINE_PIECES)
    reach = int(np.ceil(np.abs(slopes).max() * w / 2)) + 1
    pieces = cv2.dilate(cv2.resize(binary, (k, h), interpolation=cv2.INTER_AREA), np.ones((3, 1), np.uint8))
    padded = cv2.copyMakeBorder(pieces, reach, reach, 0, 0, cv2.BORDER_CONSTANT, value=0)  # (h + 2 reach, k)
    centres = (np.arange(k) + 0.5) * w / k - w / 2
    shift = np.rint(np.asarray(slopes)[:, None] * centres[None, :]).astype(np.intp)  # (slopes, k)
    rows = np.arange(reach, h + reach)[None, :, None] + shift[:, None, :]  # (slopes, h, k)
    share = padded[rows, np.arange(k)].sum(axis=2, dtype=np.int32) / (255.0 * k)  # (slopes, h)
    which, where = np.nonzero(share >= min_cover)
    return [(float(slopes[i]), where[which == i]) for i in np.unique(which)]


def _ncc_peak(gl: np.ndarray, gr: np.ndarray, box, d_guess: float, radius: int,
              max_area_px: int = 12000, film: FilmMask | None = None) -> float | None:
    """Full-resolution NCC over d_guess +- radius, with a parabola through the peak (px), or None; the
    pixels the film marks (`FilmMask`) are left out of the template."""
    x0, y0, x1, y1 = box
    # The central part is plenty for the integer peak; the plane fit uses the whole region.
    cw, ch = x1 - x0, y1 - y0
    keep = min(1.0, float(np.sqrt(max_area_px / (cw * ch))))
    x0, x1 = int(x0 + (1 - keep) * cw / 2), int(x1 - (1 - keep) * cw / 2)
    y0, y1 = int(y0 + (1 - keep) * ch / 2), int(y1 - (1 - keep) * ch / 2)
    d_hi = min(int(np.ceil(d_guess)) + radius, x0)  # the right image has no pixels left of x = 0
    d_lo = max(0, int(np.floor(d_guess)) - radius)
    if d_hi - d_lo < 2:
        return None
    scores = _match(gr[y0:y1, x0 - d_hi: x1 - d_lo], gl[y0:y1, x0:x1], film, (x0, y0, x1, y1))
    k = int(np.argmax(scores))  # index k -> d = d_hi - k
    return float(d_hi - (k + _parabola(scores, k)))


def _match(strip: np.ndarray, template: np.ndarray, film: FilmMask | None, box) -> np.ndarray:
    """cv2.matchTemplate TM_CCOEFF_NORMED scores (flat) of template along strip, without the pixels of box (the
    template's place in the left image) that the film marks; all of them when it marks over half (the film is
    then most of what there is)."""
    keep = None if film is None else ~film.over(box)
    if keep is None or keep.all() or keep.mean() < 0.5:
        return cv2.matchTemplate(strip, template, cv2.TM_CCOEFF_NORMED).ravel()
    scores = cv2.matchTemplate(strip.astype(np.float32), template.astype(np.float32), cv2.TM_CCOEFF_NORMED,
                               mask=keep.astype(np.float32)).ravel()
    return np.nan_to_num(scores, nan=-1.0, posinf=-1.0, neginf=-1.0)


def _gradient_peak(gl: np.ndarray, gr: np.ndarray, box, d_guess: float, radius: int,
                   film: FilmMask | None = None) -> tuple[float, float] | None:
    """NCC of the two eyes' x-gradient (Sobel) images over round(d_guess) +- radius px on box (x0, y0, x1, y1):
    the peak's disparity (parabola through it, px) and its NCC; None when the peak is at an end of the
    search (the match lies further out) or the search leaves the image."""
    x0, y0, x1, y1 = box
    di = int(round(d_guess))
    d_hi, d_lo = di + radius, di - radius
    h, w = gl.shape[:2]
    if x0 - d_hi - 1 < 0 or d_lo < 0 or y0 < 1 or y1 + 1 > h or x1 + 1 > w:
        return None
    # Sobel on the crops with a 1 px border, so the inner part's gradients are the whole image's.
    left = cv2.Sobel(gl[y0 - 1:y1 + 1, x0 - 1:x1 + 1].astype(np.float32), cv2.CV_32F, 1, 0)[1:-1, 1:-1]
    right = cv2.Sobel(gr[y0 - 1:y1 + 1, x0 - d_hi - 1:x1 - d_lo + 1].astype(np.float32), cv2.CV_32F, 1, 0)[1:-1, 1:-1]
    scores = _match(right, left, film, box)  # index k -> d = d_hi - k
    k = int(np.argmax(scores))
    if k == 0 or k == len(scores) - 1:
        return None
    return float(d_hi - (k + _parabola(scores, k))), float(scores[k])


def _refine_plane(gl: np.ndarray, gr: np.ndarray, box, centre_px, d_init: float, iterations: int = 6,
                  n_px: int = 1500, select_px=None,
                  film: FilmMask | None = None) -> tuple[float, float, float, float] | None:
    """Gauss-Newton for the face's disparity plane d(u, v) = d0 + gu (u - uc) + gv (v - vc).

    Uses the n_px template pixels with the strongest horizontal gradient (flat pixels carry no disparity
    information, only noise), inside select_px (x0, y0, x1, y1) when given, and the template's own
    gradient as the Jacobian (it equals the warped right image's at convergence, and stays fixed, so each
    iteration is one small remap). Both sides are
    normalized every iteration, so a gain or offset between the eyes does not bias the fit. The pixels the
    film marks (`FilmMask`) are not used: they are the film's, at another depth.
    Returns (d0, gu, gv, final NCC), or None if it diverged.
    """
    x0, y0, x1, y1 = box
    cx, cy = centre_px
    tmpl = gl[y0:y1, x0:x1].astype(np.float32)
    # The right image's part the warp can reach: the box's rows, from d_init + a margin left of it.
    c0 = max(0, int(np.floor(x0 - d_init)) - 16)
    right = gr[y0:y1, c0:x1].astype(np.float32)
    tx = cv2.Sobel(tmpl, cv2.CV_32F, 1, 0, ksize=3) / 8.0  # d/dx, grey levels per px
    strength = np.abs(tx[1:-1, 1:-1])
    if select_px is not None:
        sx0, sy0, sx1, sy1 = (int(round(v)) - o for v, o in zip(select_px, (x0 + 1, y0 + 1, x0 + 1, y0 + 1)))
        keep = np.zeros(strength.shape, bool)
        keep[max(sy0, 0):max(sy1, 0), max(sx0, 0):max(sx1, 0)] = True
        strength = np.where(keep, strength, -1.0)
    usable = strength.size if select_px is None else int(np.count_nonzero(keep))
    if film is not None:
        on = film.over((x0 + 1, y0 + 1, x1 - 1, y1 - 1))
        usable -= int(np.count_nonzero(on & (strength >= 0)))
        strength = np.where(on, -1.0, strength)
    flat_tx = strength.ravel()
    k = min(n_px, usable)
    if k < 8:
        return None
    idx = np.argpartition(flat_tx, flat_tx.size - k)[flat_tx.size - k:]
    rows, cols = np.divmod(idx, tx.shape[1] - 2)
    rows, cols = rows + 1, cols + 1
    xs = (cols + x0).astype(np.float32)
    ys = (rows + y0).astype(np.float32).reshape(1, -1)
    t = tmpl[rows, cols].astype(np.float64)
    t_mu, t_sd = t.mean(), t.std() + 1e-6
    t = (t - t_mu) / t_sd
    jx = -tx[rows, cols].astype(np.float64) / t_sd  # d/dd of the normalized I(x - d) at convergence
    du = (xs - cx) / max(x1 - x0, 1)
    dv = (ys.ravel() - cy) / max(y1 - y0, 1)
    J = jx[:, None] * np.column_stack([np.ones(k), du, dv])  # (k, 3)
    p = np.array([d_init, 0.0, 0.0])
    ncc = -1.0
    for _ in range(iterations):
        map_x = (xs - (p[0] + p[1] * du + p[2] * dv)).astype(np.float32).reshape(1, -1)
        if map_x.min() < 0:
            return None
        # Cubic, not linear: linear interpolation smooths more at half-pixel shifts, biasing the peak
        # toward whole pixels.
        warped = cv2.remap(right, map_x - c0, ys - y0, cv2.INTER_CUBIC,
                           borderMode=cv2.BORDER_REPLICATE).ravel().astype(np.float64)
        wn = (warped - warped.mean()) / (warped.std() + 1e-6)
        r = wn - t
        ncc = 1.0 - 0.5 * float(np.mean(r * r))  # = NCC of the two normalized samples
        scale = 1.2533 * np.mean(np.abs(r)) + 1e-6  # sigma from the mean absolute residual
        # Huber at 1.0 sigma: glare and occluders weigh less. Against 1.5, on sim scenes 1000-1039 and
        # 2000-2039 it took 0.00-0.05 cm off the 3D mean and p95 of true and of face boxes, none worse.
        wts = np.minimum(1.0, 1.0 * scale / (np.abs(r) + 1e-12))
        JW = J * wts[:, None]
        try:
            delta = -np.linalg.solve(JW.T @ J + 1e-6 * np.eye(3), JW.T @ r)
        except np.linalg.LinAlgError:
            return None
        delta[0] = np.clip(delta[0], -1.0, 1.0)
        p += delta
        if abs(delta[0]) < 5e-3:
            break
    if abs(p[0] - d_init) > 3.0:
        return None
    return float(p[0]), float(p[1] / max(x1 - x0, 1)), float(p[2] / max(y1 - y0, 1)), ncc
