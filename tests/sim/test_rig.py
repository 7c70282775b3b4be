"""The simulated rig: shared frame conventions, projection and the true calibration."""

import numpy as np
import pytest

from sim.errors import SimError
from sim.rig import StereoRig, camera_pose_world, invert_pose


def test_default_rig_is_a_zed2i_on_the_gantry():
    rig = StereoRig.zed2i()
    assert rig.image_size == (1280, 720)
    assert rig.baseline_m == pytest.approx(0.120)
    assert rig.focal_px == 700.0
    assert rig.is_rectified
    # cam x -> world +X, cam y -> world -Z, cam z -> world +Y; camera at (1.20, 0.00, 1.00) m
    np.testing.assert_allclose(rig.T_world_cam[:3, :3], [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    np.testing.assert_allclose(rig.T_world_cam[:3, 3], [1.20, 0.00, 1.00])
    np.testing.assert_allclose(rig.T_world_eye("right")[:3, 3], [1.32, 0.00, 1.00])


def test_projection_gives_the_ideal_disparity():
    rig = StereoRig.zed2i()
    xyz_world_m = np.array([[1.5, 2.1, 0.7]])
    left_px = rig.project_world(xyz_world_m, "left")
    right_px = rig.project_world(xyz_world_m, "right")
    z_cam_m = rig.world_to_cam(xyz_world_m)[0, 2]
    assert z_cam_m == pytest.approx(2.1)
    assert left_px[0, 0] - right_px[0, 0] == pytest.approx(rig.disparity_px(z_cam_m))
    assert left_px[0, 1] == pytest.approx(right_px[0, 1])
    back = rig.cam_to_world(rig.backproject(left_px[:, 0], left_px[:, 1], [z_cam_m]))
    np.testing.assert_allclose(back, xyz_world_m, atol=1e-12)


def test_distortion_maps_invert_the_projection():
    rig = StereoRig.zed2i(D_left=[-0.08, 0.03, 0.001, -0.0005, 0.0])
    xyz_cam_m = np.array([[0.9, 0.45, 1.5], [-0.6, -0.3, 1.2]])
    distorted_px = rig.project(xyz_cam_m, "left")
    ideal_px = rig.project(xyz_cam_m, "left", distort=False)
    map_x, map_y = rig.distortion_maps("left")
    for (ud, vd), (ui, vi) in zip(distorted_px, ideal_px):
        # bilinear lookup of the map at the distorted pixel must give the ideal pixel
        u0, v0 = int(ud), int(vd)
        fu, fv = ud - u0, vd - v0
        def bilinear(m):
            return ((1 - fu) * (1 - fv) * m[v0, u0] + fu * (1 - fv) * m[v0, u0 + 1]
                    + (1 - fu) * fv * m[v0 + 1, u0] + fu * fv * m[v0 + 1, u0 + 1])
        assert bilinear(map_x) == pytest.approx(ui, abs=0.02)
        assert bilinear(map_y) == pytest.approx(vi, abs=0.02)
    assert rig.distortion_maps("right") is None


def test_true_calibration_is_plain_arrays():
    rig = StereoRig.zed2i(T_world_cam=camera_pose_world((1.0, 0.1, 1.4), pitch_down_deg=10))
    calib = rig.true_calibration()
    assert set(calib) >= {"K_left", "D_left", "K_right", "D_right", "R", "T", "image_size", "T_world_cam"}
    np.testing.assert_allclose(calib["T"], [-0.12, 0, 0])
    # pitched down: the optical axis (cam z) points forward and below the horizon
    axis_world = calib["T_world_cam"][:3, 2]
    assert axis_world[1] > 0.9 and axis_world[2] < -0.1
    np.testing.assert_allclose(invert_pose(calib["T_world_cam"]) @ calib["T_world_cam"], np.eye(4), atol=1e-12)


def test_bad_rig_is_refused():
    with pytest.raises(SimError, match="K_left must be 3x3"):
        StereoRig(image_size=(640, 480), K_left=np.eye(2), D_left=np.zeros(5), K_right=np.eye(3),
                  D_right=np.zeros(5), R=np.eye(3), T=[-0.12, 0, 0])
    with pytest.raises(SimError, match="eye must be"):
        StereoRig.zed2i().K("middle")
