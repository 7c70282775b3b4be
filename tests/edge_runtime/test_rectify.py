"""The rectify stage: row-aligned eyes from a distorted, toed-in rig; pass-through for the ideal one."""

import cv2
import numpy as np
import pytest

from calib.board import BoardDetector, BoardSpec
from calib.errors import CalibrationError
from calib.sim_rig import sim_calibration, sim_rig
from edge_runtime.rectify import LazyEye, Rectifier
from sim.boards import Checkerboard, calibration_poses, render_board_pair

BOARD = Checkerboard(9, 6, 0.06)
SPEC = BoardSpec("checkerboard", 9, 6, 0.06)


@pytest.fixture(scope="module")
def distorted():
    rig = sim_rig("distorted")
    cal = sim_calibration(rig)
    views = [render_board_pair(rig, BOARD, pose, noise_sigma=1.0, seed=i)
             for i, pose in enumerate(calibration_poses(rig, BOARD, n=3, seed=11))]
    return rig, cal, Rectifier(cal), views


def test_rectified_eyes_share_rows(distorted):
    _rig, _cal, rectifier, views = distorted
    assert not rectifier.identity
    detector = BoardDetector(SPEC)
    for view in views:
        left, right = rectifier.rectify(view.left, view.right)
        assert left.shape == view.left.shape and left.dtype == np.uint8
        cl, cr = detector.detect(left), detector.detect(right)
        assert cl is not None and cr is not None
        dy = np.abs(cl.xy_px[:, 1] - cr.xy_px[:, 1])
        assert dy.mean() < 0.1 and dy.max() < 0.3
        # The raw images do not share rows: the check can fail.
        raw_dy = np.abs(view.corners_left_px[:, 1] - view.corners_right_px[:, 1])
        assert raw_dy.max() > 1.0


def test_raw_to_rect_px_lands_where_the_rectified_image_shows_the_corner(distorted):
    _rig, _cal, rectifier, views = distorted
    view = views[0]
    left, _right = rectifier.rectify(view.left, view.right)
    found = BoardDetector(SPEC).detect(left)
    mapped = rectifier.raw_to_rect_px(view.corners_left_px, "left")
    assert np.abs(mapped - found.xy_px).max() < 0.3
    assert rectifier.raw_to_rect_px(np.zeros((0, 2))).shape == (0, 2)


def test_rectified_region_has_no_black_border(distorted):
    _rig, _cal, rectifier, views = distorted
    white = np.full_like(views[0].left, 255)
    left, right = rectifier.rectify(white, white)
    assert left.min() > 0 and right.min() > 0


def test_ideal_rig_passes_frames_through():
    rectifier = Rectifier(sim_calibration(sim_rig("zed2i")))
    assert rectifier.identity
    left = np.random.default_rng(0).integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    out_l, out_r = rectifier.rectify(left, left)
    assert out_l is left and out_r is left


def test_wrong_image_size_is_refused():
    rectifier = Rectifier(sim_calibration())
    small = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(CalibrationError, match=r"1280x720 images, but the left camera images are 640x480"):
        rectifier.rectify(small, small)


@pytest.fixture(scope="module")
def distorted_scene(distorted):
    from sim.live import LiveStack

    rig, _cal, rectifier, _views = distorted
    left, right, _truth = LiveStack(seed=1001, rig=rig).frame()
    return rectifier, left, right, rectifier.rectify(left, right)


def test_lazy_eye_remaps_only_the_regions_asked_for_and_exactly(distorted_scene):
    rectifier, left, right, (full_left, full_right) = distorted_scene
    pair = rectifier.rectify_lazy(left, right)
    assert isinstance(pair.right, LazyEye) and pair.left_small is None
    pair.right.ensure(100, 220, 300, 520)
    assert pair.right.remapped_px == 120 * 220
    assert np.array_equal(pair.right.image[100:220, 300:520], full_right[100:220, 300:520])
    pair.right.ensure(120, 200, 350, 500)  # inside what is done: not remapped again
    pair.right.ensure(-50, 10, 1270, 1400)  # clipped to the image
    assert pair.right.remapped_px == 120 * 220 + 10 * 10
    assert np.array_equal(pair.right.ensure(400, 410, 0, 1280)[400:410], full_right[400:410])
    assert np.array_equal(pair.left.full(), full_left) and pair.left.remapped_px == 720 * 1280


def test_left_eye_at_the_detectors_scale_matches_resizing_the_full_one(distorted_scene):
    rectifier, left, right, (full_left, _r) = distorted_scene
    small = rectifier.rectify_lazy(left, right, small_wh=(640, 360)).left_small
    assert small.shape == (360, 640, 3) and small.dtype == np.uint8
    ref = cv2.resize(full_left, (640, 360), interpolation=cv2.INTER_LINEAR).astype(np.float64)
    diff = small.astype(np.float64) - ref
    assert np.abs(diff).mean() < 1.5 and abs(diff.mean()) < 0.3
    # No shift: against the reference moved by half a small pixel, the difference is clearly larger.
    moved = cv2.warpAffine(ref, np.float64([[1, 0, 0.5], [0, 1, 0]]), (640, 360), borderMode=cv2.BORDER_REPLICATE)
    assert np.abs(small[8:-8, 8:-8] - moved[8:-8, 8:-8]).mean() > 1.3 * np.abs(diff[8:-8, 8:-8]).mean()


def test_lazy_pair_of_the_ideal_rig_is_the_raw_frames():
    rectifier = Rectifier(sim_calibration(sim_rig("zed2i")))
    left = np.zeros((720, 1280, 3), np.uint8)
    pair = rectifier.rectify_lazy(left, left, small_wh=(640, 360))
    assert pair.left is left and pair.right is left and pair.left_small is None
    with pytest.raises(CalibrationError, match="right camera images are 640x480"):
        rectifier.rectify_lazy(left, np.zeros((480, 640, 3), np.uint8))


def test_the_console_thread_never_gets_rows_not_yet_written(distorted):
    """LazyEye.whole (the console's thread) reads the done marks without the lock while the loop thread
    remaps (cv2.remap lets go of the GIL): rows are marked only once written."""
    import threading

    _rig, _cal, rectifier, _views = distorted
    raw = np.random.default_rng(0).integers(1, 255, (720, 1280, 3), np.uint8)
    want = rectifier.rectify(raw, raw)[0]
    for _ in range(10):
        eye = rectifier.rectify_lazy(raw, raw, fill=0).left
        loop = threading.Thread(target=eye.full)
        loop.start()
        while not eye._rows_done.all() and loop.is_alive():
            pass
        seen = eye.whole().copy()
        loop.join()
        assert np.array_equal(seen, want)


def test_the_half_size_right_eye_is_made_only_when_read(distorted_scene):
    rectifier, left, right, _full = distorted_scene
    pair = rectifier.rectify_lazy(left, right, small_wh=(640, 360))
    assert callable(pair.right_half.raw) and pair.right_half.shape == (360, 640, 3)
    pair.right_half.ensure(10, 20, 30, 40)
    assert pair.right_half.raw.shape == (360, 640, 3)
    want = cv2.remap(cv2.resize(right, (640, 360), interpolation=cv2.INTER_LINEAR),
                     *rectifier._maps_at((640, 360), 1), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    assert np.array_equal(pair.right_half.full(), want)


def test_the_consoles_view_is_the_rectified_eye_at_its_size_without_the_whole_remap(distorted_scene):
    """eye_image(eye, size) of a lazy eye (the console's picture) is remapped straight from the raw image at
    that size: the INTER_LINEAR resize of the whole rectified eye, up to interpolating once instead of twice;
    nothing of the loop's buffer is written or marked."""
    from edge_runtime.rectify import eye_image

    rectifier, left, right, (full_left, _r) = distorted_scene
    pair = rectifier.rectify_lazy(left, right, small_wh=(640, 360), fill=0)
    view = eye_image(pair.left, (960, 540))
    assert view.shape == (540, 960, 3) and view.dtype == np.uint8
    ref = cv2.resize(full_left, (960, 540), interpolation=cv2.INTER_LINEAR).astype(np.float64)
    diff = np.abs(view.astype(np.float64) - ref)[8:-8, 8:-8]
    # 0.99 here; maps without the pixel-centre shift (0.125 px at 0.75) give 1.20, half a pixel off 1.96.
    assert diff.mean() < 1.1
    assert pair.left.remapped_px == 0 and not pair.left.image.any()
    # Once the loop has the eye whole, the view is the plain resize of it; an array is resized as it is.
    pair.left.full()
    assert np.array_equal(eye_image(pair.left, (960, 540)), ref.astype(np.uint8))
    assert np.array_equal(eye_image(full_left, (960, 540)), ref.astype(np.uint8))
    assert eye_image(full_left, (1280, 720)) is full_left
