"""The loop/console seam: snapshots, the command queue, deadlines, the urgent path, the video encoder."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from console.bridge import ConsoleBridge, Snapshot
from console.errors import CommandRefused
from console.video import VideoEncoder
from edge_runtime.errors import ColdpickError


def _snap(seq: int, **kw) -> Snapshot:
    return Snapshot(seq=seq, t_capture=time.monotonic(), **kw)


def test_publish_keeps_the_latest_and_a_bounded_history():
    bridge = ConsoleBridge()
    frame = np.zeros((4, 4, 3), np.uint8)
    for seq in range(100):
        bridge.publish(_snap(seq, frame_bgr=frame))
    assert bridge.latest().seq == 99 and bridge.latest().frame_bgr is frame  # referenced, never copied
    assert bridge.snapshot_at(99) is bridge.latest() and bridge.snapshot_at(99 - 64) is None
    assert bridge.counters["published"] == 100


def test_commands_reach_the_handler_on_the_loop_thread_with_their_verdicts():
    bridge = ConsoleBridge()
    ok = bridge.submit("home", {}, "alice")
    refused = bridge.submit("jog", {"axis": "x", "step_m": 0.01}, "alice")
    broken = bridge.submit("suction", {"on": True}, "alice")
    seen = []

    def handler(cmd):
        seen.append((cmd.action, threading.current_thread().name))
        if cmd.action == "jog":
            raise CommandRefused("outside the envelope")
        if cmd.action == "suction":
            raise RuntimeError("valve driver bug")
        return "homing"

    assert bridge.dispatch(handler) == 3
    assert [a for a, _ in seen] == ["home", "jog", "suction"]
    assert all(t == threading.current_thread().name for _, t in seen)
    assert (ok.result.status, ok.result.message) == ("ok", "homing")
    assert (refused.result.status, refused.result.message) == ("refused", "outside the envelope")
    assert broken.result.status == "failed" and "valve driver bug" in broken.result.message
    assert bridge.counters["handler_errors"] == 1
    assert [e["level"] for e in bridge.events()][-3:] == ["info", "warning", "warning"]


def test_any_user_error_is_a_refusal():
    bridge = ConsoleBridge()
    cmd = bridge.submit("home", {}, "alice")

    def handler(cmd):
        raise ColdpickError("not homed")

    bridge.dispatch(handler)
    assert cmd.result.status == "refused"


def test_a_stale_command_expires_and_never_runs():
    bridge = ConsoleBridge(command_timeout_s=0.05)
    cmd = bridge.submit("jog", {"axis": "x", "step_m": 0.01}, "alice")
    time.sleep(0.08)
    ran = []
    assert bridge.dispatch(ran.append) == 0 and ran == []
    assert cmd.result.status == "expired"


def test_a_withdrawn_command_never_runs():
    bridge = ConsoleBridge()
    cmd = bridge.submit("jog", {"axis": "x", "step_m": 0.01}, "alice")
    bridge.expire(cmd)
    ran = []
    assert bridge.dispatch(ran.append) == 0 and cmd.result.status == "expired"


def test_stop_and_estop_take_the_urgent_path_at_once():
    urgent = []
    bridge = ConsoleBridge(urgent=lambda cmd: urgent.append(cmd.action) or "stopped")
    for action in ("stop", "estop"):
        cmd = bridge.submit(action, {}, "alice")
        assert cmd.result.status == "ok"  # resolved before any dispatch
    assert urgent == ["stop", "estop"] and bridge.pending_count() == 0
    bridge.submit("reset", {}, "alice")
    assert bridge.pending_count() == 1  # everything else waits for the loop thread


def test_wait_newer_blocks_until_a_publish():
    bridge = ConsoleBridge()
    bridge.publish(_snap(1))
    assert bridge.wait_newer(1, 0.05) is None
    threading.Timer(0.05, bridge.publish, args=(_snap(2),)).start()
    assert bridge.wait_newer(1, 2.0).seq == 2


def test_the_state_long_poll_wakes_on_a_frame_a_status_refresh_or_an_event():
    bridge = ConsoleBridge()
    bridge.publish(_snap(1, mcu={"x": 0}))
    v = bridge.wait_changed(-1, 0.0)
    t0 = time.monotonic()
    assert bridge.wait_changed(v, 0.1) == v and time.monotonic() - t0 >= 0.09  # nothing new: the timeout
    for change in (lambda: bridge.update_status(mcu={"x": 1}), lambda: bridge.event("hello"),
                   lambda: bridge.publish(_snap(2))):
        threading.Timer(0.05, change).start()
        t0 = time.monotonic()
        v, before = bridge.wait_changed(v, 5.0), v
        assert v > before and time.monotonic() - t0 < 2.0
    assert bridge.latest().seq == 2


def test_update_status_keeps_the_frame_and_its_age():
    bridge = ConsoleBridge()
    frame = np.zeros((4, 4, 3), np.uint8)
    bridge.publish(_snap(7, frame_bgr=frame, mcu={"x": 0}))
    t_capture = bridge.latest().t_capture
    bridge.update_status(mcu={"x": 5})
    snap = bridge.latest()
    assert snap.seq == 7 and snap.frame_bgr is frame and snap.t_capture == t_capture and snap.mcu == {"x": 5}
    assert bridge.counters["published"] == 1


def test_stage_percentiles_and_fps():
    bridge = ConsoleBridge()
    for seq in range(21):
        bridge.publish(_snap(seq, stage_ms={"infer": float(seq)}))
        time.sleep(0.005)
    assert bridge.stage_percentiles()["infer"]["p50"] == pytest.approx(10.0)
    assert 20 < bridge.fps() < 220


def test_the_encoder_only_works_while_someone_watches():
    bridge = ConsoleBridge()
    video = VideoEncoder(bridge, fps=30, width_px=320, quality=70)
    video.start()
    try:
        frame = np.full((720, 1280, 3), 80, np.uint8)
        dets = np.array([[10, 10, 200, 200, 0.8, 0]], np.float32)
        for seq in range(10):
            bridge.publish(_snap(seq, frame_bgr=frame, dets=dets, xyz_world_m=np.array([[np.nan] * 3])))
            time.sleep(0.02)
        assert video.encoded == 0  # nobody asked: no JPEG work at all
        got = video.wait_newer(-1, 2.0)
        assert got is not None and got.jpeg[:2] == b"\xff\xd8" and (got.width_px, got.height_px) == (1280, 720)
        import cv2

        img = cv2.imdecode(np.frombuffer(got.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (180, 320, 3)  # downscaled before encoding
    finally:
        video.close()


def test_the_encoder_caps_its_rate():
    bridge = ConsoleBridge()
    video = VideoEncoder(bridge, fps=5, width_px=160, quality=50)
    video.start()
    frame = np.zeros((90, 160, 3), np.uint8)
    stop = threading.Event()

    def publisher():
        seq = 0
        while not stop.is_set():
            seq += 1
            bridge.publish(_snap(seq, frame_bgr=frame))
            time.sleep(0.005)

    t = threading.Thread(target=publisher)
    t.start()
    try:
        t0 = time.monotonic()
        seq = -1
        while time.monotonic() - t0 < 1.0:
            got = video.wait_newer(seq, 1.0)
            seq = got.seq if got else seq
        assert 3 <= video.encoded <= 7  # ~5/s while the loop publishes ~200/s
    finally:
        stop.set()
        t.join()
        video.close()
