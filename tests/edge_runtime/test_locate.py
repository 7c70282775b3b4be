"""The locate stage against exact geometry: planar faces with known disparity, and real sim scenes."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from calib.locate_bench import _face_box_rect, _raw_box_to_rect
from calib.sim_rig import sim_calibration, sim_rig
from edge_runtime.locate import Locator
from edge_runtime.rectify import Rectifier
from sim.effects import Conditions
from sim.scene import SceneConfig
from sim.stereo import synthesize

_spec = importlib.util.spec_from_file_location("planar_scene", Path(__file__).with_name("planar_scene.py"))
planar_scene = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(planar_scene)
face_box_px, render = planar_scene.face_box_px, planar_scene.render

RIG = sim_rig("zed2i")
CAL = sim_calibration(RIG)


def _dets(boxes):
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    return np.column_stack([boxes, np.ones(len(boxes)), np.zeros(len(boxes))])


@pytest.fixture(scope="module")
def planar():
    faces = [((-0.45, 0.10, 1.2), 0.40, 0.30, 0.0, False), ((0.25, -0.05, 1.8), 0.40, 0.30, 0.0, False),
             ((0.05, 0.30, 2.4), 0.40, 0.30, 20.0, False)]
    left, right = render(RIG, faces, seed=3, noise_sigma=2.0)
    boxes = [face_box_px(RIG, c, fw, fh, yaw) for c, fw, fh, yaw, _ in faces]
    return left, right, faces, boxes


@pytest.mark.parametrize("method, tol_mm", [("box", 5.0), ("sgbm", 25.0)])
def test_planar_faces_are_located_in_camera_and_world(planar, method, tol_mm):
    left, right, faces, boxes = planar
    located = Locator(CAL, method).locate(left, right, _dets(boxes))
    assert located.ok.all(), located.reason
    truth_cam = np.array([c for c, *_ in faces])
    err_mm = np.linalg.norm(located.xyz_cam_m - truth_cam, axis=1) * 1e3
    assert err_mm.max() < tol_mm, err_mm
    truth_world = truth_cam @ CAL.T_world_cam[:3, :3].T + CAL.T_world_cam[:3, 3]
    np.testing.assert_allclose(located.xyz_world_m, truth_world, atol=tol_mm / 1e3)
    # The world frame is the gantry's: +Y toward the stack (camera z), +Z up (camera -y).
    np.testing.assert_allclose(located.xyz_world_m[:, 1], located.xyz_cam_m[:, 2], atol=1e-9)
    assert located.method == method and located.t_ms > 0


def test_disparity_is_sub_pixel(planar):
    left, right, faces, boxes = planar
    located = Locator(CAL).locate(left, right, _dets(boxes[:2]))
    true_d = RIG.disparity_px([faces[0][0][2], faces[1][0][2]])
    assert np.abs(located.disparity_px - true_d).max() < 0.05


def test_plain_face_is_located_by_its_outline_or_rejected_never_guessed():
    faces = [((0.0, 0.0, 1.6), 0.45, 0.35, 0.0, True)]
    left, right = render(RIG, faces, seed=5, noise_sigma=2.0)
    box = face_box_px(RIG, *faces[0][:4])
    located = Locator(CAL).locate(left, right, _dets([box]))
    if located.ok[0]:
        assert np.linalg.norm(located.xyz_cam_m[0] - faces[0][0]) < 0.01
    else:
        assert located.reason[0] in ("low-texture", "low-confidence", "ambiguous")
        assert np.isnan(located.xyz_world_m[0]).all()


def test_a_featureless_box_is_rejected():
    grey = np.full((720, 1280, 3), 128, np.uint8)
    located = Locator(CAL).locate(grey, grey, _dets([[500, 300, 700, 450]]))
    assert not located.ok[0] and located.reason[0] in ("low-texture", "ambiguous", "low-confidence")
    assert np.isnan(located.xyz_cam_m[0]).all()


def test_box_at_the_image_border_is_cut_off(planar):
    left, right, _faces, boxes = planar
    cut = boxes[0].copy()
    cut[0] = -0.5
    located = Locator(CAL).locate(left, right, _dets([cut, boxes[1]]))
    assert located.reason == ("cut-off", "ok")
    assert located.ok.tolist() == [False, True]
    # A detector's box stops a few px short of the frame edge that cuts the carton: within border_px (8)
    # of it counts as cut off too; with border_px 1 only a box on the edge does.
    near = boxes[0].copy()
    near[0] = 5.0
    assert Locator(CAL).locate(left, right, _dets([near])).reason == ("cut-off",)
    assert Locator(CAL, border_px=1.0).locate(left, right, _dets([near])).reason != ("cut-off",)


def test_no_detections():
    grey = np.zeros((720, 1280, 3), np.uint8)
    located = Locator(CAL).locate(grey, grey, np.zeros((0, 6)))
    assert len(located) == 0 and located.xyz_world_m.shape == (0, 3)


@pytest.mark.parametrize("rig_name", ["zed2i", "distorted"])
def test_sim_scenes_with_front_face_boxes_meet_the_5_mm_mean(rig_name):
    """Cold-store noise, 1-2.5 m, the front faces' own outlines as boxes: the stereo part alone."""
    rig = sim_rig(rig_name)
    cal = sim_calibration(rig)
    rectifier, locator = Rectifier(cal), Locator(cal)
    errs = []
    for seed in (1001, 1002):
        sample = synthesize(rig, seed, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
        left, right = rectifier.rectify(sample.left, sample.right)
        labelled = [t for t in sample.truth if not t.left.ignore]
        owner = sample.render.left.owner
        faces = [(t, _face_box_rect(cal, rig, sample.render.scene.carton(t.carton_id), owner)) for t in labelled]
        faces = [(t, b) for t, b in faces if b is not None]
        located = locator.locate(left, right, _dets([b for _t, b in faces]))
        for (t, _b), ok, xyz in zip(faces, located.ok, located.xyz_world_m):
            if ok and 1.0 <= t.face_centre_cam_m[2] <= 2.5:
                errs.append(np.linalg.norm(xyz - t.face_centre_world_m) * 1e3)
        assert located.ok.sum() >= 0.6 * len(faces)
    errs = np.array(errs)
    assert len(errs) >= 10
    # The target is mean <= 5 mm, p95 <= 12 mm; `coldpick calib locate-bench` measures it on 40
    # scenes. Two scenes give too few faces for a stable p95, so this test bounds it at 15 mm.
    assert errs.mean() <= 5.0 and np.percentile(errs, 95) <= 15.0, (errs.mean(), np.percentile(errs, 95))


def _sim_carton(seed: int, carton_id: int):
    """One carton of a sim scene under cold noise: (sample, its truth, its front-face outline box)."""
    sample = synthesize(RIG, seed, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
    truth = next(t for t in sample.truth if t.carton_id == carton_id)
    return sample, truth, _face_box_rect(CAL, RIG, sample.render.scene.carton(carton_id))


def test_a_top_layer_cartons_true_box_with_its_top_face_gives_the_front_face_centre():
    """Seed 1010, carton 1: a one-layer stack below the camera, so its visible box takes in 22 px of top face."""
    sample, truth, face = _sim_carton(1010, 1)
    assert truth.layer == max(t.layer for t in sample.truth)  # the top layer: the planner picks it first
    box = truth.left.xyxy_px
    assert face[1] - box[1] > 15  # the box reaches well above the front face
    located = Locator(CAL, min_confidence=0.7).refine_one(sample.left, sample.right, box)
    assert located.ok[0] and located.refined[0], located.reason
    assert abs(located.face_xyxy_px[0, 1] - face[1]) < 2.0  # narrowed to the front face's top edge
    err_mm = np.linalg.norm(located.xyz_world_m[0] - truth.face_centre_world_m) * 1e3
    wide = Locator(CAL, min_confidence=0.7, narrow=False).refine_one(sample.left, sample.right, box)
    wide_mm = np.linalg.norm(wide.xyz_world_m[0] - truth.face_centre_world_m) * 1e3
    # Within the p95 bound (12 mm) for this one carton; the box's own centre is 2-3 cm off.
    assert err_mm <= 12.0 and wide_mm > 20.0, (err_mm, wide_mm)


def test_a_carton_whose_face_a_nearer_surface_bounds_is_rejected_as_occluded():
    """Seed 1019, carton 6: something nearer hides the bottom 6 px of its front face."""
    sample, truth, face = _sim_carton(1019, 6)
    box = truth.left.xyxy_px
    assert face[3] - box[3] > 4  # the face goes on below the visible box
    located = Locator(CAL, min_confidence=0.7).refine_one(sample.left, sample.right, box)
    assert located.reason == ("occluded",) and not located.ok[0]
    assert np.isnan(located.xyz_world_m[0]).all()


def _labelled_dets(sample):
    """The sim's visible boxes of a scene's labelled cartons as detections (M, 6), and their truths."""
    labelled = [t for t in sample.truth if not t.left.ignore]
    return _dets([t.left.xyxy_px for t in labelled]), labelled


@pytest.mark.parametrize("seed, carton_id, side", [(1036, 4, "top and right"), (1036, 6, "top"), (1022, 5, "right"),
                                                    (1005, 33, "left")])
def test_neighbouring_detections_bound_a_box_that_reaches_over_them(seed, carton_id, side):
    """A top face seen beside a narrower carton above, and its back edge over the next carton in the row, take
    the visible box over fronts at the face's own depth, which the stereo cannot separate: the detections of
    those cartons bound it."""
    sample, truth, face = _sim_carton(seed, carton_id)
    dets, _labelled = _labelled_dets(sample)
    box = truth.left.xyxy_px
    assert np.abs(box - face).max() > 25  # the box reaches well past the front face (on the named side)
    locator = Locator(CAL, min_confidence=0.7)
    located = locator.refine_one(sample.left, sample.right, box, neighbours=dets)
    assert located.ok[0], located.reason
    np.testing.assert_array_less(np.abs(located.face_xyxy_px[0] - face), 3.0)  # every side within 3 px
    err_mm = np.linalg.norm(located.xyz_world_m[0] - truth.face_centre_world_m) * 1e3
    alone = locator.refine_one(sample.left, sample.right, box)
    alone_mm = np.linalg.norm(alone.xyz_world_m[0] - truth.face_centre_world_m) * 1e3
    assert err_mm <= 12.0 and alone_mm > 20.0, (err_mm, alone_mm)


def test_refine_one_with_the_frames_detections_matches_the_full_pass_on_a_sim_scene():
    sample, _truth, _face = _sim_carton(1036, 4)
    dets, _labelled = _labelled_dets(sample)
    locator = Locator(CAL, min_confidence=0.7)
    full = locator.locate(sample.left, sample.right, dets)
    for i in range(len(dets)):
        one = locator.refine_one(sample.left, sample.right, dets[i], neighbours=dets)
        assert one.reason[0] == full.reason[i]
        np.testing.assert_allclose(one.xyz_world_m[0], full.xyz_world_m[i], atol=1e-9)
    # And the old call, without neighbours, still works: the stereo alone bounds the face.
    i = int(np.flatnonzero(full.ok)[0])
    assert locator.refine_one(sample.left, sample.right, dets[i]).refined[0]



def test_refine_one_with_no_other_detection_in_the_frame(planar):
    """A frame whose only detection is the one refined (seed 3000 of locate-bench: the loop's refine_one got
    neighbours=dets of one box, and _bounding of no boxes returned 3 index arrays of 5)."""
    left, right, _faces, boxes = planar
    locator = Locator(CAL, min_confidence=0.7)
    one = locator.refine_one(left, right, _dets([boxes[0]])[0], neighbours=_dets([boxes[0]]))
    full = locator.locate(left, right, _dets([boxes[0]]))
    assert one.reason == full.reason and one.ok[0]
    np.testing.assert_allclose(one.xyz_world_m, full.xyz_world_m, atol=1e-9)

def test_a_face_another_detection_covers_by_half_is_rejected_as_occluded():
    """Seed 1034, carton 7: its visible box takes in a nearer carton over half its width, and the match lands
    on that carton's front (50 cm off) unless that carton's detection says what is in front."""
    sample, truth, _face = _sim_carton(1034, 7)
    dets, _labelled = _labelled_dets(sample)
    box = truth.left.xyxy_px
    locator = Locator(CAL, min_confidence=0.7)
    alone = locator.refine_one(sample.left, sample.right, box)
    assert alone.ok[0] and np.linalg.norm(alone.xyz_world_m[0] - truth.face_centre_world_m) > 0.3
    located = locator.refine_one(sample.left, sample.right, box, neighbours=dets)
    assert located.reason == ("occluded",) and not located.ok[0]


def test_coarse_locates_every_box_cheaply_and_refine_one_matches_the_full_pass(planar):
    left, right, faces, boxes = planar
    locator = Locator(CAL)
    coarse = locator.locate(left, right, _dets(boxes), refine=False)
    full = locator.locate(left, right, _dets(boxes))
    assert coarse.ok.all() and not coarse.refined.any() and full.refined.all()
    truth_cam = np.array([c for c, *_ in faces])
    # Coarse: the disparity to about a pixel at its level, so centimetres in depth; enough to order rows.
    assert np.abs(coarse.xyz_cam_m - truth_cam).max() < 0.1
    one = locator.refine_one(left, right, _dets(boxes)[1])
    np.testing.assert_allclose(one.xyz_world_m[0], full.xyz_world_m[1], atol=1e-9)
    assert one.reason[0] == full.reason[1] == "ok"


def test_flat_planes_take_the_box_centre_as_the_general_formula_does():
    # face_centre's shortcut for flat planes (every coarse face) must give what the four-ray formula gives;
    # a tilt of 1e-12 px/px forces the formula.
    locator = Locator(sim_calibration(sim_rig("zed2i")))
    boxes = np.array([[400.0, 200.0, 520.0, 290.0], [700.0, 420.0, 820.0, 530.0], [10.0, 10.0, 50.0, 40.0]])
    flat = np.array([[40.0, 0.0, 0.0], [36.5, 0.0, 0.0], [np.nan, np.nan, np.nan]])
    tilted = flat + np.array([0.0, 1e-12, 0.0])
    a, b = locator.face_centre(boxes, flat), locator.face_centre(boxes, tilted)
    np.testing.assert_allclose(a[:2], b[:2], atol=1e-9)
    assert np.isnan(a[2]).all() and np.isfinite(a[:2]).all()


def test_the_refined_depth_is_checked_against_the_coarse_search_on_the_final_face():
    """Seed 1023, carton 8: stretch film over the face; without the film mask the fine fit locks onto the
    film's stripes (1.4 px nearer), the coarse search on the narrowed face does not, and the refined depth
    keeps to it. (The gradient-domain check is off here; with it on and no blend, the film-locked fit is
    rejected instead. With the film mask, the default, the fit itself finds the face.)"""
    sample, truth, _face = _sim_carton(1023, 8)
    box = truth.left.xyxy_px
    err_mm = {}
    for blend_px in (0.0, 0.5):
        located = Locator(CAL, min_confidence=0.7, blend_px=blend_px, grad_radius_px=0, film_mask=False).refine_one(
            sample.left, sample.right, box)
        assert located.ok[0], located.reason
        err_mm[blend_px] = abs(located.xyz_world_m[0, 1] - truth.face_centre_world_m[1]) * 1e3  # depth (world Y)
    assert err_mm[0.5] < 10.0 and err_mm[0.0] > 30.0, err_mm
    unblended = Locator(CAL, min_confidence=0.7, blend_px=0.0, film_mask=False).refine_one(sample.left, sample.right,
                                                                                           box)
    assert unblended.reason[0] == "low-confidence", unblended.reason
    located = Locator(CAL, min_confidence=0.7).refine_one(sample.left, sample.right, box)
    assert located.ok[0] and abs(located.xyz_world_m[0, 1] - truth.face_centre_world_m[1]) * 1e3 < 10.0


def test_the_outline_fit_uses_the_pixels_inside_the_box_only():
    """A plain face on a textured far wall: the outline's margin takes in the wall (disparity 0), which
    pulls a fit over the whole region off the face's disparity."""
    from edge_runtime.locate import _clip_box, _refine_plane

    faces = [((0.0, 0.0, 1.3), 0.45, 0.35, 0.0, True), ((0.0, 0.0, 1.6), 0.45, 0.35, 0.0, True)]
    err = {None: [], "box": []}
    for face in faces:
        left, right = render(RIG, [face], seed=5, noise_sigma=2.0)
        gl, gr = left[..., 0], right[..., 0]
        box = face_box_px(RIG, *face[:4])
        x0, y0, x1, y1 = box
        grown = _clip_box((x0 - 0.08 * (x1 - x0), y0 - 0.08 * (y1 - y0), x1 + 0.08 * (x1 - x0), y1 + 0.08 * (y1 - y0)),
                          1280, 720)
        d_true = float(RIG.disparity_px([face[0][2]])[0])
        for select in err:
            fit = _refine_plane(gl, gr, grown, ((x0 + x1) / 2, (y0 + y1) / 2), d_true + 0.4,
                                select_px=None if select is None else box)
            err[select].append(abs(fit[0] - d_true))
    assert max(err["box"]) < 0.03 and max(err[None]) > 0.08, err


def test_a_coarse_search_at_a_downscaled_level_overrules_the_fine_fit_only_beyond_its_own_grid():
    """Seed 1000, carton 6: a large face (coarse level 2, a 4 px grid); the fine fit is 0.02 px off, the
    coarse search 0.53 px. Overruling beyond a flat 0.5 px put the depth 15 mm off."""
    sample, truth, face = _sim_carton(1000, 6)
    located = Locator(CAL, min_confidence=0.7).refine_one(sample.left, sample.right, face)
    assert located.ok[0], located.reason
    assert abs(located.xyz_world_m[0, 1] - truth.face_centre_world_m[1]) * 1e3 < 5.0


def test_an_outline_match_at_another_disparity_than_the_inner_part_is_not_taken():
    """Seed 1031, carton 14: a plain dark face whose inner part matches 32 px off and whose outline matches
    right. Two different matches: neither may carry the face through the bar (it did, 65 cm off)."""
    sample, truth, face = _sim_carton(1031, 14)
    for narrow in (False, True):
        located = Locator(CAL, min_confidence=0.7, narrow=narrow).refine_one(sample.left, sample.right, face)
        if located.ok[0]:
            assert np.linalg.norm(located.xyz_world_m[0] - truth.face_centre_world_m) < 0.02, located.xyz_world_m


def test_front_face_labels_without_the_narrowing_meet_the_5_mm_mean():
    """The boxes a front-face detector is trained on (sim.truth front_label), located as the loop locates a
    front-face model's boxes (narrow=False): the same target as the faces' outlines."""
    rectifier, locator = Rectifier(CAL), Locator(CAL, min_confidence=0.7, narrow=False)
    errs, n = [], 0
    for seed in (1001, 1002):
        sample = synthesize(RIG, seed, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
        left, right = rectifier.rectify(sample.left, sample.right)
        fronts = [t for t in sample.truth if t.left.front_label]
        boxes = [_raw_box_to_rect(rectifier, t.left.front_xyxy_px) for t in fronts]
        located = locator.locate(left, right, _dets(boxes))
        n += len(fronts)
        for t, ok, xyz in zip(fronts, located.ok, located.xyz_world_m):
            if ok and 1.0 <= t.face_centre_cam_m[2] <= 2.5:
                errs.append(np.linalg.norm(xyz - t.face_centre_world_m) * 1e3)
    errs = np.array(errs)
    assert len(errs) >= 0.5 * n and len(errs) >= 10
    assert errs.mean() <= 5.0 and np.percentile(errs, 95) <= 15.0, (errs.mean(), np.percentile(errs, 95))


def test_a_face_matched_at_two_depths_in_the_gradient_domain_is_rejected_not_guessed():
    """Seed 2032, carton 47: a back-row face seen through a sheet of stretch film 10 px nearer. Every grey-
    level estimate (plane fit, coarse search, NCC peak) lands on the film, 27 cm near, within 0.01 px of
    one another; the x-gradient match peaks at the face. Two depths: the face is rejected, not reported."""
    sample, truth, face = _sim_carton(2032, 47)
    err_mm = {}
    for radius in (0, 8):
        located = Locator(CAL, min_confidence=0.7, grad_radius_px=radius).refine_one(sample.left, sample.right, face)
        err_mm[radius] = abs(located.xyz_world_m[0, 1] - truth.face_centre_world_m[1]) * 1e3 if located.ok[0] else None
        if radius:
            assert located.reason[0] == "low-confidence", located.reason
    assert err_mm[0] is not None and err_mm[0] > 100.0 and err_mm[8] is None, err_mm


def test_the_gradient_domain_match_is_averaged_into_the_refined_depth():
    """Seed 2019, carton 12: a plain face with a label, condensation on the left eye's window; the grey-level
    estimates agree 0.40 px near (25 mm), the x-gradient peak (NCC 0.46) is 0.06 px off and pulls the depth in."""
    sample, truth, face = _sim_carton(2019, 12)
    err_mm = {}
    for radius in (0, 8):
        located = Locator(CAL, min_confidence=0.7, grad_radius_px=radius).refine_one(sample.left, sample.right, face)
        assert located.ok[0], located.reason
        err_mm[radius] = abs(located.xyz_world_m[0, 1] - truth.face_centre_world_m[1]) * 1e3
    assert err_mm[8] < 8.0 and err_mm[0] > 18.0, err_mm


@pytest.mark.parametrize("seed, carton_id", [(2025, 6), (2036, 13), (2009, 6)])
def test_a_face_seen_through_stretch_film_is_matched_without_the_films_marks(seed, carton_id):
    """Back-row faces behind a loose sheet of stretch film (sim.scene `_film`): its specular streaks and its
    sheet's vertical edge lie 1-3 px nearer, and every estimate, grey-level and gradient, leaned to them
    (22-32 mm near). With the film's marks masked out of the refined matches the face's own print carries
    the depth."""
    import cv2

    sample, truth, face = _sim_carton(seed, carton_id)
    err_mm = {}
    for on in (False, True):
        locator = Locator(CAL, min_confidence=0.7, narrow=False, film_mask=on)
        located = locator.refine_one(sample.left, sample.right, face)
        assert located.ok[0], located.reason
        err_mm[on] = np.linalg.norm(located.xyz_world_m[0] - truth.face_centre_world_m) * 1e3
    assert err_mm[True] < 6.0 and err_mm[False] > 15.0, err_mm
    locator = Locator(CAL, narrow=False)
    inner = locator._inner(face, locator.inner_frac, *CAL.image_size)
    grey = cv2.cvtColor(sample.left, cv2.COLOR_BGR2GRAY)
    film = locator._film(grey, inner, locator.disparity_at(truth.face_centre_cam_m[2]))
    assert film is not None and 0.05 < film.mask.mean() < 0.5


@pytest.mark.parametrize("seed", [1001, 1002])
def test_faces_without_film_are_left_as_they_were(seed):
    """Scenes with no film sheet: no streak or sheet edge is seen on any front face, so nothing changes."""
    import cv2

    from edge_runtime.locate import STREAK_MAX_THICK_M, film_edges, film_streaks

    sample, _truth, _face = _sim_carton(seed, 0)
    assert not any(s.translucent for s in sample.render.scene.all_surfaces())
    labelled = [t for t in sample.truth if not t.left.ignore and t.left.front_label]
    dets = _dets([t.left.front_xyxy_px for t in labelled])
    located = {on: Locator(CAL, min_confidence=0.7, narrow=False, film_mask=on).locate(sample.left, sample.right, dets)
               for on in (False, True)}
    assert located[True].reason == located[False].reason and located[True].ok.sum() >= 6
    np.testing.assert_array_equal(located[True].xyz_world_m, located[False].xyz_world_m)
    grey = cv2.cvtColor(sample.left, cv2.COLOR_BGR2GRAY)
    locator = Locator(CAL)
    for det, t in zip(dets, labelled):
        inner = locator._inner(det[:4], locator.inner_frac, *CAL.image_size)
        thick_px = STREAK_MAX_THICK_M * locator.disparity_at(t.face_centre_cam_m[2]) / locator._baseline_m
        assert inner is None or (film_streaks(grey, inner, thick_px) is None and film_edges(grey, inner, 10.0) is None)


def test_a_plain_face_seen_through_film_is_rejected_where_the_gradient_match_does_not_confirm_it(tmp_path):
    """Seed 1011, carton 21, on the distorted rig with a calibration measured from 18 noisy board pairs (as
    `coldpick calib stereo` makes it): a plain face at 2.33 m behind a sheet of film. Its streak is found and
    masked, but what is left to match is the film's haze, 6.8 px nearer; the face was located 37.9 cm near
    at 0.76 confidence. The gradient images do not confirm that depth, so the face is rejected instead."""
    from calib.calibfile import load
    from edge_runtime.cli import main

    boards, cal_path = tmp_path / "boards", tmp_path / "distorted.json"
    assert main(["calib", "sim-boards", "--rig", "distorted", "--out", str(boards), "--count", "18", "--seed", "5"]) == 0
    assert main(["calib", "stereo", "--images", str(boards), "--board", "9x6", "--square", "0.06",
                 "--out", str(cal_path)]) == 0
    rig = sim_rig("distorted")
    cal = load(cal_path, expect_image_size=rig.image_size)
    rectifier = Rectifier(cal)
    sample = synthesize(rig, 1011, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
    truth = next(t for t in sample.truth if t.carton_id == 21)
    left, right = rectifier.rectify(sample.left, sample.right)
    box = _raw_box_to_rect(rectifier, truth.left.front_xyxy_px)
    located = {on: Locator(cal, min_confidence=0.7, narrow=False, film_confirm=on).refine_one(left, right, box)
               for on in (False, True)}
    assert located[False].ok[0]
    assert np.linalg.norm(located[False].xyz_world_m[0] - truth.face_centre_world_m) > 0.2  # 37.9 cm near
    assert not located[True].ok[0] and located[True].reason[0] == "low-confidence"


@pytest.mark.parametrize("narrow", [False, True])
def test_locating_on_lazily_rectified_eyes_gives_what_the_full_remap_gives(narrow):
    """The loop remaps only what locate reads (rectify.LazyEye). The pixels it has not asked for hold 0 here,
    so a read that skipped `ensure` would change a result: coarse, refined and refine_one all agree exactly."""
    rig = sim_rig("distorted")
    cal = sim_calibration(rig)
    rectifier, locator = Rectifier(cal), Locator(cal, narrow=narrow)
    sample = synthesize(rig, 1004, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
    owner = sample.render.left.owner
    boxes = [_face_box_rect(cal, rig, sample.render.scene.carton(t.carton_id), owner)
             for t in sample.truth if not t.left.ignore]
    dets = _dets([b for b in boxes if b is not None])
    assert len(dets) >= 6
    full = rectifier.rectify(sample.left, sample.right)
    for refine in (False, True):
        lazy = rectifier.rectify_lazy(sample.left, sample.right, fill=0)
        want, got = locator.locate(*full, dets, refine=refine), locator.locate(lazy.left, lazy.right, dets, refine=refine)
        assert got.reason == want.reason and got.ok.sum() >= 3
        np.testing.assert_array_equal(got.xyz_world_m, want.xyz_world_m)
        np.testing.assert_array_equal(got.confidence, want.confidence)
        # The coarse pass remaps a small part of each eye; the refine its boxes' rows, each row once.
        size = lazy.left.image[..., 0].size
        assert lazy.left.remapped_px < (1.0 if refine else 0.25) * size
        assert lazy.right.remapped_px < (1.3 if refine else 0.5) * size
    lazy = rectifier.rectify_lazy(sample.left, sample.right, fill=0)
    one, ref = (locator.refine_one(*pair, dets[2], neighbours=dets) for pair in ((lazy.left, lazy.right), full))
    np.testing.assert_array_equal(one.xyz_world_m, ref.xyz_world_m)


def test_every_pixel_the_coarse_kernel_reads_is_remapped_first():
    """The compiled coarse search reads the left eye over its box (rows y0*s..y1*s, columns x0*s..x1*s) and
    the right eye over the box's strip (columns (x0-dmax)*s..(x1-dmin)*s); with lazy eyes all of it must hold
    the rectified pixels when the kernel runs."""
    from edge_runtime import fastpath

    kernels = fastpath.use(None)
    if kernels is None:
        pytest.skip("the compiled kernels are not built here")
    rig = sim_rig("distorted")
    cal = sim_calibration(rig)
    rectifier, locator = Rectifier(cal), Locator(cal)
    sample = synthesize(rig, 1004, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
    owner = sample.render.left.owner
    boxes = [_face_box_rect(cal, rig, sample.render.scene.carton(t.carton_id), owner)
             for t in sample.truth if not t.left.ignore]
    full_l, full_r = rectifier.rectify(sample.left, sample.right)
    lazy = rectifier.rectify_lazy(sample.left, sample.right, fill=0)
    checked = []

    refs = {720: (full_l, full_r)}  # by the images' height: full resolution, or (below) half size

    class Checking:
        def coarse(self, left, right, x0, y0, x1, y1, s, dmin, dmax):
            want_l, want_r = refs[left.shape[0]]
            rows = slice(y0 * s, y1 * s)
            assert np.array_equal(left[rows, x0 * s:x1 * s], want_l[rows, x0 * s:x1 * s])
            assert np.array_equal(right[rows, (x0 - dmax) * s:(x1 - dmin) * s],
                                  want_r[rows, (x0 - dmax) * s:(x1 - dmin) * s])
            checked.append((left.shape[0], s))
            return kernels.coarse(left, right, x0, y0, x1, y1, s, dmin, dmax)

        def coarse_many(self, searches):  # the coarse pass's batch: checked when it runs
            return [self.coarse(*search) for search in searches]

        def __getattr__(self, name):  # coarse_plan reads no pixels
            return getattr(kernels, name)

    locator._kernels = Checking()
    dets = _dets([b for b in boxes if b is not None])
    locator.locate(lazy.left, lazy.right, dets, refine=False)
    assert len(checked) >= 6
    # The same on the half-size pair (the loop's coarse pass with the detector at 1:2): its right eye is read
    # over the strip at the half scale; its left eye is the detector's input, complete.
    import cv2

    half_r = cv2.remap(cv2.resize(sample.right, (640, 360), interpolation=cv2.INTER_LINEAR),
                       *rectifier._maps_at((640, 360), 1), cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    lazy = rectifier.rectify_lazy(sample.left, sample.right, small_wh=(640, 360), fill=0)
    refs[360], checked[:] = (lazy.left_small, half_r), []
    locator.locate(lazy.left, lazy.right, dets, refine=False, half=lazy.half)
    assert sum(h == 360 for h, _s in checked) >= 3


def test_the_coarse_search_on_the_half_size_pair_agrees_with_the_full_resolution_one():
    """With the detector at 1:2 the loop hands locate the pair at half size (RectifiedPair.half): the coarse
    search then reads it instead of averaging the full-resolution eyes. On 111 boxes of 12 scenes the reasons
    were all the same and the disparities within 0.22 px; here 3 scenes, within 0.5 px."""
    rig = sim_rig("distorted")
    cal = sim_calibration(rig)
    rectifier, locator = Rectifier(cal), Locator(cal)
    n = 0
    for seed in (1001, 1004, 1005):
        sample = synthesize(rig, seed, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
        owner = sample.render.left.owner
        boxes = [_face_box_rect(cal, rig, sample.render.scene.carton(t.carton_id), owner)
                 for t in sample.truth if not t.left.ignore]
        dets = _dets([b for b in boxes if b is not None])
        want = locator.locate(*rectifier.rectify(sample.left, sample.right), dets, refine=False)
        pair = rectifier.rectify_lazy(sample.left, sample.right, small_wh=(640, 360), fill=0)
        assert pair.half is not None and pair.half[0].shape == (360, 640, 3)
        got = locator.locate(pair.left, pair.right, dets, refine=False, half=pair.half)
        assert got.reason == want.reason
        both = got.ok & want.ok
        assert np.abs(got.disparity_px[both] - want.disparity_px[both]).max() < 0.5
        assert np.abs(got.confidence - want.confidence).max() < 0.1
        # Boxes whose template (the inner part) is at level 1 and up read the half-size pair only; the
        # full-resolution eyes are read for level-0 templates (under ~6000 px) alone.
        small = [b for b in dets if (inner := locator._inner(b[:4], locator.inner_frac, 1280, 720)) is not None
                 and locator._level(inner) == 0]
        assert pair.left.remapped_px + pair.right.remapped_px < (0.25 if small else 0.001) * pair.left.image[..., 0].size
        assert pair.right_half.remapped_px > 0
        n += int(both.sum())
    assert n >= 15


def test_the_coarse_result_in_python_floats_equals_the_array_formulas():
    """Located of a coarse pass comes from _located_flat (scalar maths); _located_arrays, which serves refined
    and sloped faces, must give the same on it: every field, to rounding, on sim scenes of the distorted rig
    (a rectification that is not the identity, and some boxes not located)."""
    import time

    rig = sim_rig("distorted")
    cal = sim_calibration(rig)
    rectifier, locator = Rectifier(cal), Locator(cal, min_confidence=0.7, coarse_min_confidence=0.4)
    reasons = set()
    for seed in (1001, 1004, 2011):
        sample = synthesize(rig, seed, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
        left, right = rectifier.rectify(sample.left, sample.right)
        boxes = [t.left.xyxy_px for t in sample.truth if not t.left.ignore]
        boxes += [(-5, 10, 80, 90), (600, 300, 603, 302)]  # cut off, too small
        from edge_runtime.locate import _Pair

        pair = _Pair(left, right)
        matches = [locator._coarse_box(pair, b) for b in _dets(boxes)[:, :4].tolist()]
        t0 = time.monotonic()
        flat, arrays = locator._located_flat(matches, t0), locator._located_arrays(matches, t0)
        assert flat.reason == arrays.reason and flat.method == arrays.method
        for name in ("xyz_cam_m", "xyz_world_m", "confidence", "disparity_px", "face_xyxy_px"):
            np.testing.assert_allclose(getattr(flat, name), getattr(arrays, name), rtol=1e-12, atol=1e-12,
                                       err_msg=name)
        np.testing.assert_array_equal(flat.ok, arrays.ok)
        np.testing.assert_array_equal(flat.refined, arrays.refined)
        assert flat.xyz_world_m.shape == (len(boxes), 3) and flat.ok.dtype == bool
        reasons |= set(flat.reason)
        # and locate(refine=False) takes the flat path
        assert locator.locate(left, right, _dets(boxes), refine=False).reason == flat.reason
    assert {"ok", "cut-off", "too-small"} <= reasons
    empty = locator._located_flat([], time.monotonic())
    assert empty.xyz_world_m.shape == (0, 3) and empty.face_xyxy_px.shape == (0, 4)
