"""A minimal stereo scene for locate/rectify tests: textured carton faces on a far wall, rendered exactly.

Each face is a plane quad with a texture warped into both eyes through its true homography
(sim.planar), so the true disparity of every face pixel is known to float precision.
"""

from __future__ import annotations

import cv2
import numpy as np

from sim.planar import supersample_K, texture_homography
from sim.rig import EYES, StereoRig, make_pose, rotation_xyz_deg


def face_texture(rng, w_px: int, h_px: int, plain: bool = False) -> np.ndarray:
    """Cardboard-like grey texture (H, W) uint8: mottled, with print blocks unless plain, and a dark outline."""
    base = rng.normal(0, 1, (max(2, h_px // 16), max(2, w_px // 16))).astype(np.float32)
    tex = 150 + (4 if plain else 18) * cv2.resize(base, (w_px, h_px), interpolation=cv2.INTER_CUBIC)
    if not plain:
        for _ in range(6):
            x, y = rng.integers(0, w_px - w_px // 4), rng.integers(0, h_px - h_px // 4)
            cv2.rectangle(tex, (int(x), int(y)), (int(x + rng.integers(10, w_px // 4)), int(y + rng.integers(6, h_px // 5))),
                          float(rng.uniform(40, 230)), -1)
    cv2.rectangle(tex, (0, 0), (w_px - 1, h_px - 1), 70.0, 3)
    return np.clip(tex, 0, 255).astype(np.uint8)


def render(rig: StereoRig, faces, seed: int = 0, noise_sigma: float = 0.0):
    """faces: [(centre_cam_m (3,), width_m, height_m, yaw_deg, plain)] -> left, right (H, W, 3) uint8 BGR."""
    rng = np.random.default_rng(seed)
    ss = 2
    w, h = rig.image_size
    textures = [face_texture(rng, 400, 300, plain) for *_rest, plain in faces]
    out = []
    for eye in EYES:
        K_ss = supersample_K(rig.K(eye), ss)
        canvas = np.full((h * ss, w * ss), 90.0, np.float32)
        wall = rng.normal(0, 1, (20, 36)).astype(np.float32)
        canvas += 25 * cv2.resize(wall, (w * ss, h * ss), interpolation=cv2.INTER_CUBIC)
        # Far faces first, so nearer ones overwrite them.
        order = sorted(range(len(faces)), key=lambda i: -faces[i][0][2])
        for i in order:
            centre, fw, fh, yaw, _plain = faces[i]
            tex = textures[i]
            R = rotation_xyz_deg(0, yaw, 0)
            T_cam_face = make_pose(R, np.asarray(centre) - R @ np.array([fw / 2, fh / 2, 0.0]))
            T_eye_face = T_cam_face if eye == "left" else rig.T_right_left @ T_cam_face
            texel = fw / tex.shape[1]
            tex_r = cv2.resize(tex, (tex.shape[1], int(round(fh / texel))), interpolation=cv2.INTER_LINEAR)
            H = texture_homography(K_ss, T_eye_face, texel, (0.0, 0.0))
            warped = cv2.warpPerspective(tex_r.astype(np.float32), H, (w * ss, h * ss), flags=cv2.INTER_LINEAR)
            mask = cv2.warpPerspective(np.ones(tex_r.shape, np.float32), H, (w * ss, h * ss), flags=cv2.INTER_LINEAR)
            canvas = canvas * (1 - mask) + warped * mask
        img = cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA)
        if noise_sigma:
            img = img + rng.normal(0, noise_sigma, img.shape).astype(np.float32)
        out.append(cv2.cvtColor(np.clip(img + 0.5, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR))
    return out[0], out[1]


def face_box_px(rig: StereoRig, centre, fw: float, fh: float, yaw: float = 0.0) -> np.ndarray:
    """The face's left-eye bounding box xyxy_px (4,)."""
    R = rotation_xyz_deg(0, yaw, 0)
    corners = np.array([[-fw / 2, -fh / 2, 0], [fw / 2, -fh / 2, 0], [fw / 2, fh / 2, 0], [-fw / 2, fh / 2, 0]])
    pts = rig.project(corners @ R.T + np.asarray(centre))
    return np.array([pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()])
