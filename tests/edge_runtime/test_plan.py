"""Target choice: top row first, nearest the tool, low confidence and envelope and skip list respected."""

import numpy as np
import pytest

from edge_runtime.config import load_config
from edge_runtime.plan import choose_target

CONFIG = load_config()
PLANNER, WORKSPACE = CONFIG.planner, CONFIG.workspace
TOOL = np.array([0.2, 0.3, 0.6])


def choose(xyz, conf=None, ok=None, tool=TOOL, skipped=(), planner=PLANNER, workspace=WORKSPACE):
    xyz = np.asarray(xyz, dtype=float)
    conf = np.ones(len(xyz)) if conf is None else np.asarray(conf, dtype=float)
    ok = np.ones(len(xyz), bool) if ok is None else np.asarray(ok, dtype=bool)
    return choose_target(xyz, conf, ok, tool, planner, workspace, list(skipped))


def test_top_row_goes_first_even_when_a_lower_carton_is_nearer():
    xyz = [[0.3, 1.5, 0.5], [1.8, 1.5, 1.4], [1.0, 1.5, 1.45]]
    choice = choose(xyz)
    assert choice.target.index == 2  # top row is {1, 2}; 2 is nearer the tool at x=0.2
    assert choice.target.confidence == 1.0


def test_within_the_top_row_the_nearest_to_the_tool_wins():
    xyz = [[0.5, 1.5, 1.4], [1.5, 1.5, 1.42], [2.0, 1.5, 1.38]]
    assert choose(xyz, tool=np.array([2.1, 1.0, 1.4])).target.index == 2
    assert choose(xyz, tool=np.array([0.4, 1.0, 1.4])).target.index == 0


def test_row_tolerance_decides_who_is_in_the_top_row():
    xyz = [[0.4, 1.5, 1.20], [1.8, 1.5, 1.40]]
    assert choose(xyz, tool=np.array([0.3, 1.0, 1.2])).target.index == 1
    wide = PLANNER.__class__(**{**PLANNER.__dict__, "row_tolerance_m": 0.3})
    assert choose(xyz, tool=np.array([0.3, 1.0, 1.2]), planner=wide).target.index == 0


def test_low_confidence_and_failed_locates_are_never_picked():
    xyz = [[1.0, 1.5, 1.8], [1.2, 1.5, 1.7], [1.4, 1.5, 0.4]]
    choice = choose(xyz, conf=[0.2, 0.9, 0.9], ok=[True, False, True])
    assert choice.target.index == 2
    assert choice.low_confidence == 1 and choice.candidates == 3


def test_nothing_sure_means_no_target():
    assert choose([[1.0, 1.5, 1.0]], conf=[0.1]).target is None
    assert choose(np.zeros((0, 3))).target is None
    assert choose([[np.nan, 1.5, 1.0]]).target is None


def test_cartons_whose_sequence_would_leave_the_envelope_are_passed_over():
    # x beyond 2.4; face so far that the pressed contact point is beyond y 3.2; a face too near for the standoff
    xyz = [[2.5, 1.5, 1.0], [1.0, 3.195, 1.0], [1.0, 0.10, 1.0], [1.2, 1.6, 0.8]]
    choice = choose(xyz)
    assert choice.target.index == 3
    assert choice.outside_envelope == 3


def test_skipped_cartons_stay_skipped():
    xyz = [[1.0, 1.5, 1.4], [1.6, 1.5, 1.4]]
    choice = choose(xyz, skipped=[np.array([1.02, 1.51, 1.39])])
    assert choice.target.index == 1 and choice.skipped_before == 1


def test_sequence_points_follow_the_shared_convention():
    choice = choose([[1.0, 1.5, 1.0], [1.5, 1.1, 0.4]])
    t = choice.target
    np.testing.assert_allclose(t.standoff_world_m, [1.0, 1.5 - PLANNER.standoff_m, 1.0])
    np.testing.assert_allclose(t.contact_world_m, [1.0, 1.5 + PLANNER.press_m, 1.0])
    # the travel plane clears the nearest face seen (y = 1.1), not only the target's
    assert t.travel_y_m == pytest.approx(1.1 - PLANNER.standoff_m)
