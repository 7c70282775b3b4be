"""The z-buffered renderer: textured planar polygons into one eye, with depth and owner buffers.

Coverage is exact: a pixel belongs to a polygon when its centre lies inside it (edge functions, no
fill-rule rounding), so a carton's pixel box is within 0.5 px of its projected outline. Depth is the
z of the nearest surface in that eye's camera frame (1/z is affine in (u, v) over a plane, so the z-test
needs no per-pixel division). Texture lookup is a projective warp of each face's raster (bilinear), so
both eyes see the same texture at sub-pixel-correct positions, which is what stereo matching needs.

After the opaque pass: translucent film is blended over what lies behind it, gap shadows are added
from the depth buffer (a surface with nearer surfaces on both sides is in a gap), and the rig's lens
distortion is applied last: a distorted eye is rasterized as an ideal pinhole image on a canvas wide enough
for every ray it sees (`StereoRig.ideal_canvas`), then resampled.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sim.geometry import Surface
from sim.rig import StereoRig, transform_points

NEAR_M = 0.02
GAP_KERNEL_PX = 15  # how far to look for nearer surfaces on either side of a pixel
GAP_SHADOW = 0.65  # darkening at the bottom of a deep gap


@dataclass(eq=False)
class EyeRender:
    """One eye's clean render: what a perfect sensor would see."""

    image: np.ndarray  # (H, W, 3) uint8 BGR
    depth_m: np.ndarray  # (H, W) float32, z in this eye's camera frame; inf where nothing was drawn
    owner: np.ndarray  # (H, W) int32: carton id >= 0, prop id < -1, -1 nothing


def render_eye(rig: StereoRig, surfaces: list[Surface], eye: str = "left", gap_shadows: bool = True) -> EyeRender:
    """Rasterize surfaces into one eye of the rig (H, W) with a z-buffer."""
    w, h = rig.image_size
    raster = _Raster(rig, eye, rig.ideal_canvas(eye))
    for surface in surfaces:
        if not surface.translucent:
            raster.draw(surface)
    for surface in surfaces:
        if surface.translucent:
            raster.draw(surface)
    image = raster.image
    if gap_shadows:
        shade = gap_shadow_gain(raster.depth)
        image = np.clip(image.astype(np.float32) * shade[..., None] + 0.5, 0, 255).astype(np.uint8)
    depth, owner = raster.depth, raster.owner
    maps = rig.canvas_maps(eye)
    if maps is not None:
        image = cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        depth = cv2.remap(depth, maps[0], maps[1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=float("inf"))
        owner = cv2.remap(owner.astype(np.float32), maps[0], maps[1], cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0).astype(np.int32)
    assert image.shape == (h, w, 3)
    return EyeRender(image=image, depth_m=depth, owner=owner)


def gap_shadow_gain(depth_m: np.ndarray) -> np.ndarray:
    """Light gain (H, W) float32 in (0, 1]: dark where nearer surfaces lie on both sides (a gap or a hole).

    Looks left/right and up/down separately, so an open floor (nearer only below) stays lit.
    """
    finite = np.where(np.isfinite(depth_m), depth_m, 1e3).astype(np.float32)
    k = GAP_KERNEL_PX
    recess = np.zeros_like(finite)
    for shape in ((1, k), (k, 1)):
        kernel = np.ones(shape, np.uint8)
        one_side = cv2.erode(finite, kernel, anchor=(shape[1] - 1, shape[0] - 1))
        other_side = cv2.erode(finite, kernel, anchor=(0, 0))
        recess = np.maximum(recess, finite - np.maximum(one_side, other_side))
    depth_in_gap = np.clip((recess / finite - 0.02) / 0.12, 0.0, 1.0)
    gain = 1.0 - GAP_SHADOW * depth_in_gap
    return cv2.GaussianBlur(gain, (0, 0), 1.5)


class _Raster:
    """The z-buffer and colour/owner buffers of one eye, and how to draw a surface into them."""

    def __init__(self, rig: StereoRig, eye: str, canvas: tuple[int, int, int, int]):
        pad_left, pad_top, w, h = canvas
        self.size = (w, h)
        self.K = rig.K(eye).copy()
        self.K[0, 2] += pad_left
        self.K[1, 2] += pad_top
        self.T_eye_world = rig.T_eye_world(eye)
        self.eye_world_m = rig.T_world_eye(eye)[:3, 3]
        self.image = np.zeros((h, w, 3), np.uint8)
        self.depth = np.full((h, w), np.inf, np.float32)
        self.owner = np.full((h, w), -1, np.int32)
        self.us = np.arange(w, dtype=np.float32)
        self.vs = np.arange(h, dtype=np.float32)
        self.drawn = 0  # surfaces that won at least one pixel

    def draw(self, surface: Surface) -> None:
        p_world = surface.xyz_world_m
        if surface.normal_world @ (self.eye_world_m - p_world[0]) <= 1e-9:
            return  # back face
        p_eye = transform_points(self.T_eye_world, p_world)
        poly = _clip_near(p_eye, NEAR_M)
        if len(poly) < 3:
            return
        uvw = poly @ self.K.T
        px = uvw[:, :2] / uvw[:, 2:3]
        w, h = self.size
        x0, x1 = max(0, int(np.ceil(px[:, 0].min()))), min(w - 1, int(np.floor(px[:, 0].max())))
        y0, y1 = max(0, int(np.ceil(px[:, 1].min()))), min(h - 1, int(np.floor(px[:, 1].max())))
        if x0 > x1 or y0 > y1:
            return
        us, vs = self.us[x0 : x1 + 1], self.vs[y0 : y1 + 1]
        inside = _inside_convex(px, us, vs)
        # 1/z over the plane n . X = d:  1/z = (n . K^-1 (u, v, 1)) / d, affine in (u, v).
        n_eye = self.T_eye_world[:3, :3] @ surface.normal_world
        d = n_eye @ p_eye[0]
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        a, b = n_eye[0] / fx / d, n_eye[1] / fy / d
        c = (n_eye[2] - n_eye[0] * cx / fx - n_eye[1] * cy / fy) / d
        inv_z = (np.float32(a) * us)[None, :] + (np.float32(b) * vs + np.float32(c))[:, None]
        depth = self.depth[y0 : y1 + 1, x0 : x1 + 1]
        with np.errstate(invalid="ignore"):  # 0 * inf where the plane is edge-on: never drawn, as NaN > 1 is False
            win = inside & (inv_z * depth > 1.0)
        if not win.any():
            return
        self.drawn += 1
        texture = surface.texture()
        H = self._texture_homography(surface, x0, y0)
        roi = (x1 - x0 + 1, y1 - y0 + 1)
        warped = cv2.warpPerspective(texture, H, roi, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        image = self.image[y0 : y1 + 1, x0 : x1 + 1]
        if surface.translucent:
            alpha = warped[..., 3:4].astype(np.float32) * (win[..., None] / 255.0)
            blended = image * (1.0 - alpha) + warped[..., :3] * alpha
            image[:] = np.clip(blended + 0.5, 0, 255).astype(np.uint8)
            return
        np.divide(1.0, inv_z, out=depth, where=win)
        np.copyto(image, warped, where=win[..., None])
        np.copyto(self.owner[y0 : y1 + 1, x0 : x1 + 1], surface.owner, where=win)

    def _texture_homography(self, surface: Surface, x0: int, y0: int) -> np.ndarray:
        """3x3 map from texel (pixel-centre) coordinates to ROI pixels."""
        scale_s, scale_t = surface.texel_scale()
        texel_to_st = np.array([[1 / scale_s, 0, 0.5 / scale_s], [0, 1 / scale_t, 0.5 / scale_t], [0, 0, 1]])
        A = surface.affine_st_to_world()  # xyz_world = A @ (s, t, 1)
        R, t = self.T_eye_world[:3, :3], self.T_eye_world[:3, 3]
        st_to_eye = R @ A
        st_to_eye[:, 2] += t
        roi_shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], dtype=np.float64)
        return roi_shift @ self.K @ st_to_eye @ texel_to_st


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Clip a convex polygon (n, 3) in an eye frame to z >= near (Sutherland-Hodgman on one plane)."""
    if np.all(poly[:, 2] >= near):
        return poly
    out = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        p_in, q_in = p[2] >= near, q[2] >= near
        if p_in:
            out.append(p)
        if p_in != q_in:
            t = (near - p[2]) / (q[2] - p[2])
            out.append(p + t * (q - p))
    return np.array(out).reshape(-1, 3)


def _inside_convex(px: np.ndarray, us: np.ndarray, vs: np.ndarray) -> np.ndarray:
    """(len(vs), len(us)) bool: pixel centres inside the convex polygon px (n, 2), either winding.

    Each edge function dx * (v - ya) - dy * (u - xa) >= 0 is solved for u, row by row, which gives one
    [left, right] span per row: the same test as the edge functions, in three passes instead of 3n.
    """
    area2 = np.sum(px[:, 0] * np.roll(px[:, 1], -1) - np.roll(px[:, 0], -1) * px[:, 1])
    sign = 1.0 if area2 >= 0 else -1.0
    left = np.full(len(vs), -np.inf)
    right = np.full(len(vs), np.inf)
    v = vs.astype(np.float64)
    n = len(px)
    for i in range(n):
        (xa, ya), (xb, yb) = px[i], px[(i + 1) % n]
        dx, dy = (xb - xa) * sign, (yb - ya) * sign
        if dy == 0.0:
            outside = dx * (v - ya) < 0
            left[outside] = np.inf
            continue
        x_on_edge = xa + dx * (v - ya) / dy
        if dy > 0:
            np.minimum(right, x_on_edge, out=right)
        else:
            np.maximum(left, x_on_edge, out=left)
    return (us[None, :] >= left[:, None].astype(np.float32)) & (us[None, :] <= right[:, None].astype(np.float32))
