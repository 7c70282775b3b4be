"""Operator commands against the real edge loop (sim camera, rectify + stereo locate, emulator over a pty).

Each control goes through OperatorControl on the loop's thread and the loop's checked move, and each test
reads the outcome from the emulator itself: what it executed, where the tool is, the valve.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import pytest

MOTION = {"MOVE_TO", "HOME"}


def wait_for(condition, what: str, timeout_s: float = 30.0):
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        assert time.monotonic() < deadline, f"waited {timeout_s:.0f} s for {what}"
        time.sleep(0.02)
    return value


def motions(env) -> int:
    return sum(1 for e in env.link.emulator.log_entries("exec") if e.name in MOTION)


def attempts(env) -> int:
    c = env.loop.loop.report.counters
    return c.picks_ok + c.picks_failed


def at_rest(env) -> bool:
    st = env.link.get_status()
    return not st.moving and st.state != "HOMING"


def frames(env) -> int:
    return env.loop.loop.report.counters.frames


def state(env) -> dict:
    status, body, _ = env.client.json("GET", "/api/state")
    assert status == 200
    return body


def test_taking_over_stops_the_automatic_pick_at_once(real_time_loop_console, caplog):
    """Manual, clicked while the loop is in the middle of a pick, is taken at once (not after the pick) and
    stops the motion; the loop then picks nothing more while frames go on. The pick's steps and its failure
    reach the operator's event log."""
    caplog.set_level(logging.INFO, logger="coldpick.plan")  # `coldpick run`'s default level is info
    env = real_time_loop_console
    env.client.login()
    wait_for(lambda: frames(env) >= 1 and env.link.get_status().moving, "an automatic pick under way")
    wait_for(lambda: any(e["message"].startswith("travel to the carton") for e in state(env)["events"]),
             "the planner's line in the event log")
    n_before = attempts(env)
    status, body, _ = env.client.command({"action": "mode", "mode": "manual"})
    assert status == 200 and body["ok"], body
    assert attempts(env) == n_before, "the switch waited for the pick to end"
    assert "stopped" in body["message"]
    wait_for(lambda: attempts(env) == n_before + 1, "the interrupted pick to be counted")
    wait_for(lambda: at_rest(env), "the gantry at rest")
    moved, seen = motions(env), frames(env)
    wait_for(lambda: frames(env) >= seen + 3, "three more frames")
    assert motions(env) == moved and attempts(env) == n_before + 1
    assert any(e["level"] == "warning" and e["message"].startswith("pick failed") for e in state(env)["events"])


def test_manual_suction_and_click_on_a_carton(real_loop_console):
    """Suction on/off reach the valve; a click inside a located box moves the tool to that carton's stand-off."""
    env = real_loop_console
    client = env.client
    client.login()
    assert client.command({"action": "mode", "mode": "manual"})[0] == 200
    wait_for(lambda: at_rest(env), "the gantry at rest")
    assert client.command({"action": "suction", "on": True})[0] == 200
    assert env.link.get_status().suction_on
    assert client.command({"action": "suction", "on": False})[0] == 200
    assert not env.link.get_status().suction_on

    s = wait_for(lambda: (s := state(env))["detections"] and any(d["xyz_world_m"] for d in s["detections"]) and s,
                 "a located carton")
    det = next(d for d in s["detections"] if d["xyz_world_m"])
    h_px, w_px = env.bridge.snapshot_at(s["seq"]).frame_bgr.shape[:2]
    x1, y1, x2, y2 = det["xyxy_px"]
    click = {"action": "goto", "seq": s["seq"], "u": (x1 + x2) / 2 / w_px, "v": (y1 + y2) / 2 / h_px}
    status, body, _ = client.command(click)
    assert status == 200 and body["ok"], body
    standoff_world_m = np.array(body["args"]["xyz_world_m"]) - [0.0, env.loop.config.planner.standoff_m, 0.0]
    wait_for(lambda: at_rest(env), "the goto to end")
    assert np.array(env.link.emulator.position_world_m()) == pytest.approx(standoff_world_m, abs=1e-3)

    status, body, _ = client.command({**click, "u": 0.001, "v": 0.001})  # the corner: wall, not carton
    assert status == 400 and "no carton" in body["error"]


def test_system_off_stops_picking_and_refuses_motion_until_on(real_loop_console):
    env = real_loop_console
    client = env.client
    client.login()
    status, body, _ = client.command({"action": "jog", "axis": "x", "step_m": 0.01})
    assert status == 409 and "only in manual mode" in body["message"]
    assert client.command({"action": "system", "on": False})[0] == 200
    wait_for(lambda: at_rest(env), "the gantry at rest after system off")
    moved, seen = motions(env), frames(env)
    wait_for(lambda: frames(env) >= seen + 3, "three more frames")
    assert motions(env) == moved, "the loop picked with the system off"
    assert client.command({"action": "mode", "mode": "manual"})[0] == 200
    status, body, _ = client.command({"action": "jog", "axis": "x", "step_m": 0.01})
    assert status == 409 and "system is off" in body["message"]
    assert motions(env) == moved
    assert client.command({"action": "mode", "mode": "auto"})[0] == 200
    assert client.command({"action": "system", "on": True})[0] == 200
    wait_for(lambda: motions(env) > moved, "picking to resume with the system on")


def test_the_console_sees_the_gantry_move_while_the_loop_waits_on_it(real_time_loop_console):
    """No frame comes while a motion is waited on, but the controller panel keeps up: the same frame is
    republished with fresh positions, and its age grows (the page says the picture is old)."""
    env = real_time_loop_console
    client = env.client
    client.login()
    assert client.command({"action": "mode", "mode": "manual"})[0] == 200
    wait_for(lambda: state(env)["seq"] is not None, "the first frame")
    wait_for(lambda: at_rest(env), "the gantry at rest")
    x_m = env.link.emulator.position_world_m()[0]
    step_m = 0.1 if x_m < 1.2 else -0.1  # 2 s at the jog speed of 0.05 m/s
    seen: list[tuple[int, float, float]] = []
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            s = state(env)
            seen.append((s["seq"], s["mcu"]["position_um"][0], s["age_ms"]))
            time.sleep(0.1)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        status, body, _ = client.command({"action": "jog", "axis": "x", "step_m": step_m})
    finally:
        done.set()
        watcher.join(5)
    assert status == 200 and body["ok"], body
    by_seq: dict[int, set[float]] = {}
    for seq, x_um, _age in seen:
        by_seq.setdefault(seq, set()).add(x_um)
    assert max(len(xs) for xs in by_seq.values()) >= 3, by_seq
    assert max(age for *_, age in seen) > 1000.0
