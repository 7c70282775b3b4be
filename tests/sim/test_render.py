"""The renderer on hand-built geometry: perspective, texture mapping, z-order, visible faces, shadows, light."""

import cv2
import numpy as np
import pytest

from handmade import carton, carton_at, scene
from sim.geometry import CORNER_SIGNS, box_surfaces
from sim.render import gap_shadow_gain, render_eye
from sim.rig import StereoRig
from sim.scene import Lamp
from sim.stereo import render_stereo


@pytest.fixture(scope="module")
def rig():
    return StereoRig.zed2i()


def _box_px(owner, carton_id):
    ys, xs = np.nonzero(owner == carton_id)
    return np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5])


def test_perspective_size_falls_as_one_over_distance(rig):
    widths = {}
    for z in (1.0, 2.0, 3.0):
        c = carton_at(0, 1.2, z, z_m=1.0, size_m=(0.4, 0.4, 0.3))
        owner = render_eye(rig, [s for s in c.surfaces if s.face == "front"], "left").owner
        x1, _, x2, _ = _box_px(owner, 0)
        widths[z] = x2 - x1
    for z, width in widths.items():
        assert width == pytest.approx(rig.focal_px * 0.4 / z, abs=1.0)


def _edge_crossing(row: np.ndarray, x_lo: int, x_hi: int, level: float) -> float:
    """Sub-pixel position where a rising profile crosses `level` between x_lo and x_hi (linear)."""
    seg = row[x_lo:x_hi].astype(np.float64)
    i = int(np.flatnonzero(seg >= level)[0])
    return x_lo + i - 1 + (level - seg[i - 1]) / (seg[i] - seg[i - 1])


@pytest.mark.parametrize("yaw_deg", [0.0, 25.0])
def test_texture_lands_where_the_face_coordinates_say(rig, yaw_deg):
    """A face painted dark left of s = 0.5 width and light right of it: the edge appears at the projection of
    that line, in both eyes, on a square and on a strongly yawed face (perspective-correct mapping)."""
    def two_tone(w, h, texel_m):
        img = np.full((h, w, 3), 40, np.uint8)
        img[:, w // 2 :] = 220
        return img

    size = (0.4, 0.4, 0.3)
    c = carton(0, (1.2, 1.7, 1.0), size, yaw_deg=yaw_deg, texture=two_tone, texel_m=0.002)
    front = [s for s in c.surfaces if s.face == "front"]
    s_frac = (front[0].texture_px[0] // 2) / front[0].texture_px[0]  # where the raster's step really is
    T = c.T_world_carton
    for eye in ("left", "right"):
        image = render_eye(rig, front, eye, gap_shadows=False).image[..., 1]
        for up in (-0.08, 0.0, 0.08):
            point_box = np.array([-size[0] / 2 + s_frac * size[0], -size[1] / 2, up])
            u, v = rig.project_world(T[:3, :3] @ point_box + T[:3, 3], eye)[0]
            row = int(round(v))
            # move along the face's own line of constant t to the pixel row
            v_exact = rig.project_world(T[:3, :3] @ point_box + T[:3, 3], eye)[0, 1]
            if abs(v_exact - row) > 1e-9:
                a = rig.project_world(T[:3, :3] @ (point_box + [0, 0, 0.01]) + T[:3, 3], eye)[0]
                u = u + (a[0] - u) * (row - v_exact) / (a[1] - v_exact)
            crossing = _edge_crossing(image[row], int(u) - 6, int(u) + 7, (40 + 220) / 2)
            assert crossing == pytest.approx(u, abs=0.1), (eye, up)


def test_nearer_surfaces_win_whatever_the_drawing_order(rig):
    near = carton_at(0, 1.1, 1.4)
    far = carton_at(1, 1.3, 2.2, size_m=(0.6, 0.4, 0.5))
    a = render_eye(rig, near.surfaces + far.surfaces, "left")
    b = render_eye(rig, far.surfaces + near.surfaces, "left")
    assert np.array_equal(a.owner, b.owner) and np.array_equal(a.image, b.image)
    overlap = (render_eye(rig, near.surfaces, "left").owner == 0) & (render_eye(rig, far.surfaces, "left").owner == 1)
    assert overlap.sum() > 1000
    assert np.all(a.owner[overlap] == 0)
    assert np.all(a.depth_m[overlap] < 1.5)


def test_front_side_and_top_faces_show_as_the_camera_sees_them(rig):
    """A carton left of and below the camera shows its front, right side and top; never its left, back, bottom."""
    c = carton_at(0, 0.6, 1.3, z_m=0.4, size_m=(0.4, 0.4, 0.3))
    drawn = {}
    for face in ("front", "back", "left", "right", "top", "bottom"):
        owner = render_eye(rig, [s for s in c.surfaces if s.face == face], "left").owner
        drawn[face] = int((owner == 0).sum())
    assert drawn["front"] > 5000 and drawn["right"] > 1000 and drawn["top"] > 1000
    assert drawn["back"] == drawn["left"] == drawn["bottom"] == 0
    # with all faces in, the visible ones tile the outline without gaps
    full = render_eye(rig, c.surfaces, "left").owner == 0
    assert full.sum() == drawn["front"] + drawn["right"] + drawn["top"]
    above = carton_at(1, 1.8, 1.3, z_m=1.6, size_m=(0.4, 0.4, 0.3))
    seen = {f: int((render_eye(rig, [s for s in above.surfaces if s.face == f], "left").owner == 1).sum())
            for f in ("left", "bottom", "top", "right")}
    assert seen["left"] > 1000 and seen["bottom"] > 1000 and seen["top"] == seen["right"] == 0


def test_depth_is_the_plane_z_per_pixel(rig):
    c = carton(0, (1.25, 1.9, 0.9), (0.5, 0.4, 0.4), yaw_deg=20.0)
    r = render_eye(rig, [s for s in c.surfaces if s.face == "front"], "left")
    vs, us = np.nonzero(r.owner == 0)
    xyz = rig.backproject(us, vs, r.depth_m[vs, us])
    front = rig.world_to_cam(c.corners_world_m()[[0, 1, 4, 5]])
    normal = np.cross(front[1] - front[0], front[2] - front[0])
    normal /= np.linalg.norm(normal)
    assert np.abs((xyz - front[0]) @ normal).max() < 2e-5  # float32 depth on a 2 m plane
    assert np.isinf(r.depth_m[r.owner == -1]).all()


def test_gap_shadows_darken_gaps_and_leave_faces_lit(rig):
    left = carton_at(0, 1.0, 1.5, size_m=(0.4, 0.4, 0.4))
    right = carton_at(1, 1.43, 1.5, size_m=(0.4, 0.4, 0.4))  # a 3 cm gap between them
    back = carton_at(2, 1.2, 1.9, size_m=(1.2, 0.4, 0.8))  # the row behind, seen through the gap
    surfaces = left.surfaces + right.surfaces + back.surfaces
    lit = render_eye(rig, surfaces, "left")
    gain = gap_shadow_gain(lit.depth_m)
    gap_u = int(round(rig.project_world([[1.215, 1.9, 1.0]], "left")[0, 0]))
    v = int(round(rig.K_left[1, 2]))
    assert lit.owner[v, gap_u] == 2
    assert gain[v, gap_u] < 0.75
    assert gain[v, gap_u - 60] == pytest.approx(1.0, abs=1e-3)  # the middle of a face
    flat = render_eye(rig, surfaces, "left", gap_shadows=False)
    assert lit.image[v, gap_u].mean() < 0.8 * flat.image[v, gap_u].mean()


def test_lamps_light_faces_with_a_gradient(rig):
    def grey(w, h, texel_m):
        return np.full((h, w, 3), 128, np.uint8)

    c = carton_at(0, 1.2, 1.5, size_m=(0.6, 0.4, 0.5), texture=grey)
    s = scene(rig, [c])
    s.ambient = 0.3
    s.lamps = [Lamp((0.2, 0.5, 1.0), 1.0)]  # low, to the left, in front
    for surface in s.all_surfaces():
        surface.set_lighting(s.shade)
    image = render_stereo(rig, s, eyes=("left",)).left.image[..., 1].astype(np.float64)
    x1, y1, x2, y2 = _box_px(render_eye(rig, c.surfaces, "left").owner, 0).astype(int)
    v = (y1 + y2) // 2
    near_lamp, far_side = image[v, x1 + 10], image[v, x2 - 10]
    assert near_lamp > far_side + 5  # brighter toward the lamp
    assert far_side > 0.3 * 128 * 0.9  # never darker than the ambient light alone


def test_a_distorted_eye_is_filled_to_its_corners_and_boxes_follow_the_curved_edges():
    rig = StereoRig.zed2i(D_left=[-0.12, 0.03, 0, 0, 0], D_right=[-0.1, 0.02, 0.0005, 0, 0])
    pad_left, pad_top, cw, ch = rig.ideal_canvas("left")
    assert pad_left > 20 and pad_top > 10 and cw > rig.width + 40
    wall = carton_at(9, 1.2, 3.0, size_m=(12.0, 0.1, 8.0))  # fills the view, and more
    c = carton(0, (0.6, 1.35, 1.35), (0.3, 0.3, 0.25))  # toward the top-left corner: strongly curved there
    r = render_eye(rig, wall.surfaces + c.surfaces, "left")
    assert (r.owner >= 0).all()  # no blank border: every pixel sees the scene
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(CORNER_SIGNS[i] != CORNER_SIGNS[j]) == 1]
    corners = c.corners_world_m()
    t = np.linspace(0, 1, 200)[:, None]
    outline = rig.project_world(np.concatenate([corners[i] * (1 - t) + corners[j] * t for i, j in edges]), "left")
    expected = np.array([*outline.min(0), *outline.max(0)])
    assert np.abs(_box_px(r.owner, 0) - expected).max() < 1.0  # nearest-sample remap of the owner buffer


def test_dented_faces_stay_flat_pieces_and_keep_their_print(rig):
    size = np.array([0.4, 0.4, 0.3])
    dent = {int(np.flatnonzero((CORNER_SIGNS == [-1, -1, 1]).all(1))[0]): np.array([0.03, 0.03, -0.04])}
    from handmade import speckle

    T = carton(0, (1.2, 1.7, 1.0)).T_world_carton
    surfaces = box_surfaces(0, "carton", T, size, lambda f: speckle(1), lambda f: 0.003, dent)
    front = [s for s in surfaces if s.face == "front"]
    assert len(front) == 2  # bent along a diagonal into two flat triangles
    for s in front:
        d = s.xyz_world_m - s.xyz_world_m[0]
        assert abs(np.linalg.det(np.stack([d[1], d[2], s.normal_world]))) > 0  # a proper plane
    owner = render_eye(rig, surfaces, "left").owner
    ys, xs = np.nonzero(owner == 0)
    corner_px = rig.project_world(T[:3, :3] @ (size / 2 * [-1, -1, 1] + dent[1]) + T[:3, 3], "left")[0]
    # the dented corner is pushed in: the outline's top-left pixel is inside the undented box
    assert xs.min() - 0.5 <= corner_px[0] + 0.5 and ys.min() - 0.5 <= corner_px[1] + 0.5
    assert cv2.countNonZero((owner == 0).astype(np.uint8)) > 5000
