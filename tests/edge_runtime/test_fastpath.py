"""edge_runtime._fastpath: built here, and held to the numpy/OpenCV reference each kernel replaces.

The letterbox's planes and the NMS are compared on both implementations in test_letterbox.py and
test_nms.py. Here: the coarse stereo search on sim scenes (the kernel's grey is not rounded to whole levels
as the reference's cv2 resize and cvtColor are, so the two agree to within a small fraction of a level pixel,
not bit for bit), the whole coarse pass's reasons, the boxes back to source px (bit for bit) and the box
relations (to rounding), the errors on bad arguments, and the switch.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

from calib.sim_rig import sim_calibration, sim_rig
from edge_runtime import fastpath
from edge_runtime.locate import Locator, _coarse_scores, _Pair
from edge_runtime.rectify import Rectifier
from sim.effects import Conditions
from sim.scene import SceneConfig
from sim.stereo import synthesize

RIG = sim_rig("zed2i")
CAL = sim_calibration(RIG)
K = fastpath.kernels


def test_the_compiled_kernels_are_built_here():
    """`make` builds them (setup.py); the loop and the bench measure this path, so it must not be missing."""
    assert K is not None, fastpath.description
    assert fastpath.use(None) is K and fastpath.use(True) is K and fastpath.use(False) is None


def test_coldpick_fastpath_0_selects_the_reference():
    code = "from edge_runtime import fastpath; print(fastpath.kernels is None, fastpath.description)"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, fastpath.ENV: "0"}, capture_output=True,
                         text=True, check=True).stdout
    assert out.startswith("True reference") and "COLDPICK_FASTPATH=0" in out


@pytest.fixture(scope="module")
def scenes():
    rectifier = Rectifier(CAL)
    out = []
    for seed in (1003, 1017, 2011, 2024, 3007, 3030):
        sample = synthesize(RIG, seed, SceneConfig(distance_m=(1.0, 2.5)), Conditions.preset("cold"))
        left, right = rectifier.rectify(sample.left, sample.right)
        boxes = np.array([t.left.xyxy_px for t in sample.truth if not t.left.ignore], np.float64)
        out.append((left, right, boxes))
    return out


def _searches(locator, pair, boxes):
    """The (box, level, dmin, dmax) arguments the coarse pass gives the search for each box's inner part."""
    calls = []

    class Spy:
        @staticmethod
        def coarse(left, right, *args):
            calls.append(args)
            return K.coarse(left, right, *args)

    locator._kernels = Spy
    for box in boxes.tolist():
        locator._coarse_box(pair, box)
    locator._kernels = K
    return calls


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_the_coarse_search_matches_the_reference_on_sim_scenes(scenes):
    locator = Locator(CAL)
    d_err, ncc_err, runner_err, n = [], [], [], 0
    for left, right, boxes in scenes:
        pair = _Pair(left, right)
        for args in _searches(locator, pair, boxes):
            s = args[4]
            d, c1, c2 = K.coarse(left, right, *args)
            d_ref, c1_ref, c2_ref = _coarse_scores(pair, *args)
            d_err.append(abs(d - d_ref) / s)  # in the level's pixels, the grid the search works on
            ncc_err.append(abs(c1 - c1_ref))
            runner_err.append(abs(c2 - c2_ref))
            n += 1
    d_err, ncc_err, runner_err = map(np.array, (d_err, ncc_err, runner_err))
    print(f"{n} searches: d |err| max {d_err.max():.4f} median {np.median(d_err):.4f} level px; ncc max "
          f"{ncc_err.max():.4f}, runner-up max {runner_err.max():.4f}")
    assert n >= 30
    # The same peak everywhere: a different one would be whole level pixels away.
    assert d_err.max() < 0.1, d_err.max()
    assert np.median(d_err) < 0.01, np.median(d_err)
    assert ncc_err.max() < 0.02 and runner_err.max() < 0.03, (ncc_err.max(), runner_err.max())


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_the_coarse_pass_gives_the_same_reasons_and_near_the_same_faces(scenes):
    fast, ref = Locator(CAL, fast=True), Locator(CAL, fast=False)
    same, total = 0, 0
    for left, right, boxes in scenes:
        dets = np.column_stack([boxes, np.ones(len(boxes)), np.zeros(len(boxes))])
        a = fast.locate(left, right, dets, refine=False)
        b = ref.locate(left, right, dets, refine=False)
        same += sum(x == y for x, y in zip(a.reason, b.reason))
        total += len(boxes)
        both = a.ok & b.ok
        assert np.abs(a.xyz_world_m[both] - b.xyz_world_m[both]).max() < 0.005  # m: 0.1 px at level 1, 2 m
        np.testing.assert_allclose(a.confidence, b.confidence, atol=0.02)
    assert same >= total - 1, (same, total)  # a confidence at a bar may tip one box


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_a_flat_template_scores_zero_everywhere_as_cv2_does():
    img = np.full((64, 256, 3), 90, np.uint8)
    right = np.random.default_rng(1).integers(0, 256, img.shape, dtype=np.uint8)
    d, c1, c2 = K.coarse(img, right, 100, 10, 140, 40, 1, 5, 60)
    d_ref, c1_ref, c2_ref = _coarse_scores(_Pair(img, right), 100, 10, 140, 40, 1, 5, 60)
    assert (c1, c2) == (c1_ref, c2_ref) == (0.0, 0.0)  # so the coarse pass calls it low-texture


@pytest.mark.skipif(K is None, reason=fastpath.description)
@pytest.mark.parametrize("call, match", [
    (lambda: K.coarse(np.zeros((40, 40), np.uint8), np.zeros((40, 40, 3), np.uint8), 20, 2, 30, 10, 1, 1, 10),
     "left must be an \\(H, W, 3\\) uint8"),
    (lambda: K.coarse(np.zeros((40, 40, 3), np.float32), np.zeros((40, 40, 3), np.uint8), 20, 2, 30, 10, 1, 1, 10),
     "left must be an \\(H, W, 3\\) uint8"),
    (lambda: K.coarse(np.zeros((40, 40, 3), np.uint8), np.zeros((40, 40, 3), np.uint8), 5, 2, 30, 10, 1, 1, 10),
     "does not fit the 40x40 pair"),
    (lambda: K.coarse(np.zeros((40, 40, 3), np.uint8)[:, ::2], np.zeros((40, 20, 3), np.uint8), 15, 2, 18, 10, 1,
                      1, 10), "packed BGR pixels"),
    # Coordinates so large that a sum or a product in the range check would wrap (found by a fuzz run under
    # ASan: each of these once wrote or read outside its buffer).
    (lambda: K.coarse(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64, 3), np.uint8), 0, 0, 1, 2**62, 2, 0, 0),
     "does not fit the 64x64 pair"),
    (lambda: K.coarse(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64, 3), np.uint8), 2**62, 0, 2**62 + 4, 4, 2,
                      0, 0), "does not fit the 64x64 pair"),
    (lambda: K.coarse(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64, 3), np.uint8), 2**62, 0, 2**62 + 1, 4, 4,
                      0, 0), "does not fit the 64x64 pair"),
    (lambda: K.planes(np.zeros((2, 2, 3), np.uint8), np.zeros((1, 3, 64, 64), np.float32), sys.maxsize, 0),
     "does not fit the 64x64 blob"),
    (lambda: K.planes(np.zeros((2, 2, 3), np.uint8), np.zeros((1, 3, 64, 64), np.float32), 0, sys.maxsize - 1),
     "does not fit the 64x64 blob"),
    (lambda: K.planes(np.zeros((400, 640, 3), np.uint8), np.zeros((1, 3, 384, 640), np.float32), 0, 0),
     "does not fit the 384x640 blob"),
    (lambda: K.planes(np.zeros((4, 4, 3), np.uint8), np.zeros((1, 3, 8, 8), np.float64), 0, 0),
     "blob must be a 4-d float32"),
    (lambda: K.nms(np.zeros((10, 5), np.float32), 0.25, 0.45, 100, 10, False, np.zeros((10, 6), np.float32)),
     "nc >= 1"),
    (lambda: K.nms(np.zeros((10, 6), np.float32), 0.25, 0.45, 100, 20, False, np.zeros((10, 6), np.float32)),
     "out must be"),
])
def test_bad_arguments_raise_an_error_that_names_them(call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call()


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_a_read_only_blob_is_refused():
    blob = np.zeros((1, 3, 8, 8), np.float32)
    blob.flags.writeable = False
    with pytest.raises(TypeError, match="writable float32"):
        K.planes(np.zeros((4, 4, 3), np.uint8), blob, 0, 0)


def _random_boxes(rng, m, w=1280, h=720):
    """(m, 6) float32 boxes as NMS gives them: corners inside and a little outside the image, conf, class."""
    x0, y0 = rng.uniform(-40, w, m), rng.uniform(-40, h, m)
    bw, bh = rng.uniform(0, 300, m), rng.uniform(0, 250, m)
    return np.column_stack([x0, y0, x0 + bw, y0 + bh, rng.uniform(0.25, 1, m), np.zeros(m)]).astype(np.float32)


@pytest.mark.skipif(K is None, reason=fastpath.description)
@pytest.mark.parametrize("clip", [True, False])
def test_boxes_back_to_source_px_equal_the_numpy_steps_bit_for_bit(clip):
    from edge_runtime.letterbox import Letterbox

    rng = np.random.default_rng(7)
    for lb in (Letterbox((720, 1280), (384, 640), (0.5, 0.5), (0, 12)),
               Letterbox((1242, 2208), (416, 416), (416 / 2208, 234 / 1242), (0, 91))):
        boxes = _random_boxes(rng, 50, 640, 384)
        boxes[3, 0], boxes[4, 2] = np.nan, np.inf  # carried through as numpy does
        fast, ref = lb.boxes_to_source(boxes, clip, fast=True), lb.boxes_to_source(boxes, clip, fast=False)
        assert fast.dtype == ref.dtype == np.float32 and fast.shape == ref.shape == (50, 6)
        np.testing.assert_array_equal(fast, ref)
        assert lb.boxes_to_source(boxes[:0], clip, fast=True).shape == (0, 6)


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_box_relations_equal_covered_by_better_and_column_blocked():
    from edge_runtime.plan import box_relations, column_blocked, covered_by_better

    rng = np.random.default_rng(11)
    for m in (0, 1, 2, 5, 12, 40, 120):
        for trial in range(5):
            dets = _random_boxes(rng, m)
            if m > 4 and trial % 2:
                dets[m // 2, :4] = dets[0, :4] + [30, 5, -30, -5]  # a box inside another one
                dets[1, 1] = dets[0, 3] + 1  # one right below another one
            covered, blocked = box_relations(dets, 0.9, fast=True)
            want_covered = covered_by_better(dets)
            np.testing.assert_allclose(covered, want_covered, rtol=1e-12, atol=1e-15)
            np.testing.assert_array_equal(blocked, column_blocked(dets, want_covered <= 0.9))
            ref_covered, ref_blocked = box_relations(dets, 0.9, fast=False)
            np.testing.assert_array_equal(ref_covered, want_covered)
            np.testing.assert_array_equal(ref_blocked, blocked)
    # float64 boxes (not the detector's) take the reference: the kernel reads float32
    dets = _random_boxes(rng, 8).astype(np.float64) + 1e-9
    np.testing.assert_array_equal(box_relations(dets, 0.9)[0], covered_by_better(dets))


@pytest.mark.skipif(K is None, reason=fastpath.description)
@pytest.mark.parametrize("call, match", [
    (lambda: K.to_source(np.zeros((3, 3), np.float32), 0, 0, 1.0, 1.0, 10, 10, True), "\\(M, >= 4\\)"),
    (lambda: K.to_source(np.zeros((3, 6), np.float64), 0, 0, 1.0, 1.0, 10, 10, True), "boxes must be a 2-d float32"),
    (lambda: K.relations(np.zeros((3, 4), np.float32), 0.9, 0.25, np.zeros(3), np.zeros(3, bool)), "\\(M, >= 5\\)"),
    (lambda: K.relations(np.zeros((3, 6), np.float32), 0.9, 0.25, np.zeros(2), np.zeros(3, bool)),
     "covered must be a \\(3,\\) float64"),
    (lambda: K.relations(np.zeros((3, 6), np.float32), 0.9, 0.25, np.zeros(3), np.zeros(3, np.uint8)),
     "blocked must be a \\(3,\\) bool"),
])
def test_bad_box_arguments_raise_an_error_that_names_them(call, match):
    with pytest.raises((ValueError, TypeError), match=match):
        call()


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_coarse_many_gives_what_each_search_gives_alone(scenes):
    locator = Locator(CAL)
    for left, right, boxes in scenes:
        pair = _Pair(left, right)
        searches = [(left, right, *args) for args in _searches(locator, pair, boxes)]
        assert len(searches) >= 2
        alone = [K.coarse(*search) for search in searches]
        assert K.coarse_many(searches) == alone
        assert K.coarse_many(searches[:1]) == alone[:1] and K.coarse_many([]) == []
        # and the coarse pass that batches them equals the box-by-box one
        batched = locator._coarse_boxes(pair, boxes[:, :4].tolist())
        one_by_one = [locator._coarse_box(pair, box) for box in boxes[:, :4].tolist()]
        assert [(m.plane, m.confidence, m.reason) for m in batched] == [(m.plane, m.confidence, m.reason)
                                                                       for m in one_by_one]


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_coarse_many_names_the_search_that_is_wrong():
    img = np.zeros((64, 64, 3), np.uint8)
    good = (img, img, 20, 2, 30, 10, 1, 1, 10)
    with pytest.raises(ValueError, match="search 1: coarse search box \\(5, 2, 30, 10\\).*does not fit the 64x64"):
        K.coarse_many([good, (img, img, 5, 2, 30, 10, 1, 1, 10)])
    with pytest.raises(TypeError, match="search 0 must be a"):
        K.coarse_many([[img, img, 20, 2, 30, 10, 1, 1, 10]])
    with pytest.raises(ValueError, match="left must be an \\(H, W, 3\\) uint8"):
        K.coarse_many([good, (img[..., 0], img, 20, 2, 30, 10, 1, 1, 10)])


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_coarse_plan_is_the_python_arithmetic_box_by_box():
    """coarse_plan against Locator._coarse_region + _coarse_call, box by box: random boxes of every size
    (levels 0-3), half-pixel corners (where round() goes to even), boxes on the border band, outside, NaN,
    inverted, too small, and near enough to the left edge that the disparity range closes."""
    from edge_runtime.locate import PLAN_REASONS

    img = np.zeros((720, 1280, 3), np.uint8)
    pair = _Pair(img, img)
    rng = np.random.default_rng(5)
    x0, y0 = rng.uniform(-60, 1300, 3000), rng.uniform(-60, 740, 3000)
    boxes = np.column_stack([x0, y0, x0 + rng.uniform(-5, 700, 3000), y0 + rng.uniform(-5, 500, 3000)])
    boxes[::7] = np.round(boxes[::7] * 2) / 2  # half-pixel corners
    boxes[1::11, 0] = 8 - 0.5 + rng.choice([-1e-9, 0, 1e-9], len(boxes[1::11]))  # the border band's edge
    boxes[2::13] = [np.nan, 10, 50, 60]
    boxes[3::17] = [np.inf, 10, 50, 60]
    boxes[4::19, 2] = boxes[4::19, 0] - 1  # inverted
    for locator in (Locator(CAL), Locator(CAL, z_range_m=(0.3, 12.0), inner_frac=0.5, border_px=0.0),
                    Locator(CAL, coarse_area_px=500)):
        plan = np.empty((len(boxes), 8), np.int64)
        K.coarse_plan(boxes, 1280, 720, float(locator.border_px), float(locator.inner_frac),
                      float(locator.coarse_area_px), float(locator.d_min_px), float(locator.d_max_px), plan)
        seen = set()
        for box, row in zip(boxes.tolist(), plan.tolist()):
            _face, why, inner = locator._coarse_region(pair, box)
            call = locator._coarse_call(pair, inner) if why == "ok" else None
            want = why if why != "ok" else ("out-of-range" if call is None else "ok")
            assert PLAN_REASONS[row[0]] == want, (box, row)
            if want == "ok":
                assert tuple(row[1:]) == call[0][2:], (box, row, call[0][2:])
            seen.add((want, row[5]))
        assert {r for r, _ in seen} == set(PLAN_REASONS)
        assert {s for r, s in seen if r == "ok"} >= {1, 2, 4}
    with pytest.raises(ValueError, match="boxes must be an \\(M, 4\\) float64"):
        K.coarse_plan(boxes.astype(np.float32), 1280, 720, 8.0, 0.7, 3000.0, 10.0, 100.0, plan)
    with pytest.raises(ValueError, match="out must be an \\(3000, 8\\) int64"):
        K.coarse_plan(boxes, 1280, 720, 8.0, 0.7, 3000.0, 10.0, 100.0, plan[:5])
    with pytest.raises(ValueError, match="bad image size 0x720"):
        K.coarse_plan(boxes, 0, 720, 8.0, 0.7, 3000.0, 10.0, 100.0, plan)


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_coarse_frame_is_the_coarse_pass_box_by_box_to_the_bit(scenes):
    """locate(refine=False) on full-resolution arrays takes coarse_frame (one call a frame); the per-box path
    (_coarse_boxes: coarse_plan, coarse_many, _match_from; then _located) gives the same Located, every field
    equal to the bit, NaN where NaN. The sim scenes' true boxes, jittered and random boxes, so that every
    reason comes up, and a locator whose confidence bar sits among the matches' confidences."""
    from edge_runtime.locate import FRAME_REASONS

    rng = np.random.default_rng(11)
    reasons = set()
    for locator in (Locator(CAL), Locator(CAL, coarse_min_confidence=0.6, border_px=0.0, inner_frac=0.5)):
        for left, right, boxes in scenes:
            jitter = boxes + rng.normal(0, 6, boxes.shape)
            x0, y0 = rng.uniform(-40, 1300, 40), rng.uniform(-40, 740, 40)
            rand = np.column_stack([x0, y0, x0 + rng.uniform(-5, 400, 40), y0 + rng.uniform(-5, 300, 40)])
            xyxy = np.concatenate([boxes, jitter, rand, [[np.nan, 10, 50, 60], [5, 5, 6, 6], [0, 100, 60, 200]]])
            dets = np.column_stack([xyxy, rng.uniform(0.3, 1, len(xyxy)), np.zeros(len(xyxy))])
            got = locator.locate(left, right, dets, refine=False)
            pair = _Pair(left, right)
            want = locator._located(locator._coarse_boxes(pair, dets[:, :4].tolist()), 0.0)
            assert got.reason == want.reason
            for name in ("xyz_cam_m", "xyz_world_m", "confidence", "ok", "disparity_px", "face_xyxy_px", "refined"):
                np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
            reasons |= set(got.reason)
    assert reasons == set(FRAME_REASONS), reasons


@pytest.mark.skipif(K is None, reason=fastpath.description)
def test_coarse_frame_refuses_bad_arguments_by_name():
    img, geom = np.zeros((64, 64, 3), np.uint8), np.zeros(37)
    boxes, out = np.zeros((2, 4)), np.zeros((2, 13))
    args = (8.0, 0.7, 3000.0, 10.0, 100.0, 0.3)
    with pytest.raises(ValueError, match="boxes must be an \\(M, 4\\) float64"):
        K.coarse_frame(np.zeros((2, 5)), img, img, *args, geom, out)
    with pytest.raises(ValueError, match="geometry must be 37"):
        K.coarse_frame(boxes, img, img, *args, np.zeros(36), out)
    with pytest.raises(ValueError, match="out must be an \\(2, 13\\) float64"):
        K.coarse_frame(boxes, img, img, *args, geom, np.zeros((3, 13)))
    with pytest.raises(ValueError, match="eyes 64x64 and 32x64"):
        K.coarse_frame(boxes, img, np.zeros((64, 32, 3), np.uint8), *args, geom, out)
    with pytest.raises(TypeError, match="out must be a C-contiguous writable float64"):
        K.coarse_frame(boxes, img, img, *args, geom, np.zeros((2, 13))[:, ::-1])
