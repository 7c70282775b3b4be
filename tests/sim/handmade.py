"""Hand-built scenes for the sim tests: cartons placed exactly where a test wants them, evenly lit."""

import cv2
import numpy as np

from sim import textures
from sim.geometry import box_surfaces, sheet_surface
from sim.rig import StereoRig, make_pose, rotation_xyz_deg
from sim.scene import UPRIGHT_SHEET, Carton, Prop, Scene


def speckle(seed: int):
    """A texture factory: high-contrast blurred noise, so every window of the face is matchable."""
    def make(w, h, texel_m):
        rng = np.random.default_rng(seed)
        raw = cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)).astype(np.float32), (0, 0), 1.0)
        return np.clip((raw - 128) * 4 + 128, 0, 255).astype(np.uint8)
    return make


def carton(carton_id: int, centre_world_m, size_m=(0.4, 0.4, 0.3), yaw_deg=0.0, pitch_deg=0.0, texture=None,
           texel_m=0.003) -> Carton:
    """A carton centred at a world point, optionally yawed/pitched, with all its outward faces."""
    T = make_pose(rotation_xyz_deg(pitch_deg, 0.0, yaw_deg), centre_world_m)
    make = texture or speckle(carton_id + 1)
    surfaces = box_surfaces(carton_id, "carton", T, size_m, lambda face: make, lambda face: texel_m)
    return Carton(carton_id, np.asarray(size_m, dtype=np.float64), T, layer=0, row=0, column=carton_id,
                  surfaces=surfaces)


def carton_at(carton_id: int, x_m: float, front_y_m: float, z_m: float = 1.0, size_m=(0.4, 0.4, 0.3), **kw) -> Carton:
    """A carton whose front face is centred at world (x, front_y, z)."""
    return carton(carton_id, (x_m, front_y_m + size_m[1] / 2, z_m), size_m, **kw)


def film(owner: int, centre_world_m, size_m=(0.6, 0.5)) -> Prop:
    """A hanging sheet of stretch film facing the camera (translucent: never occludes)."""
    make = lambda w, h, t: textures.film(np.random.default_rng(-owner), w, h, t)  # noqa: E731
    sheet = sheet_surface(owner, "film", make_pose(UPRIGHT_SHEET, centre_world_m), size_m, 0.004, make,
                          translucent=True)
    return Prop(owner, "film", [sheet], hard_negative=True)


def scene(rig: StereoRig, cartons, props=()) -> Scene:
    """A scene of exactly these cartons and props, lit evenly (gain 1 everywhere)."""
    return Scene(seed=0, kind="pallet", cartons=list(cartons), props=list(props), lamps=[], ambient=1.0,
                 camera_light=0.0, camera_world_m=rig.T_world_cam[:3, 3].copy())
