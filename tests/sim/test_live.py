"""The live `sim` camera: a stereo stream of one stack, where a picked carton is gone from later frames."""

import threading

import numpy as np
import pytest

from sim.errors import SimError
from sim.live import EDGE_MARGIN_M, LiveStack


@pytest.fixture()
def stack():
    return LiveStack(seed=4, width=640, height=360)


def test_stream_is_a_noisy_stereo_pair_of_a_cached_render(stack):
    left, right, truth = stack.frame()
    assert left.shape == right.shape == (360, 640, 3) and left.dtype == np.uint8
    left2, _, truth2 = stack.frame()
    assert not np.array_equal(left, left2)  # new sensor noise every frame
    assert np.abs(left.astype(int) - left2.astype(int)).mean() < 6  # ... of the same scene
    assert (truth.seq, truth2.seq) == (0, 1) and stack.renders == 1
    assert truth.labelled and all(not c.left.ignore for c in truth.labelled)
    assert not np.array_equal(left, right)  # two eyes, 120 mm apart


def test_a_picked_carton_disappears_and_reveals_what_was_behind(stack):
    truth = stack.truth()
    by_id = {c.carton_id: c for c in truth.cartons}
    # a front carton with a carton behind it in the next row
    front = next(c for c in truth.labelled if c.row == 0 and any(
        o.row == 1 and o.layer == c.layer and o.column == c.column for o in truth.cartons))
    behind = next(o for o in truth.cartons if o.row == 1 and o.layer == front.layer and o.column == front.column)
    hidden_before = by_id[behind.carton_id].left.visible_px
    before, _, _ = stack.frame()
    assert stack.pick_at(front.face_centre_world_m) == front.carton_id
    after, _, truth_after = stack.frame()
    ids_after = {c.carton_id for c in truth_after.cartons}
    assert front.carton_id not in ids_after and truth_after.removed == (front.carton_id,)
    revealed = next(c for c in truth_after.cartons if c.carton_id == behind.carton_id)
    assert revealed.left.visible_px > hidden_before + 100
    x1, y1, x2, y2 = (front.left.xyxy_px + [0.5, 0.5, -0.5, -0.5]).astype(int)
    assert np.abs(after[y1:y2, x1:x2].astype(int) - before[y1:y2, x1:x2].astype(int)).mean() > 5  # it looks different
    assert stack.renders == 2
    assert stack.pick_at(front.face_centre_world_m) != front.carton_id  # gone: a second pick does not find it


def test_where_a_suction_cup_seals(stack):
    c = stack.truth().labelled[0]
    centre, normal = c.face_centre_world_m, c.face_normal_world
    assert stack.surface_at(centre) == c.carton_id
    assert stack.surface_at(centre + 0.01 * normal) == c.carton_id  # a centimetre short: the bellows reach
    assert stack.surface_at(centre - 0.02 * normal) == c.carton_id  # pressed in: they compress
    assert stack.surface_at(centre + 0.05 * normal) is None  # in the air
    across = stack.scene.carton(c.carton_id).T_world_carton[:3, 0]  # along the face, horizontally
    assert stack.surface_at(centre + across * (c.size_m[0] / 2 - 2 * EDGE_MARGIN_M)) == c.carton_id
    assert stack.surface_at(centre + across * (c.size_m[0] / 2 - EDGE_MARGIN_M / 2)) != c.carton_id  # cup overhangs
    with pytest.raises(SimError, match="finite"):
        stack.surface_at([np.nan, 0, 0])


def test_remove_is_checked(stack):
    first = stack.remaining[0]
    assert stack.remove(first) is True and stack.remove(first) is False
    assert first not in stack.remaining
    with pytest.raises(SimError, match="no carton with id 9999"):
        stack.remove(9999)


def test_picking_from_another_thread_while_streaming(stack):
    ids = [c.carton_id for c in stack.truth().labelled[:3]]
    errors = []

    def picker():
        try:
            for cid in ids:
                stack.remove(cid)
        except Exception as exc:  # surfaced below
            errors.append(exc)

    thread = threading.Thread(target=picker)
    thread.start()
    for _ in range(5):
        stack.frame()
    thread.join()
    assert not errors
    _, _, truth = stack.frame()
    assert not {c.carton_id for c in truth.cartons} & set(ids)


def test_same_seed_same_stack():
    a, b = LiveStack(seed=9, width=320, height=180), LiveStack(seed=9, width=320, height=180)
    fa, fb = a.frame(), b.frame()
    assert np.array_equal(fa[0], fb[0]) and np.array_equal(fa[1], fb[1])


def test_a_pick_reuses_every_lit_texture(stack):
    stack.frame()
    before = {id(s): s.texture() for s in stack.scene.all_surfaces()}
    stack.remove(stack.truth().labelled[0].carton_id)
    stack.frame()
    after = {id(s): s._texture for s in stack.scene.all_surfaces()}
    assert all(after[k] is before[k] for k in before)  # the copy without the carton kept the rasters
