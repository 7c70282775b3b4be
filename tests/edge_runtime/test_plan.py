"""Target choice (top row, nearest tool, confidence, envelope, skip list) and the grasp sequence on the emulator."""

import threading
import time

import numpy as np
import pytest

from edge_runtime.config import load_config
from edge_runtime.loop import Seen, plan_frame
from edge_runtime.plan import (
    EnvelopeError, McuNotReady, NoTarget, Picker, StopRequested, choose_target, column_blocked, covered_by_better,
)
from firmware_protocol.emulator import EmulatorOptions
from firmware_protocol.errors import MotionFailed
from firmware_protocol.link import open_link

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


def test_with_refine_only_the_chosen_carton_is_refined_and_a_rejected_one_makes_way():
    # Coarse positions: 1 and 2 form the top row; 2 is nearer the tool (x=0.2). The refine rejects 2
    # (occluded), so 1 is refined and picked, at its refined position; carton 0 is never refined.
    coarse = np.array([[0.3, 1.5, 0.5], [1.8, 1.5, 1.4], [1.0, 1.5, 1.45]])
    refined = {1: (np.array([1.79, 1.52, 1.41]), 0.9, True), 2: (np.full(3, np.nan), 0.0, False)}
    asked = []

    def refine(i):
        asked.append(i)
        return refined[i]

    choice = choose_target(coarse, np.ones(3), np.ones(3, bool), TOOL, PLANNER, WORKSPACE, [], refine=refine)
    assert asked == [2, 1]
    assert choice.target.index == 1 and choice.refined == 2 and choice.refine_rejected == 1
    np.testing.assert_allclose(choice.target.face_world_m, [1.79, 1.52, 1.41])
    assert choice.target.confidence == 0.9
    np.testing.assert_allclose(coarse[2], [1.0, 1.5, 1.45])  # the caller's arrays are left alone


def test_a_refined_carton_that_leaves_the_top_row_is_not_picked_over_the_new_top():
    coarse = np.array([[1.0, 1.5, 1.40], [1.6, 1.5, 1.38]])
    # Refined, carton 0 turns out lower (its box took in its top face): carton 1 is the top row then.
    refined = {0: (np.array([1.0, 1.5, 1.20]), 0.95, True), 1: (np.array([1.6, 1.5, 1.37]), 0.95, True)}
    choice = choose_target(coarse, np.ones(2), np.ones(2, bool), np.array([1.0, 1.0, 1.4]), PLANNER, WORKSPACE, [],
                           refine=lambda i: refined[i])
    assert choice.target.index == 1 and choice.refined == 2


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


# Boxes (left image px) of a two-column stack, two rows: 0 above 2 (column A), 1 above 3 (column B).
STACK_BOXES = np.array([[100, 100, 300, 250, 0.9, 0], [310, 100, 510, 250, 0.9, 0],
                        [100, 260, 300, 410, 0.9, 0], [310, 260, 510, 410, 0.9, 0]], dtype=float)
STACK_XYZ = np.array([[0.8, 1.5, 1.4], [1.1, 1.5, 1.4], [0.8, 1.5, 1.1], [1.1, 1.5, 1.1]])


def test_column_blocked_marks_boxes_with_another_box_above_them_in_their_column():
    np.testing.assert_array_equal(column_blocked(STACK_BOXES), [False, False, True, True])
    # a box above but in the next column (overlap under a quarter of the narrower) does not block
    side = np.array([[100, 260, 300, 410], [280, 100, 480, 250]], dtype=float)
    np.testing.assert_array_equal(column_blocked(side), [False, False])
    # boxes not on the stack (straddling two cartons) block nothing
    np.testing.assert_array_equal(column_blocked(STACK_BOXES, [False, True, True, True]), [False, False, False, True])
    assert column_blocked(np.zeros((0, 6))).shape == (0,)


def test_a_carton_below_an_unlocated_or_unsure_one_is_never_picked():
    # 0 (top of column A) is not located, 1 (top of column B) has a weak match: without the column rule the
    # planner would take 2 or 3 from the row below, pulling them from under cartons still on the stack.
    ok = np.array([False, True, True, True])
    conf = np.array([0.0, 0.3, 0.9, 0.9])
    free = choose_target(STACK_XYZ, conf, ok, TOOL, PLANNER, WORKSPACE)
    assert free.target is not None and free.target.index in (2, 3)
    choice = choose_target(STACK_XYZ, conf, ok, TOOL, PLANNER, WORKSPACE, blocked=column_blocked(STACK_BOXES))
    assert choice.target is None and choice.blocked == 2
    # once column B's top carton is sure it goes first, and column A stays blocked under the unlocated one
    conf[1] = 0.9
    choice = choose_target(STACK_XYZ, conf, ok, TOOL, PLANNER, WORKSPACE, blocked=column_blocked(STACK_BOXES))
    assert choice.target.index == 1


def test_a_coarse_face_needs_the_coarse_bar_and_the_refined_one_the_full_bar():
    xyz = np.array([[1.0, 1.5, 1.4]])
    conf = np.array([0.6])  # above min_coarse_confidence, below min_confidence
    assert PLANNER.min_coarse_confidence < 0.6 < PLANNER.min_confidence
    assert choose_target(xyz, conf, [True], TOOL, PLANNER, WORKSPACE, refined=[False]).target.index == 0
    assert choose_target(xyz, conf, [True], TOOL, PLANNER, WORKSPACE, refined=[True]).target is None
    assert choose_target(xyz, conf, [True], TOOL, PLANNER, WORKSPACE).target is None  # default: all refined
    # with a refine callback the coarse face is a candidate; its refined confidence decides
    for refined_conf, picked in ((0.65, False), (0.8, True)):
        choice = choose_target(xyz, conf, [True], TOOL, PLANNER, WORKSPACE,
                               refine=lambda i: (xyz[i] + 0.01, refined_conf, True))
        assert (choice.target is not None) == picked and choice.refined == 1


def test_plan_frame_blocks_under_unlocated_boxes_and_leaves_out_straddlers():
    seen = Seen(STACK_BOXES.copy(), STACK_XYZ.copy(), np.full(4, 0.9), np.array([False, True, True, True]), {})
    choice = plan_frame(seen, TOOL, CONFIG)
    assert choice.target.index == 1 and choice.blocked == 2
    # a box straddling the two top cartons is no carton: it blocks nothing and is not picked
    straddler = np.array([[200, 100, 410, 250, 0.5, 0]])
    seen = Seen(np.vstack([STACK_BOXES, straddler]), np.vstack([STACK_XYZ, [[0.95, 1.5, 1.4]]]), np.full(5, 0.9),
                np.array([True, True, True, True, True]), {})
    choice = plan_frame(seen, TOOL, CONFIG)
    assert choice.covered == 1 and choice.target.index in (0, 1)


def test_choose_target_takes_lists_and_arrays_alike():
    """plan_frame hands choose_target Python lists (ok, blocked) where tests and callers pass arrays: on random
    frames, with and without refined and blocked, both give the same choice and counters."""
    rng = np.random.default_rng(4)
    for _ in range(300):
        m = int(rng.integers(1, 9))
        xyz = np.column_stack([rng.uniform(0.2, 2.6, m), rng.uniform(1.0, 2.2, m), rng.uniform(0.3, 1.6, m)])
        xyz[rng.random(m) < 0.1] = np.nan
        conf, ok = rng.uniform(0.2, 1.0, m), rng.random(m) < 0.8
        blocked, refined = rng.random(m) < 0.3, rng.random(m) < 0.5
        for kw in ({}, {"blocked": blocked}, {"refined": refined}, {"blocked": blocked, "refined": refined}):
            a = choose_target(xyz, conf, ok, TOOL, PLANNER, WORKSPACE, [], **kw)
            b = choose_target(xyz, conf.tolist(), ok.tolist(), TOOL, PLANNER, WORKSPACE, [],
                              **{k: v.tolist() for k, v in kw.items()})
            assert (a.target is None) == (b.target is None)
            if a.target is not None:
                assert a.target.index == b.target.index and a.target.travel_y_m == b.target.travel_y_m
                np.testing.assert_array_equal(a.target.contact_world_m, b.target.contact_world_m)
            for name in ("candidates", "low_confidence", "blocked", "outside_envelope", "skipped_before"):
                assert getattr(a, name) == getattr(b, name), name


def test_sequence_points_follow_the_shared_convention():
    choice = choose([[1.0, 1.5, 1.0], [1.5, 1.1, 0.4]])
    t = choice.target
    np.testing.assert_allclose(t.standoff_world_m, [1.0, 1.5 - PLANNER.standoff_m, 1.0])
    np.testing.assert_allclose(t.contact_world_m, [1.0, 1.5 + PLANNER.press_m, 1.0])
    # the travel plane clears the nearest face seen (y = 1.1), not only the target's
    assert t.travel_y_m == pytest.approx(1.1 - PLANNER.standoff_m)


# ---- the grasp sequence over a real link to the firmware emulator on a pty ----------------------------

FACE = np.array([1.0, 1.5, 1.2])


def face_probe(face=FACE, name="carton-1"):
    """A carton face as the emulator's surface probe: the cup seals within 3 cm of its plane, on the face."""
    def probe(xyz_world_m):
        x, y, z = xyz_world_m
        on_face = abs(x - face[0]) < 0.15 and abs(z - face[2]) < 0.15
        return name if on_face and face[1] - 0.005 <= y <= face[1] + 0.03 else None
    return probe


@pytest.fixture
def emu_link():
    links = []

    def make(probe=None, time_scale=25.0):
        grips, releases = [], []
        options = EmulatorOptions(time_scale=time_scale, surface_probe=probe,
                                  on_grip=lambda c, xyz: grips.append((c, xyz)),
                                  on_release=lambda c, xyz: releases.append((c, xyz)))
        link = open_link("emu", emulator_options=options)
        links.append(link)
        return link, grips, releases
    yield make
    for link in links:
        link.close()


def moves_sent(link):
    return [np.array([e.values["x_um"], e.values["y_um"], e.values["z_um"]]) / 1e6
            for e in link.emulator.log_entries("exec") if e.name == "MOVE_TO"]


def target_for(face, picker):
    return choose(np.array([face]), tool=picker.tool_world_m()).target


def test_full_pick_sequence_grips_carries_and_releases(emu_link):
    link, grips, releases = emu_link(face_probe())
    picker = Picker(link, PLANNER, WORKSPACE)
    picker.home()
    outcome = picker.pick(target_for(FACE, picker))
    assert outcome.ok and outcome.reason == "ok" and outcome.grasps == 1
    assert [c for c, _ in grips] == ["carton-1"] and [c for c, _ in releases] == ["carton-1"]
    assert not picker.holding
    moves = moves_sent(link)
    # standoff in front of the face, then the contact point, then back out, then the place position
    assert any(np.allclose(m, FACE - [0, PLANNER.standoff_m, 0], atol=1e-6) for m in moves)
    assert any(np.allclose(m, FACE + [0, PLANNER.press_m, 0], atol=1e-6) for m in moves)
    np.testing.assert_allclose(moves[-1], PLANNER.place_world_m, atol=1e-6)
    assert all(WORKSPACE.contains(m) for m in moves)
    # it gripped at the face and released at the place position
    np.testing.assert_allclose(grips[0][1], FACE + [0, PLANNER.press_m, 0], atol=2e-3)
    np.testing.assert_allclose(releases[0][1], PLANNER.place_world_m, atol=2e-3)
    assert set(outcome.steps_s) >= {"move_above", "approach", "vacuum", "retract", "move_place", "release"}


def test_the_refine_runs_while_the_first_move_does_and_the_refined_face_is_picked(emu_link):
    refined_face = FACE + np.array([0.02, 0.01, -0.015])  # the coarse face was 2.7 cm off
    link, grips, _ = emu_link(face_probe(refined_face), time_scale=5.0)
    picker = Picker(link, PLANNER, WORKSPACE)
    picker.home()
    coarse = target_for(FACE, picker)
    seen_during = []

    def retarget():
        status = link.get_status()
        seen_during.append((status.moving, len(moves_sent(link))))
        return choose(np.array([refined_face]), tool=picker.tool_world_m()).target

    outcome = picker.pick(coarse, retarget=retarget)
    assert outcome.ok and [c for c, _ in grips] == ["carton-1"]
    assert seen_during == [(True, 1)]  # called once, while the first move (sent, acknowledged) was running
    moves = moves_sent(link)
    np.testing.assert_allclose(moves[0], [FACE[0], coarse.travel_y_m, FACE[2]], atol=1e-6)  # out on the coarse face
    np.testing.assert_allclose(moves[1], [refined_face[0], outcome.target.travel_y_m, refined_face[2]], atol=1e-6)
    assert any(np.allclose(m, refined_face + [0, PLANNER.press_m, 0], atol=1e-6) for m in moves)
    assert not any(np.allclose(m, FACE + [0, PLANNER.press_m, 0], atol=1e-3) for m in moves)
    np.testing.assert_allclose(outcome.target.face_world_m, refined_face)
    assert outcome.steps_s["refine"] > 0


def test_a_refine_that_rejects_every_carton_ends_the_pick_at_the_travel_plane(emu_link):
    link, grips, _ = emu_link(face_probe(), time_scale=25.0)
    picker = Picker(link, PLANNER, WORKSPACE)
    picker.home()
    coarse = target_for(FACE, picker)
    with pytest.raises(NoTarget, match="rejected every carton"):
        picker.pick(coarse, retarget=lambda: None)
    status = link.get_status()
    assert not status.moving and not status.suction_on and not grips
    assert len(moves_sent(link)) == 1  # the first move only, and it finished
    np.testing.assert_allclose(np.array(status.position_um) / 1e6, [FACE[0], coarse.travel_y_m, FACE[2]], atol=1e-5)
    assert not any(e.name == "SUCTION" for e in link.emulator.log_entries("exec"))


def test_no_seal_is_retried_then_given_up(emu_link):
    link, grips, _ = emu_link(probe=None)  # the cup seals on nothing
    picker = Picker(link, PLANNER, WORKSPACE)
    picker.home()
    outcome = picker.pick(target_for(FACE, picker))
    assert not outcome.ok and outcome.reason == "no vacuum seal"
    assert outcome.grasps == PLANNER.attempts
    assert not grips and not picker.holding
    suction = [e.values["on"] for e in link.emulator.log_entries("exec") if e.name == "SUCTION"]
    assert suction == [1, 0] * PLANNER.attempts  # vented after each failed grasp
    depths = [m[1] for m in moves_sent(link) if m[1] > FACE[1] - 0.05]  # the approaches (standoffs are 0.15 out)
    np.testing.assert_allclose(depths, [FACE[1] + PLANNER.press_m + k * PLANNER.retry_press_step_m
                                        for k in (0, 1, -1)[:PLANNER.attempts]], atol=1e-6)
    assert not link.get_status().suction_on


def test_a_move_outside_the_envelope_is_never_sent(emu_link):
    link, _, _ = emu_link()
    picker = Picker(link, PLANNER, WORKSPACE)
    picker.home()
    before = len(moves_sent(link))
    for bad in ([2.5, 1.0, 1.0], [1.0, -0.01, 1.0], [1.0, 1.0, 2.3]):
        with pytest.raises(EnvelopeError, match="outside the envelope"):
            picker.move(bad, 0.5, "test")
    assert len(moves_sent(link)) == before


def test_stop_request_mid_move_stops_the_motors_and_keeps_a_held_carton(emu_link):
    link, grips, _ = emu_link(face_probe(), time_scale=5.0)
    stop = threading.Event()
    picker = Picker(link, PLANNER, WORKSPACE, stop=stop)
    picker.home()
    target = target_for(FACE, picker)
    t_stop: list[float] = []

    def stop_when_carrying():
        deadline = time.monotonic() + 20
        while not (grips and picker.holding) and time.monotonic() < deadline:
            time.sleep(0.005)
        t_stop.append(time.monotonic())
        stop.set()  # on the way back out with the carton

    threading.Thread(target=stop_when_carrying, daemon=True).start()
    with pytest.raises(StopRequested):
        picker.pick(target)
    assert picker.holding
    time.sleep(0.2)
    status = link.get_status()
    assert not status.moving and status.suction_on and status.vacuum_ok
    executed = link.emulator.log_entries("exec")
    # A stop that lands mid-move sends STOP; one that lands between two moves (on an idle box the retract can
    # finish first) must simply start nothing new. Either way no motion command runs after the request.
    assert any(e.name == "STOP" for e in executed) or \
        not any(e.name in ("MOVE_TO", "HOME") and e.t_wall_s > t_stop[0] for e in executed)


def test_a_faulted_or_unhomed_mcu_gets_no_pick_started(emu_link):
    link, _, _ = emu_link(face_probe())
    picker = Picker(link, PLANNER, WORKSPACE)
    with pytest.raises(McuNotReady, match="not homed"):
        picker.pick(choose(np.array([FACE]), tool=np.array(PLANNER.place_world_m)).target)
    picker.home()
    target = target_for(FACE, picker)
    link.estop()
    with pytest.raises(McuNotReady, match="ESTOP") as info:
        picker.pick(target)
    assert info.value.status.state == "ESTOP"
    assert not [e for e in link.emulator.log_entries("exec") if e.name == "MOVE_TO"]  # nothing was sent


def test_put_down_carries_a_held_carton_to_the_place_position_and_releases_it(emu_link):
    link, grips, releases = emu_link(face_probe())
    picker = Picker(link, PLANNER, WORKSPACE)
    picker.home()
    target = target_for(FACE, picker)
    picker.move(target.contact_world_m, PLANNER.approach_speed_m_s, "approach")
    link.suction(True)
    assert picker._wait_vacuum(True, 2.0)
    picker.holding = True
    picker.put_down()
    assert not picker.holding and [c for c, _ in releases] == ["carton-1"]
    np.testing.assert_allclose(releases[0][1], PLANNER.place_world_m, atol=2e-3)


def test_a_box_straddling_two_better_boxes_is_covered_and_a_lone_box_is_not():
    dets = np.array([[416, 132, 520, 327, 0.87, 0],    # carton A
                     [519, 132, 608, 327, 0.86, 0],    # carton B, its neighbour
                     [454, 130, 564, 324, 0.50, 0],    # a weaker box on the seam between them
                     [900, 100, 1000, 300, 0.40, 0]])  # a weak box on its own
    covered = covered_by_better(dets)
    assert covered[2] > 0.9 and covered[3] == 0.0
    assert covered[0] == 0.0 and covered[1] < 0.02  # A and B barely touch, and only the better one counts
    assert covered_by_better(np.zeros((0, 6))).shape == (0,)


def test_a_motion_that_outlasts_its_timeout_is_stopped_and_reported_where_it_really_is(emu_link):
    import dataclasses

    link, _grips, _ = emu_link(face_probe(), time_scale=5.0)  # the move takes about a second even so
    Picker(link, PLANNER, WORKSPACE).home()
    picker = Picker(link, dataclasses.replace(PLANNER, motion_timeout_s=0.4), WORKSPACE)
    with pytest.raises(MotionFailed) as failed:
        picker.move((1.5, 1.0, 1.2), 0.2, "a long slow move")
    where = link.get_status().position_um
    assert "UNFINISHED after 0.4 s (a long slow move)" in str(failed.value)
    assert failed.value.position_um is not None and failed.value.position_um != (0, 0, 0)  # was made up as 0, 0, 0
    assert np.abs(np.subtract(failed.value.position_um, where)).max() < 2000  # where it stopped, to 2 mm
