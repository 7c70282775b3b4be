"""Generated stacks: what the issue asks a scene to hold, checked over many seeds (geometry only, no render)."""

from collections import Counter

import numpy as np
import pytest

from sim.errors import SimError
from sim.rig import StereoRig
from sim.scene import MIN_GAP_M, SUPPORTED_FRACTION, SceneConfig, generate_scene

N_SEEDS = 40


@pytest.fixture(scope="module")
def rig():
    return StereoRig.zed2i()


@pytest.fixture(scope="module")
def scenes(rig):
    return [generate_scene(rig, seed) for seed in range(N_SEEDS)]


def test_cartons_have_realistic_varied_sizes(scenes):
    sizes = np.array([c.size_m for s in scenes for c in s.cartons])
    assert len(sizes) > 300
    assert sizes.min() >= 0.19 and sizes.max() <= 0.6  # about 20-60 cm a side
    assert np.all(sizes.std(0) > 0.05)  # widths, depths and heights all vary
    mixed = [np.ptp([c.size_m[0] for c in s.cartons]) > 0.05 for s in scenes]
    assert 5 <= sum(mixed) < N_SEEDS  # mixed stacks and single-product stacks both occur


def test_stacks_stand_0_8_to_3_m_from_the_camera(rig, scenes):
    cam_y = rig.T_world_cam[1, 3]
    fronts = [min(c.face_centre_world_m[1] for c in s.cartons if c.row == 0) - cam_y for s in scenes]
    assert min(fronts) >= 0.8 and max(fronts) <= 3.05
    assert min(fronts) < 1.2 and max(fronts) > 2.6  # the whole range is used


def test_rows_and_columns_with_small_gaps_offsets_and_rotations(scenes):
    gaps, yaws, offsets = [], [], []
    for s in scenes:
        rows: dict = {}
        for c in s.cartons:
            rows.setdefault((c.layer, c.row, round(float(c.T_world_carton[1, 3]), 1)), []).append(c)
            R = c.T_world_carton[:3, :3]
            yaws.append(np.degrees(np.arctan2(R[1, 0], R[0, 0])))
            offsets.append(c.face_centre_world_m[1])
        for row in rows.values():
            row.sort(key=lambda c: c.T_world_carton[0, 3])
            for a, b in zip(row, row[1:]):
                if b.column != a.column + 1:
                    continue  # a missing carton, or the next pallet
                gaps.append(b.corners_world_m()[:, 0].min() - a.corners_world_m()[:, 0].max())
    gaps = np.array(gaps)
    assert gaps.min() >= MIN_GAP_M - 1e-9  # neighbours never pass through each other
    assert np.median(gaps) < 0.03 and np.percentile(gaps, 95) < 0.06  # small gaps
    assert 0.3 < np.std(yaws) < 3.0  # slight rotations
    assert sum(len({c.layer for c in s.cartons}) >= 3 for s in scenes) > N_SEEDS / 2  # rows (layers) ...
    assert sum(len({c.column for c in s.cartons}) >= 2 for s in scenes) > 0.8 * N_SEEDS  # ... and columns


def test_missing_tilted_and_dented_cartons_occur(scenes):
    tilted = [c for s in scenes for c in s.cartons if c.tilted]
    dented = [c for s in scenes for c in s.cartons if c.dented]
    n = sum(len(s.cartons) for s in scenes)
    assert 0 < len(tilted) < 0.1 * n and 0 < len(dented) < 0.15 * n  # a few
    for c in tilted:
        R = c.T_world_carton[:3, :3]
        assert np.degrees(np.arccos(np.clip(R[2, 2], -1, 1))) > 0.5  # really off vertical
    # nothing stands on a tilted carton: it is the top of its column
    for s in scenes:
        for c in (c for c in s.cartons if c.tilted):
            above = [o for o in s.cartons if o.layer > c.layer and o.row == c.row
                     and abs(o.T_world_carton[0, 3] - c.T_world_carton[0, 3]) < c.size_m[0] / 2]
            assert not above
    # missing: front-row holes (a column with a back-row carton but no front one) or a part-picked top layer
    holes = 0
    for s in scenes:
        front = {(c.layer, c.column) for c in s.cartons if c.row == 0}
        back = {(c.layer, c.column) for c in s.cartons if c.row > 0}
        holes += len(back - front)
    assert holes > N_SEEDS / 4


def test_pallets_racks_and_hard_negatives(scenes):
    kinds = Counter(s.kind for s in scenes)
    assert kinds["pallet"] > 5 and kinds["rack"] > 5
    props = Counter(p.kind for s in scenes for p in s.props)
    for kind in ("pallet", "rack", "floor", "wall", "crate", "sack", "wrap", "label", "film"):
        assert props[kind] > 0, kind
    for s in scenes:
        negatives = [p for p in s.props if p.hard_negative]
        assert len(negatives) >= 2
        assert all(p.owner < -1 for p in s.props) and all(c.carton_id >= 0 for c in s.cartons)
        if s.kind == "rack":
            assert any(p.kind == "rack" for p in s.props)  # uprights and a beam
    # the film is see-through; nothing else is
    assert all(surface.translucent == (p.kind == "film") for s in scenes for p in s.props for surface in p.surfaces)


def _footprint(c):
    x, y, w, d = c.T_world_carton[0, 3], c.T_world_carton[1, 3], c.size_m[0] / 2, c.size_m[1] / 2
    return (x - w, x + w), (y - d, y + d)


def _overlap(a, b):
    return max(0.0, min(a[1], b[1]) - max(a[0], b[0]))


def test_cartons_rest_on_something(rig, scenes):
    for s in scenes:
        assert all(c.corners_world_m()[:, 2].min() >= 0.14 for c in s.cartons)  # on a pallet, never in the floor
    # with the hidden back rows built too: every carton above the first layer is carried by the layer below,
    # none hangs over a pulled-out one
    config = SceneConfig(keep_hidden=True)
    for seed in range(15):
        s = generate_scene(rig, seed, config)
        for c in s.cartons:
            if c.layer == 0:
                continue
            xs, ys = _footprint(c)
            below = [_footprint(o) for o in s.cartons if o.layer == c.layer - 1]
            carried = sum(_overlap(xs, bx) * _overlap(ys, by) for bx, by in below)
            assert carried >= SUPPORTED_FRACTION * (xs[1] - xs[0]) * (ys[1] - ys[0]) - 1e-9, (seed, c.carton_id)


def test_generation_is_deterministic_and_seeded(rig):
    a, b, c = generate_scene(rig, 11), generate_scene(rig, 11), generate_scene(rig, 12)
    assert [x.T_world_carton.tobytes() for x in a.cartons] == [x.T_world_carton.tobytes() for x in b.cartons]
    assert [x.T_world_carton.tobytes() for x in a.cartons] != [x.T_world_carton.tobytes() for x in c.cartons]


def test_config_is_checked():
    with pytest.raises(SimError, match="distance_m"):
        SceneConfig(distance_m=(3.0, 1.0))
    with pytest.raises(SimError, match="carton_side_m"):
        SceneConfig(carton_side_m=(0.01, 0.5))
    near = SceneConfig(distance_m=(1.0, 1.0))
    rig = StereoRig.zed2i()
    s = generate_scene(rig, 3, near)
    assert min(c.face_centre_world_m[1] for c in s.cartons) == pytest.approx(1.0, abs=0.06)
