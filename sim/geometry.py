"""Textured planar polygons (the renderer's only primitive) and boxes built from them.

A Surface is a convex planar polygon in the world frame with face coordinates (s, t) in metres for each
vertex: the texture raster covers s in [0, width_m], t in [0, height_m] (t runs down the face as seen from
outside). A dented box keeps each vertex's nominal (s, t) while its world position moves, so the print
stretches over the dent the way it does on crushed cardboard.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

from sim.rig import transform_points

# Texture factory: (width_px, height_px, texel_m) -> (h, w, 3|4) uint8 raster, unlit.
TextureFactory = Callable[[int, int, float], np.ndarray]

MAX_TEXTURE_PX = 2048
# Rasters are band-limited before use: a raster with detail up to its own Nyquist limit, resampled at
# different sub-pixel phases in the two eyes, aliases differently in each and shows up to 0.06 px of false
# disparity (measured on stacks at 2-3 m); 0.7 texels brings that under 0.05 px, like a real lens would.
PREFILTER_TEXELS = 0.7

# Box faces as seen from outside: (name, origin corner sign (x, y, z), u axis, v axis) in the box frame.
# Box frame: x = width (world +X for an unrotated box), y = depth (away from the camera), z = up.
BOX_FACES = (
    ("front", (-1, -1, 1), (1, 0, 0), (0, 0, -1)),
    ("back", (1, 1, 1), (-1, 0, 0), (0, 0, -1)),
    ("left", (-1, 1, 1), (0, -1, 0), (0, 0, -1)),
    ("right", (1, -1, 1), (0, 1, 0), (0, 0, -1)),
    ("top", (-1, 1, 1), (1, 0, 0), (0, -1, 0)),
    ("bottom", (1, 1, -1), (-1, 0, 0), (0, -1, 0)),
)

# The 8 box corners, index = 4 * (x > 0) + 2 * (y > 0) + (z > 0).
CORNER_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)


def corner_index(signs) -> int:
    sx, sy, sz = signs
    return 4 * (sx > 0) + 2 * (sy > 0) + (sz > 0)


@dataclass(eq=False)
class Surface:
    """A convex planar textured polygon owned by a carton (owner >= 0) or a prop (owner < 0)."""

    owner: int
    kind: str  # 'carton', 'pallet', 'rack', 'floor', 'wall', 'crate', 'sack', 'wrap', 'label', 'film'
    face: str  # the box face name, or '' for a plain sheet
    xyz_world_m: np.ndarray  # (n, 3) world vertices, convex and coplanar
    st_m: np.ndarray  # (n, 2) face coordinates of those vertices, metres
    size_m: tuple[float, float]  # the texture's extent (width_m, height_m) in face coordinates
    texel_m: float
    make_texture: TextureFactory
    translucent: bool = False  # BGRA texture blended over what is behind, never occludes
    normal_world: np.ndarray = field(init=False)
    _texture: np.ndarray | None = field(default=None, init=False, repr=False)
    _shade: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = field(default=None, init=False, repr=False)
    _light_key: tuple | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        self.xyz_world_m = np.asarray(self.xyz_world_m, dtype=np.float64)
        self.st_m = np.asarray(self.st_m, dtype=np.float64)
        p = self.xyz_world_m
        normal = np.cross(p[1] - p[0], p[2] - p[0])
        # Faces are wound so that (u, v) = (s, t) with t down: u x v points INTO the box.
        self.normal_world = -normal / np.linalg.norm(normal)

    @property
    def texture_px(self) -> tuple[int, int]:
        """(width, height) of the raster in texels."""
        w = int(np.clip(np.ceil(self.size_m[0] / self.texel_m), 2, MAX_TEXTURE_PX))
        h = int(np.clip(np.ceil(self.size_m[1] / self.texel_m), 2, MAX_TEXTURE_PX))
        return w, h

    def texel_scale(self) -> tuple[float, float]:
        """Texels per metre along s and t (differs from 1/texel_m when the raster was capped)."""
        w, h = self.texture_px
        return w / self.size_m[0], h / self.size_m[1]

    def set_lighting(self, shade: Callable[[np.ndarray, np.ndarray], np.ndarray], key=None) -> None:
        """Install the scene's Lambertian lighting: shade(xyz_world_m (N, 3), normal (3,)) -> (N,) gain.

        `key` names the lighting (lamps, ambient, ...): the same key again keeps the lit raster, so a copy of a
        scene with a carton taken away does not remake every texture.
        """
        if key is not None and key == self._light_key and self._shade is not None:
            return
        self._shade = shade
        self._light_key = key
        self._texture = None

    def texture(self) -> np.ndarray:
        """The lit raster, made on first use and kept (both eyes and every frame share it)."""
        if self._texture is None:
            w, h = self.texture_px
            raster = self.make_texture(w, h, self.texel_m)
            if self._shade is not None:
                raster = self._lit(raster)
            self._texture = cv2.GaussianBlur(raster, (0, 0), PREFILTER_TEXELS)
        return self._texture

    def affine_st_to_world(self) -> np.ndarray:
        """(3, 3) A with xyz_world = A @ (s, t, 1) over the surface's plane."""
        p, st = self.xyz_world_m, self.st_m
        d_st = np.column_stack([st[1] - st[0], st[2] - st[0]])  # (2, 2)
        d_p = np.column_stack([p[1] - p[0], p[2] - p[0]])  # (3, 2)
        m = d_p @ np.linalg.inv(d_st)  # (3, 2)
        return np.column_stack([m, p[0] - m @ st[0]])

    def _lit(self, raster: np.ndarray) -> np.ndarray:
        """Multiply the raster by the lighting, evaluated on a coarse grid over the face (light is smooth)."""
        h, w = raster.shape[:2]
        gw, gh = max(2, w // 16), max(2, h // 16)
        s = (np.arange(gw) + 0.5) / gw * self.size_m[0]
        t = (np.arange(gh) + 0.5) / gh * self.size_m[1]
        ss, tt = np.meshgrid(s, t)
        xyz = np.stack([ss.ravel(), tt.ravel(), np.ones(ss.size)], axis=1) @ self.affine_st_to_world().T
        gain = self._shade(xyz, self.normal_world).reshape(gh, gw).astype(np.float32)
        gain = cv2.resize(gain, (w, h), interpolation=cv2.INTER_LINEAR)
        out = raster.astype(np.float32)
        out[..., :3] *= gain[..., None]
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def box_corners(size_m, corner_offsets_m: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """The 8 corners of a box centred at the origin (8, 3), with optional per-corner displacements (dents)."""
    corners = CORNER_SIGNS * (np.asarray(size_m, dtype=np.float64) / 2.0)
    for index, offset in (corner_offsets_m or {}).items():
        corners[index] = corners[index] + offset
    return corners


def box_surfaces(
    owner: int,
    kind: str,
    T_world_box: np.ndarray,
    size_m,
    texture_for: Callable[[str], TextureFactory],
    texel_m_for: Callable[[str], float],
    corner_offsets_m: dict[int, np.ndarray] | None = None,
    faces: tuple[str, ...] = ("front", "back", "left", "right", "top", "bottom"),
) -> list[Surface]:
    """The faces of a (possibly dented) box as Surfaces; a face bent by a dent becomes two flat triangles."""
    size = np.asarray(size_m, dtype=np.float64)
    corners_world = transform_points(T_world_box, box_corners(size, corner_offsets_m))
    moved = set((corner_offsets_m or {}).keys())
    surfaces = []
    for name, origin, u_axis, v_axis in BOX_FACES:
        if name not in faces:
            continue
        origin, u_axis, v_axis = (np.array(a, dtype=np.float64) for a in (origin, u_axis, v_axis))
        width_m = float(np.abs(u_axis) @ size)
        height_m = float(np.abs(v_axis) @ size)
        signs = [origin, origin + 2 * u_axis, origin + 2 * u_axis + 2 * v_axis, origin + 2 * v_axis]
        index = [corner_index(sg) for sg in signs]
        st = np.array([[0, 0], [width_m, 0], [width_m, height_m], [0, height_m]])
        polys = [[0, 1, 2, 3]]
        bent = [i for i, c in enumerate(index) if c in moved]
        if bent:
            # Split along the diagonal that avoids the (first) moved corner: both halves stay flat.
            k = bent[0]
            polys = [[(k + 1) % 4, (k + 2) % 4, (k + 3) % 4], [(k + 3) % 4, k, (k + 1) % 4]]
        for poly in polys:
            surfaces.append(
                Surface(
                    owner=owner,
                    kind=kind,
                    face=name,
                    xyz_world_m=corners_world[[index[i] for i in poly]],
                    st_m=st[poly],
                    size_m=(width_m, height_m),
                    texel_m=texel_m_for(name),
                    make_texture=texture_for(name),
                )
            )
    return surfaces


def sheet_surface(
    owner: int, kind: str, T_world_sheet: np.ndarray, size_m, texel_m: float, make_texture: TextureFactory,
    translucent: bool = False,
) -> Surface:
    """A flat rectangle (width, height) centred at the sheet frame's origin in its x-y plane, facing -z.

    Sheet frame: x = right, y = down the sheet as seen by someone facing it, z = into the sheet.
    """
    w, h = (float(v) for v in size_m)
    local = np.array([[-w / 2, -h / 2, 0], [w / 2, -h / 2, 0], [w / 2, h / 2, 0], [-w / 2, h / 2, 0]])
    return Surface(
        owner=owner,
        kind=kind,
        face="",
        xyz_world_m=transform_points(T_world_sheet, local),
        st_m=np.array([[0, 0], [w, 0], [w, h], [0, h]]),
        size_m=(w, h),
        texel_m=texel_m,
        make_texture=make_texture,
        translucent=translucent,
    )
