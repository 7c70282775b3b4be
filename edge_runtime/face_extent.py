"""The front face inside a detection box: narrowing to the face's own outline, and the occlusion test.

A carton's box (the detector's, or the sim's visible box) takes in every visible face: the top face of a
top-layer carton seen from above, a side face at a row's end, and whatever else shares its rows. Its centre
is then not the front face's centre. The front face is a plane, and its disparity plane is known (the
locate stage's fit), so each box side is tested with two hypotheses along its rows (or columns):

  - the face reaches that side: every row band matches at the front plane's disparity (residual 0);
  - a crease at row v_c: beyond it lies the carton's own top (or side) face, a plane at right angles to
    the front through the crease line, whose disparity the geometry predicts exactly (horizontal for the
    top, vertical for the sides, world up from T_world_cam), or any other surface at a different depth.

Each row band (band_px rows x the face's central columns, x-gradient images, so horizontal edges, which
carry no disparity, drop out) gets a cost curve 1 - NCC over residual disparities dmin..dmax relative to
the front plane. The crease is the v_c that minimizes the summed cost of the rows under its hypothesis
(the 'other surface' label pays `other_penalty` per row: a free minimum over many residuals is lower
than the one at 0 by chance), less a bonus for a shading step there (two faces of one carton, or two
cartons, are lit apart), counted only where the rows beyond match no better on the front plane than
off it (`edge_front_tolerance`): print inside a face has steps too. Columns first (over the face's
central rows), then rows (over the narrowed columns), then columns again if the rows moved a lot.

Occlusion: a strip just outside a side that was not narrowed, matching clearly NEARER than the face
(residual >= `near_px`, up to `near_max_px`, the strip's lines agreeing, and not explained by a surface
meeting the face at that edge), means something in front bounds the visible part there, so the face's
true extent, and its centre, are unknown.

    extent = face_extent(gl, gr, xyxy_px, plane, geometry)   # extent.xyxy_px, extent.occluded
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

SIDES = ("left", "top", "right", "bottom")


@dataclass(frozen=True)
class ExtentConfig:
    """Tuning of the narrowing and the occlusion test; chosen on sim scenes 1000-1019 (`calib locate-bench`)."""

    band_px: int = 5  # rows (columns) per cost band: fewer is noisier, more smears the crease
    dmin_px: int = -24  # residual disparities searched, relative to the front plane
    dmax_px: int = 8
    other_penalty: float = 0.2  # per band, for the 'any other surface' label (see the module docstring)
    other_min_px: int = 2  # 'other surface' means a residual at least this far from the plane
    min_gain: float = 0.5  # summed cost a crease must save over 'no crease'
    max_cut: float = 0.6  # a crease lies in the outer part of the box: at most this fraction from a side
    min_keep: float = 0.35  # and the two of an axis leave at least this fraction of it (see _kept_span)
    margin_px: int = 8  # rows and columns read around the box (level px)
    strip_px: tuple[int, int] = (2, 14)  # the occlusion test's strip: this far beyond a side, full-res px
    edge_weight: float = 3.0  # weight of the shading step at a crease (two faces of one carton are lit apart)
    edge_cap: float = 2.0  # the step counts up to this (in the face's spread): the box's own edge, the carton
    # against what is behind it, steps far more than a crease and would hold a crease next to it
    edge_front_tolerance: float = 0.05  # per line: how front-like the lines beyond a crease may match
    passes: int = 2  # columns, rows, and columns again when the rows moved a lot
    work_area_px: int = 6000  # a larger box is downscaled 2x or 4x to about this many pixels
    near_px: float = 2.0  # a strip this much nearer than the face (disparity px) occludes it
    near_margin: float = 0.15  # and matches that much better (cost) there than at the face's depth or behind
    near_ncc: float = 0.7  # with at least this NCC
    near_agree: float = 0.6  # the share of the strip's lines whose best residual is the strip's (within 1)
    near_max_px: int = 48  # nearest residual the occlusion test searches (a carton 0.5 m nearer at 1.2 m: ~30)


@dataclass(frozen=True)
class FaceExtent:
    """The front face's box (4,) left rectified px, the sides moved in, and the sides found occluded."""

    xyxy_px: np.ndarray
    narrowed: tuple[str, ...]
    occluded: tuple[str, ...]


class RectGeometry:
    """Planes in the left rectified frame and their disparity maps, from Q and the world's up direction."""

    def __init__(self, Q: np.ndarray, up_rect: np.ndarray):
        self.Q = np.asarray(Q, np.float64)
        # Q maps (u, v, d, 1) to (A(u, v), W(d)) with A linear in u, v and independent of d (OpenCV's Q).
        assert np.allclose(self.Q[:3, 2], 0.0), "Q's first three rows must not depend on the disparity"
        self.up = np.asarray(up_rect, np.float64) / np.linalg.norm(up_rect)

    def point(self, u, v, d) -> np.ndarray:
        """Rectified pixels and disparities (N,) -> points (N, 3) m."""
        u, v, d = (np.asarray(x, np.float64).reshape(-1) for x in (u, v, d))
        hom = np.column_stack([u, v, d, np.ones(len(u))]) @ self.Q.T
        return hom[:, :3] / hom[:, 3:4]

    def disparity(self, n: np.ndarray, c, u, v) -> np.ndarray:
        """Disparity of the plane n . X = c at pixels (u, v) (broadcast); c may be (K, 1) for K planes."""
        Q = self.Q
        a = (n[..., 0] * Q[0, 0] + n[..., 1] * Q[1, 0] + n[..., 2] * Q[2, 0]) * u \
            + (n[..., 0] * Q[0, 1] + n[..., 1] * Q[1, 1] + n[..., 2] * Q[2, 1]) * v \
            + (n[..., 0] * Q[0, 3] + n[..., 1] * Q[1, 3] + n[..., 2] * Q[2, 3])
        return (a / c - Q[3, 3]) / Q[3, 2]

    def front_plane(self, plane, uc: float, vc: float) -> tuple[np.ndarray, float]:
        """(n, c) of the disparity plane d = d0 + gu (u - uc) + gv (v - vc); n faces the camera."""
        d0, gu, gv = plane
        u = np.array([uc, uc + 50.0, uc])
        v = np.array([vc, vc, vc + 50.0])
        P = self.point(u, v, d0 + gu * (u - uc) + gv * (v - vc))
        n = np.cross(P[1] - P[0], P[2] - P[0])
        n /= np.linalg.norm(n)
        if n @ P[0] > 0:
            n = -n
        return n, float(n @ P[0])


def face_extent(gl: np.ndarray, gr: np.ndarray, xyxy_px, plane, geometry: RectGeometry,
                config: ExtentConfig = ExtentConfig()) -> FaceExtent:
    """Narrow a box (4,) to its front face and test its sides for occluders; gl, gr (H, W) uint8 grey.

    plane = (d0, gu, gv) about the box centre, rectified px. Only the box's rows (and the strips around it)
    of gl, gr are read. A large box is worked on downscaled (INTER_AREA) so it has about `work_area_px`
    pixels: the cost is then the same for every box, and a crease is still placed to about a pixel.
    """
    cfg = config
    h, w = gl.shape
    box = np.asarray(xyxy_px, np.float64)
    x0, y0, x1, y1 = box
    n, c = geometry.front_plane(plane, (x0 + x1) / 2, (y0 + y1) / 2)
    right_dir = np.cross(n, geometry.up)  # horizontal, in the face
    right_dir /= np.linalg.norm(right_dir)
    if right_dir[0] < 0:
        right_dir = -right_dir
    s = _scale(box, cfg)
    # The crop: the box's rows and a margin; columns from the right eye's view of the box's left edge
    # (its disparity plus the residuals searched) to past the box's right edge.
    pad = (cfg.margin_px + 4) * s
    d_left = float(geometry.disparity(n, c, x0, (y0 + y1) / 2))
    r0, r1 = reach_rows(box, cfg)
    r0, r1 = max(r0, 0), min(r1, h)
    c0 = max(int(np.floor(x0 - max(d_left, 0.0))) - pad - max(cfg.dmax_px, cfg.near_max_px) - 2 * s, 0)
    c1 = min(int(np.ceil(x1)) + pad, w)
    r1, c1 = r0 + (r1 - r0) // s * s, c0 + (c1 - c0) // s * s
    grid = _Grid(gl[r0:r1, c0:c1], gr[r0:r1, c0:c1], r0, c0, s, geometry, n, c, cfg)
    face = box.copy()
    face[0], face[2] = _kept_span(_split(grid, face, box, "cols", right_dir), box[0], box[2], cfg)
    face[1], face[3] = _kept_span(_split(grid, face, box, "rows", right_dir), box[1], box[3], cfg)
    if cfg.passes > 1 and (face[1] - box[1] > 0.2 * (box[3] - box[1]) or box[3] - face[3] > 0.2 * (box[3] - box[1])):
        # A large top (or bottom) face took in much of the rows the columns were judged on: once more.
        face[0], face[2] = _kept_span(_split(grid, face, box, "cols", right_dir), box[0], box[2], cfg)
    narrowed = tuple(side for k, side in enumerate(SIDES) if abs(face[k] - box[k]) > 0.25)
    occluded = tuple(side for k, side in enumerate(SIDES) if side not in narrowed and _nearer_beyond(grid, face, k, right_dir))
    return FaceExtent(face, narrowed, occluded)


def _kept_span(bounds: tuple[float, float], lo: float, hi: float, cfg: ExtentConfig) -> tuple[float, float]:
    """The two bounds of one axis, or the box's own when they leave less than min_keep of it: two deep
    creases from both sides are a plane gone wrong (a plain face fitted a pixel off), not a face."""
    a, b = bounds
    return (a, b) if b - a >= cfg.min_keep * (hi - lo) else (lo, hi)


def _scale(box, cfg: ExtentConfig) -> int:
    """The downscale factor (1, 2 or 4) that brings the box to about cfg.work_area_px pixels."""
    x0, y0, x1, y1 = box
    return int(2 ** np.clip(np.round(0.5 * np.log2(max((x1 - x0) * (y1 - y0) / cfg.work_area_px, 1.0))), 0, 2))


def reach_rows(xyxy_px, config: ExtentConfig = ExtentConfig()) -> tuple[int, int]:
    """The image rows [r0, r1) face_extent reads for this box (before clipping to the image)."""
    x0, y0, x1, y1 = xyxy_px
    pad = (config.margin_px + 4) * _scale(xyxy_px, config)
    return int(np.floor(y0)) - pad, int(np.ceil(y1)) + pad


class _Grid:
    """x-gradients of both eyes around one box, downscaled by s, and cost curves against the front plane.

    Level pixel (i, j) is the full-resolution point (row0 + i s + (s - 1) / 2, col0 + j s + (s - 1) / 2);
    positions given to and returned from here are full-resolution px, residuals are level px.
    """

    def __init__(self, crop_l, crop_r, row0, col0, s, geometry, n, c, cfg):
        if s > 1:
            size = (crop_l.shape[1] // s, crop_l.shape[0] // s)
            crop_l = cv2.resize(crop_l, size, interpolation=cv2.INTER_AREA)
            crop_r = cv2.resize(crop_r, size, interpolation=cv2.INTER_AREA)
        self.grey = crop_l.astype(np.float32)  # the left eye's grey levels, for the crease's shading step
        self.sl = cv2.Sobel(crop_l, cv2.CV_32F, 1, 0, ksize=3)  # horizontal edges carry no disparity
        self.sr = cv2.Sobel(crop_r, cv2.CV_32F, 1, 0, ksize=3)
        self.row0, self.col0, self.s = row0, col0, s
        self.g, self.n, self.c, self.cfg = geometry, n, c, cfg
        self.lo = int(np.floor(cfg.dmin_px / s))  # residuals searched, level px
        self.hi = int(np.ceil(cfg.dmax_px / s))

    def full(self, idx, axis: str) -> np.ndarray:
        """Level indices -> full-resolution positions (rows for axis 'rows', else columns)."""
        origin = self.row0 if axis == "rows" else self.col0
        return origin + np.asarray(idx, np.float64) * self.s + (self.s - 1) / 2

    def level(self, pos, axis: str) -> int:
        """A full-resolution position -> the nearest level index."""
        origin = self.row0 if axis == "rows" else self.col0
        return int(round((pos - origin - (self.s - 1) / 2) / self.s))

    def curves(self, r0: int, r1: int, c0: int, c1: int, axis: str, hi: int | None = None) -> np.ndarray | None:
        """1 - NCC (N, hi - lo + 1) of band-wide row bands (axis 'rows', N = r1 - r0) or column strips
        ('cols', N = c1 - c0) of the left window [r0, r1) x [c0, c1) (level indices), per residual lo..hi."""
        h, w = self.sl.shape
        lo, hi = self.lo, self.hi if hi is None else hi
        r0, r1 = max(r0, 0), min(r1, h)
        if r1 - r0 < 3 or c1 - c0 < 3 or c0 < 0 or c1 > w:
            return None
        u = self.full(np.arange(c0 - hi, c1 - lo), "cols")[None, :]
        v = self.full(np.arange(r0, r1), "rows")[:, None]
        x_right = u - self.g.disparity(self.n, self.c, u, v)  # (R, C') full-res, right eye, on the front plane
        map_x = ((x_right - self.col0 - (self.s - 1) / 2) / self.s).astype(np.float32)
        if map_x.min() < 0:
            return None
        map_y = np.repeat(np.arange(r0, r1, dtype=np.float32)[:, None], map_x.shape[1], axis=1)
        warped = cv2.remap(self.sr, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        left = self.sl[r0:r1, c0:c1]
        return _ncc_curves(left, warped, hi, lo, self.cfg.band_px, 0 if axis == "rows" else 1)


def _ncc_curves(left, warped, hi, lo, band, keep):
    """1 - NCC per line band and residual; left (R, C), warped (R, C + hi - lo) -> (R, n) for keep 0 (row
    bands), (C, n) for keep 1 (column strips), n = hi - lo + 1 residuals lo..hi."""
    R, C = left.shape
    n = hi - lo + 1
    left = left.astype(np.float32)
    warped = warped.astype(np.float32)
    # Residual index j (residual lo + j) puts warped columns a .. a + C - 1 under the left window, a = n - 1 - j.
    a = n - 1 - np.arange(n)
    windows = np.lib.stride_tricks.sliding_window_view(warped, C, axis=1)[:, a]  # (R, n, C) view
    if keep == 0:  # per row: sums along the row
        cw = np.concatenate([np.zeros((R, 1), np.float32), np.cumsum(warped, axis=1)], axis=1)
        cww = np.concatenate([np.zeros((R, 1), np.float32), np.cumsum(warped * warped, axis=1)], axis=1)
        sW, sWW = cw[:, a + C] - cw[:, a], cww[:, a + C] - cww[:, a]  # (R, n)
        sL, sLL = left.sum(axis=1), (left * left).sum(axis=1)  # (R,)
        sLW = np.matmul(windows, left[:, :, None])[:, :, 0]  # (R, n)
        n_px = band * C
    else:  # per column: sums down the column
        col, col2 = warped.sum(axis=0), (warped * warped).sum(axis=0)  # (C + n - 1,)
        idx = a[None, :] + np.arange(C)[:, None]  # (C, n)
        sW, sWW = col[idx], col2[idx]
        sL, sLL = left.sum(axis=0), (left * left).sum(axis=0)  # (C,)
        sLW = np.stack([(left * warped[:, j:j + C]).sum(axis=0) for j in a], axis=1)  # (C, n)
        n_px = band * R
    # Then over `band` neighbouring lines, all five sums in one pass.
    sums = _band_sum(np.concatenate([sL[:, None], sLL[:, None], sW, sWW, sLW], axis=1).astype(np.float64), band)
    sL, sLL, sW, sWW, sLW = sums[:, :1], sums[:, 1:2], sums[:, 2:2 + n], sums[:, 2 + n:2 + 2 * n], sums[:, 2 + 2 * n:]
    num = sLW - sL * sW / n_px
    den = np.sqrt(np.maximum(sLL - sL * sL / n_px, 1e-6) * np.maximum(sWW - sW * sW / n_px, 1e-6))
    return 1.0 - num / den


def _band_sum(x: np.ndarray, band: int) -> np.ndarray:
    """Sum over `band` neighbouring lines (axis 0), centred, zero beyond the ends: (N, k) -> (N, k)."""
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    i = np.arange(x.shape[0])
    return c[np.minimum(i + band // 2 + 1, x.shape[0])] - c[np.maximum(i - (band - 1) // 2, 0)]


def _split(grid: _Grid, face, box, axis: str, right_dir) -> tuple[float, float]:
    """The face's two bounds along one axis ('cols': left, right; 'rows': top, bottom) inside the box."""
    cfg, g, s = grid.cfg, grid.g, grid.s
    x0, y0, x1, y1 = box
    fx0, fy0, fx1, fy1 = face
    if axis == "cols":  # column strips over the face's central rows
        bh = fy1 - fy0
        r0, r1 = grid.level(fy0 + 0.25 * bh, "rows"), grid.level(fy1 - 0.25 * bh, "rows")
        c0, c1 = grid.level(x0, "cols"), grid.level(x1, "cols") + 1
        lo_edge, hi_edge, cur = x0, x1, (fx0, fx1)
        other_mid = float(grid.full((r0 + r1 - 1) / 2, "rows"))
        normals = (-right_dir, right_dir)  # outward normals of the left and right side faces
        pos = grid.full(np.arange(c0, c1), "cols")
    else:  # row bands over the face's central columns
        bw = fx1 - fx0
        c0, c1 = grid.level(fx0 + 0.1 * bw, "cols"), grid.level(fx1 - 0.1 * bw, "cols")
        r0, r1 = grid.level(y0, "rows"), grid.level(y1, "rows") + 1
        lo_edge, hi_edge, cur = y0, y1, (fy0, fy1)
        other_mid = float(grid.full((c0 + c1 - 1) / 2, "cols"))
        normals = (g.up, -g.up)  # the top face's outward normal is up
        pos = grid.full(np.arange(r0, r1), "rows")
    C = grid.curves(r0, r1, c0, c1, axis)
    if C is None:
        return cur
    lo, hi = grid.lo, grid.hi
    j0 = -lo  # column of residual 0
    k_other = max(1, int(np.ceil(cfg.other_min_px / s)))
    other = np.minimum(C[:, :j0 - k_other + 1].min(axis=1), C[:, j0 + k_other:].min(axis=1)) + cfg.other_penalty
    inside = (pos >= lo_edge) & (pos < hi_edge)  # level pixel centres inside the box (edges: pixel-edge coords)
    pu, pv = (pos[None, :], np.full((1, len(pos)), other_mid)) if axis == "cols" else \
        (np.full((1, len(pos)), other_mid), pos[None, :])
    d_face = g.disparity(grid.n, grid.c, pu, pv)  # (1, N) full-res px
    out = []
    for k, (edge, step) in enumerate(((lo_edge, 1.0), (hi_edge, -1.0))):
        cand = edge + step * np.arange(0.0, cfg.max_cut * (hi_edge - lo_edge), 0.5 * s)  # (K,) crease positions
        uu, vv = (cand, np.full_like(cand, other_mid)) if axis == "cols" else (np.full_like(cand, other_mid), cand)
        P = g.point(uu, vv, g.disparity(grid.n, grid.c, uu, vv))  # (K, 3) crease points on the face
        ns = normals[k]
        cs = P @ ns  # (K,) plane constants of the hypothesised perpendicular faces
        visible = cs < 0  # the camera is on that face's outer side
        beyond = (pos[None, :] - cand[:, None]) * step < 0  # (K, N) lines past the crease (outside the face)
        d_side = g.disparity(ns, np.where(visible, cs, -1.0)[:, None], pu, pv)  # (K, N)
        residual = np.where(beyond & visible[:, None], (d_side - d_face) / s, 0.0)  # level px
        model = np.where(visible[:, None], _cost_at(C, residual, lo, hi), np.inf)
        cost = np.where(beyond, np.minimum(model, other[None, :]), C[None, :, j0])
        total = (cost * inside[None, :]).sum(axis=1)
        if cfg.edge_weight > 0:
            # A shading step helps place a crease only where the stereo says the lines beyond it are not the
            # front face (they match better off the plane than on it): print inside a face has steps too.
            off_plane = ((C[None, :, j0] - np.minimum(model, other[None, :])) * (beyond & inside[None, :])).sum(axis=1)
            bonus = cfg.edge_weight * _steps(grid, axis, cand, step, (r0, r1) if axis == "cols" else (c0, c1),
                                             cfg.edge_cap)
            n_beyond = (beyond & inside[None, :]).sum(axis=1)
            total = total - np.where(off_plane > -cfg.edge_front_tolerance * n_beyond, bonus, 0.0)
        best = int(np.argmin(total))
        out.append(float(cand[best]) if total[0] - total[best] > cfg.min_gain else float(edge))
    return out[0], out[1]


def _steps(grid: _Grid, axis: str, cand: np.ndarray, step: float, span: tuple[int, int], cap: float) -> np.ndarray:
    """Shading step at each crease candidate (K,): |median inside - median outside| of 3-line bands over
    the lines `span` (level indices across the axis), in units of the face's own spread; 0 at the box edge."""
    a, b = span
    img = grid.grey[a:b, :] if axis == "cols" else grid.grey[:, a:b].T  # (lines across, positions along)
    prof = np.median(img, axis=0)  # (P,) the median grey level of each column (row) over the span
    spread = float(np.median(np.abs(img - np.median(img)))) + 1.0
    padded = np.concatenate([[prof[0]] * 3, prof, [prof[-1]] * 3])
    med3 = np.median(np.stack([padded[:-2], padded[1:-1], padded[2:]]), axis=0)  # med3[k] = median(prof[k-3:k])
    j = np.array([grid.level(p + 0.5 * step * grid.s, axis) for p in cand])  # first level line inside the face
    j = np.clip(j, 0, len(prof) - 1)
    if step > 0:  # inside: j .. j + 2, outside: j - 3 .. j - 1
        inside, outside = med3[j + 3], med3[j]
    else:  # inside: j - 2 .. j, outside: j + 1 .. j + 3
        inside, outside = med3[j + 1], med3[j + 4]
    out = np.minimum(np.abs(inside - outside) / spread, cap)
    out[0] = 0.0
    return out


def _cost_at(C: np.ndarray, residual: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """C (N, n_res) sampled at residuals (K, N), linear between whole residuals, clamped to the range."""
    x = np.clip(residual, lo, hi) - lo
    j = np.clip(np.floor(x).astype(int), 0, C.shape[1] - 2)
    f = x - j
    idx = np.arange(C.shape[0])[None, :]
    return C[idx, j] * (1 - f) + C[idx, j + 1] * f


def _nearer_beyond(grid: _Grid, face, k: int, right_dir) -> bool:
    """True when a strip just outside side k of the face matches clearly nearer than the face (a jump).

    A surface at right angles to the face that meets it along this edge (the bottom of an overhanging
    carton above, a neighbour's side) is nearer too, but it does not hide the face: the strip is tested
    against that hypothesis as well, and only a jump that it does not explain counts.
    """
    cfg, g, s = grid.cfg, grid.g, grid.s
    fx0, fy0, fx1, fy1 = face
    hi = int(np.ceil(cfg.near_max_px / s))  # an occluder may be much nearer than the face
    near_lo, near_hi = cfg.strip_px  # full-res px beyond the edge
    axis = "cols" if k in (0, 2) else "rows"
    edge = face[k]
    out = -1.0 if k in (0, 1) else 1.0  # outward, along the axis
    a = grid.level(edge + out * near_lo, axis)
    b = grid.level(edge + out * near_hi, axis)
    l0, l1 = min(a, b), max(a, b) + 1
    if axis == "cols":
        bh = fy1 - fy0
        r0, r1 = grid.level(fy0 + 0.2 * bh, "rows"), grid.level(fy1 - 0.2 * bh, "rows")
        C = grid.curves(r0, r1, l0, l1, "cols", hi)
        mid = float(grid.full((r0 + r1 - 1) / 2, "rows"))
        ns = right_dir if k == 2 else -right_dir
        pos = grid.full(np.arange(l0, l1), "cols")
        pu, pv = pos, np.full_like(pos, mid)
        cu, cv = edge, mid
    else:
        bw = fx1 - fx0
        c0, c1 = grid.level(fx0 + 0.2 * bw, "cols"), grid.level(fx1 - 0.2 * bw, "cols")
        C = grid.curves(l0, l1, c0, c1, "rows", hi)
        mid = float(grid.full((c0 + c1 - 1) / 2, "cols"))
        ns = g.up if k == 1 else -g.up
        pos = grid.full(np.arange(l0, l1), "rows")
        pu, pv = np.full_like(pos, mid), pos
        cu, cv = mid, edge
    if C is None or len(C) != len(pos):
        return False
    curve = C.mean(axis=0)
    split = -grid.lo + int(np.ceil(cfg.near_px / s))  # residuals from near_px up
    near, rest = curve[split:].min(), curve[:split].min()
    if not (1.0 - near > cfg.near_ncc and rest - near > cfg.near_margin):
        return False
    # One nearer surface: most lines of the strip agree on its residual (a chance match does not).
    best = split + int(np.argmin(curve[split:]))
    if np.mean(np.abs(np.argmin(C, axis=1) - best) <= 1) < cfg.near_agree:
        return False
    # The perpendicular surface through this edge: its residual on each strip line.
    P = g.point([cu], [cv], g.disparity(grid.n, grid.c, cu, cv))[0]
    residual = (g.disparity(ns, float(ns @ P), pu, pv) - g.disparity(grid.n, grid.c, pu, pv)) / s
    meets = float(_cost_at(C, residual[None, :], grid.lo, hi).mean())
    # Clearly nearer: a good match there, clearly better than at the face's depth or behind, and than a
    # surface meeting the face at this edge.
    return bool(meets - near > cfg.near_margin)
