"""Perception on a rig with a real calibration: the loop rectifies only what it reads (rectify_lazy), and finds
and locates what rectifying the whole pair would (the shipped model, the distorted sim rig, real remaps)."""

import time

import numpy as np
import pytest

from calib.sim_rig import sim_calibration, sim_rig
from edge_runtime.capture import StereoFrame
from edge_runtime.config import load_config
from edge_runtime.model_files import shipped_model_path
from edge_runtime.rectify import LazyEye, eye_image
from edge_runtime.run_cli import build_perception
from sim.live import LiveStack

RIG = sim_rig("distorted")


@pytest.fixture(scope="module")
def perception(tmp_path_factory):
    path = sim_calibration(RIG).save(tmp_path_factory.mktemp("cal") / "distorted.json")
    return build_perception(load_config(None, {"model.path": str(shipped_model_path()), "model.threads": 2,
                                               "stereo.calibration": str(path)}))


@pytest.mark.parametrize("seed", [1000, 1002])
def test_lazy_rectification_finds_and_locates_what_the_full_remap_does(perception, seed):
    left, right, _truth = LiveStack(seed=seed, rig=RIG).frame()
    seen = perception(StereoFrame(left, right, time.monotonic(), 0, None))
    assert isinstance(seen.left_rect, LazyEye) and seen.stage_ms["rectify"] > 0
    m = perception.model_cfg
    full_l, full_r = perception.rectifier.rectify(left, right)
    want, _ = perception.detector.detect(full_l, m.conf_threshold, m.iou_threshold, m.max_det)
    assert len(want) >= 4 and abs(len(seen.dets) - len(want)) <= 1
    # Each box of the full remap has its twin: the two inputs differ by the order of two filters only.
    err = [np.abs(seen.dets[:, :4] - w[:4]).max(axis=1).min() for w in want]
    assert np.median(err) < 1.5 and sorted(err)[len(err) - 2] < 4.0, err
    located = perception.locator.locate(full_l, full_r, want, refine=False)
    assert abs(int(seen.ok.sum()) - int(located.ok.sum())) <= 1
    # The console's view is the whole left eye, the same as the full remap's.
    assert np.array_equal(eye_image(seen.left_rect), full_l)


def test_the_console_draws_the_left_eye_without_touching_the_loops_buffer(perception):
    from console.bridge import Snapshot
    from console.video import annotate

    left, right, _truth = LiveStack(seed=1001, rig=RIG).frame()
    seen = perception(StereoFrame(left, right, time.monotonic(), 0, None))
    lazy = seen.left_rect
    before = (lazy.remapped_px, lazy.image.copy())
    full_l, _r = perception.rectifier.rectify(left, right)
    got = annotate(Snapshot(seq=1, t_capture=0.0, frame_bgr=lazy, dets=seen.dets, xyz_world_m=seen.xyz_world_m), 960)
    want = annotate(Snapshot(seq=1, t_capture=0.0, frame_bgr=full_l, dets=seen.dets, xyz_world_m=seen.xyz_world_m), 960)
    # The lazy eye is remapped straight at the size shown (LazyEye.view): one interpolation instead of two,
    # so the picture differs by about a grey level; the boxes and labels are drawn in the same places.
    assert got.shape == (540, 960, 3)
    diff = np.abs(got.astype(np.int16) - want.astype(np.int16))
    far = (diff.max(axis=2) > 40).mean()  # a box drawn a few px off makes its outline differ: ~2 % of the picture
    assert diff.mean() < 1.1 and far < 0.002, (diff.mean(), far)
    assert lazy.remapped_px == before[0] and np.array_equal(lazy.image, before[1])


def test_a_sim_source_naming_the_distorted_rig_takes_its_calibration_when_none_is_configured():
    cfg = load_config(None, {"model.path": str(shipped_model_path()), "source.url": "sim?rig=distorted&seed=3"})
    assert not build_perception(cfg).rectifier.identity
    cfg = load_config(None, {"model.path": str(shipped_model_path()), "source.url": "sim?seed=3"})
    assert build_perception(cfg).rectifier.identity
