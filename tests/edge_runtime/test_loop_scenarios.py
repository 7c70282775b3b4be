"""The whole loop on the synthetic stack and the firmware emulator: real model, real pty, real faults.

Each scenario builds the loop exactly as `coldpick run` does (run_cli.build_loop), with the emulator's
mechanics sped up so that a pick takes a fraction of a second, then injects one fault through the real
part that would fail: the emulator's surface probe (a porous carton face), the sim camera's dropout
URL option, the emulator's reset pin, a real SIGTERM to a real `coldpick run` process. The scenarios
beyond issue 7's acceptance list (noisy line, watchdog, e-stop, SIGINT) are marked slow: `-m slow`.
"""

import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from edge_runtime.config import load_config, to_toml
from edge_runtime.model_files import shipped_model_path
from edge_runtime.run_cli import build_loop
from firmware_protocol.codec import FAULT

ROOT = Path(__file__).resolve().parents[2]
# The shipped model; COLDPICK_TEST_MODEL points the scenarios at another ONNX file (a candidate being trained).
MODEL = Path(os.environ.get("COLDPICK_TEST_MODEL") or shipped_model_path())
pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason=f"no model at {MODEL} (models/weights/ ships it)")

FAST = {"link.emulator_time_scale": 25.0, "model.path": str(MODEL)}
# A located face this far from the true centre still seals (cartons are 0.2-0.6 m, the cup needs 15 mm of
# face around it), and no neighbour is that close: beyond it the detector or the match is broken.
LOC_ERROR_BOUND_MM = 120.0


def config_for(source: str = "sim", **overrides):
    return load_config(overrides={"source.url": source, **FAST, **overrides})


def executed_twice(emulator) -> list:
    """Commands the firmware ran again (a retransmit executed): the same seq executed twice in a row."""
    twice, last = [], None
    for e in emulator.log_entries():
        if e.kind == "boot":
            last = None
        elif e.kind == "exec" and e.name not in ("HELLO", "HEARTBEAT"):
            if last is not None and last.seq == e.seq:
                twice.append(e)
            last = e
    return twice


@pytest.fixture
def make_loop():
    with ExitStack() as stack:
        def make(source: str = "sim", **overrides):
            loop = build_loop(config_for(source, **overrides), stack, threading.Event())
            return loop, loop.capture.backend.stack, loop.link.emulator
        yield make


def test_full_pick_cycle_removes_the_picked_cartons_from_the_stack(make_loop):
    loop, scene, emulator = make_loop()
    before = len(scene.remaining)
    records = []
    report = loop.run(picks=3, on_pick=records.append)
    summary = report.summary()
    assert summary["picks_ok"] == 3 and summary["picks_failed"] == 0
    assert len(scene.remaining) == before - 3
    assert len({r.carton for r in records}) == 3  # three different cartons
    # Every pick is matched to the carton it gripped; the error is the detector's box and the stereo match
    # together (the locate stage alone, on true boxes, is measured in tests/edge_runtime/test_locate.py).
    assert all(r.error_mm is not None and r.error_mm < LOC_ERROR_BOUND_MM for r in records)
    assert summary["loc_error_mm"]["n"] > 0 and summary["loc_error_mm"]["mean"] < LOC_ERROR_BOUND_MM / 2
    for stage in ("capture", "rectify", "letterbox", "infer", "nms", "locate", "plan"):
        assert summary["stage_ms"][stage]["p50"] is not None
    assert summary["e2e_ms"]["p99"] >= summary["e2e_ms"]["p50"] > 0
    grips = emulator.log_entries("grip")
    assert len(grips) == 3 and len(emulator.log_entries("release")) == 3
    status = loop.link.get_status()
    assert not status.suction_on and not status.moving
    assert not executed_twice(emulator)
    moves = [np.array([e.values[k] for k in ("x_um", "y_um", "z_um")]) / 1e6
             for e in emulator.log_entries("exec") if e.name == "MOVE_TO"]
    assert all(loop.config.workspace.contains(m) for m in moves)


def test_the_loop_picks_on_a_distorted_rig_with_its_calibration(make_loop, tmp_path):
    """A real calibration (`sim?rig=distorted`: barrel distortion, toe-in, as a ZED 2i's raw frames): the loop
    rectifies only what it reads, and still finds, locates and picks, as accurately."""
    cal = tmp_path / "distorted.json"
    out = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "calib", "from-sim", "--rig", "distorted",
                          "--out", str(cal)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and cal.is_file(), out.stderr
    loop, scene, emulator = make_loop("sim?rig=distorted", **{"stereo.calibration": str(cal)})
    assert not loop.perceive.rectifier.identity
    records = []
    summary = loop.run(picks=2, on_pick=records.append).summary()
    assert summary["picks_ok"] == 2 and summary["picks_failed"] == 0
    assert all(r.error_mm is not None and r.error_mm < LOC_ERROR_BOUND_MM for r in records)
    assert summary["loc_error_mm"]["mean"] < LOC_ERROR_BOUND_MM / 2
    assert len(emulator.log_entries("grip")) == 2 and not executed_twice(emulator)


def test_empty_frames_stop_the_run_only_when_they_come_in_a_row(make_loop):
    # The real perception, with every other frame's detections taken away: empty, pick, empty, pick, ...
    # With planner.empty_frames_to_stop = 2 the run must reach its 3 picks; counting empty frames over the
    # whole run instead of in a row would stop it after the second empty frame, with one pick.
    loop, _scene, _emulator = make_loop(**{"planner.empty_frames_to_stop": 2})
    real, calls = loop.perceive, []

    def every_other_empty(frame):
        seen = real(frame)
        calls.append(frame.seq)
        if len(calls) % 2:
            return dataclasses.replace(seen, dets=np.zeros((0, 6)), xyz_world_m=np.zeros((0, 3)),
                                       confidence=np.zeros(0), ok=np.zeros(0, bool), refined=np.zeros(0, bool),
                                       reason=(), refine=None)
        return seen

    loop.perceive = every_other_empty
    report = loop.run(picks=3)
    assert report.counters.picks_ok == 3, report.stop_reason
    assert report.counters.frames == 6 and report.counters.empty_frames == 0  # the last frame picked


def test_a_calibration_for_another_image_size_is_refused_before_the_link_opens(tmp_path):
    # The camera's size is known once the source is open (sim: its rig; a UVC camera: the size it agreed to), so
    # a calibration made at another resolution stops the run before the link opens and homing moves anything.
    from calib.errors import CalibrationError

    doc = json.loads((ROOT / "calib" / "default_sim_calib.json").read_text())
    doc["image_size"]["width"] = 1000
    bad = tmp_path / "calib_1000.json"
    bad.write_text(json.dumps(doc))
    with ExitStack() as stack, pytest.raises(CalibrationError) as err:
        build_loop(config_for("sim", **{"stereo.calibration": str(bad)}), stack, threading.Event())
    msg = str(err.value)
    assert str(bad) in msg and "1000x720" in msg and "1280x720" in msg, msg
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'[stereo]\ncalibration = "{bad}"\n')
    out = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "run", "--config", str(cfg), "--frames", "1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert f"error: [stereo] calibration {bad}" in out.stderr and "homing" not in out.stderr, out.stderr


def test_a_carton_left_on_the_cup_by_an_earlier_run_is_put_down_before_the_next_pick(make_loop, caplog):
    # An earlier run stopped while holding a carton (SIGTERM: the suction stays on). A new run knows of it only
    # from the MCU's status, so it must read it there, put the carton down, and only then pick.
    loop, _scene, emulator = make_loop()
    watcher = threading.Thread(target=lambda: (_wait_for(lambda: loop.gripped, 120), loop.stop.set()), daemon=True)
    watcher.start()
    first = loop.run(picks=1)
    watcher.join()
    assert first.stop_reason.startswith("stopped"), first.stop_reason
    status = loop.link.get_status()
    assert status.suction_on and status.vacuum_ok  # the carton is still on the cup
    loop.picker.holding, loop.stop = False, threading.Event()  # what a fresh process remembers: nothing
    loop.picker.stop = loop.stop
    mark = len(emulator.log_entries())
    with caplog.at_level(logging.WARNING, logger="coldpick.loop"):
        loop.run(picks=1)
    assert "a carton is on the cup from before this run" in caplog.text
    kinds = [e.kind for e in emulator.log_entries()[mark:] if e.kind in ("grip", "release")]
    assert kinds[:3] == ["release", "grip", "release"], kinds  # put down first, then the new pick


def test_a_fault_while_homing_is_cleared_and_homed_again(make_loop, caplog):
    # The MCU faults during the start-up home (here a jammed Z axis, freed once it has latched STALL; on a noisy
    # line, a watchdog trip): cleared with RESET and homed again, not the end of the run.
    loop, _scene, emulator = make_loop()
    emulator.stall_axis("z")

    def free_after_the_fault():
        _wait_for(lambda: emulator.log_entries("fault"), 120)
        emulator.stall_axis("z", False)

    threading.Thread(target=free_after_the_fault, daemon=True).start()
    with caplog.at_level(logging.WARNING, logger="coldpick.loop"):
        report = loop.run(frames=1)
    assert report.stop_reason == "1 frames done", report.stop_reason
    assert report.counters.mcu_faults == 1 and "while homing" in caplog.text
    assert loop.link.get_status().state != "FAULT"


def test_an_mcu_that_dies_mid_pick_ends_the_run_with_the_pick_counted_and_a_json_line(tmp_path):
    # The MCU as its own process (`coldpick emulator`), killed while a carton is on the cup: the run ends with an
    # error, and its summary counts the pick under way as failed, the link fault, and says why it stopped.
    link = tmp_path / "mcu"
    emu = subprocess.Popen([sys.executable, "-m", "edge_runtime.cli", "emulator", "--time-scale", "20",
                            "--surface", "everywhere", "--link", str(link)], cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(link.exists, 60)
        run = subprocess.Popen([sys.executable, "-m", "edge_runtime.cli", "run", "--link", str(link), "--picks", "3",
                                "--json"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for line in run.stderr:  # the run's log
            if "carton held" in line:
                emu.kill()
                break
        out, err = run.communicate(timeout=120)
    finally:
        emu.kill()
        emu.wait()
    assert run.returncode == 2 and "Traceback" not in err, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["picks_failed"] >= 1 and summary["counters"]["link_faults"] >= 1, summary["counters"]
    assert summary["stop_reason"].startswith("ended by an error"), summary["stop_reason"]
    assert "a carton is still on the cup" in err


def _wait_for(condition, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_frames_in_manual_mode_do_not_count_as_nothing_to_pick(make_loop):
    # The operator has taken over (the console's mode switch, the real OperatorControl): a bounded run goes on
    # perceiving every frame and picks nothing. Those frames are not "nothing to pick": counted so, the run
    # would end after planner.empty_frames_to_stop of them (the console bench's blocks did, with 0 frames).
    from console.bridge import ConsoleBridge
    from console.operator import OperatorControl

    loop, _scene, emulator = make_loop(**{"planner.empty_frames_to_stop": 2})
    control = OperatorControl(loop.link, move=loop.picker.move, standoff_m=loop.config.planner.standoff_m)
    loop.attach_console(ConsoleBridge(urgent=control.urgent), control)
    control.mode = "manual"
    report = loop.run(frames=6)
    assert report.counters.frames == 6 and report.stop_reason == "6 frames done", report.stop_reason
    assert report.counters.empty_frames == 0 and report.counters.picks_ok + report.counters.picks_failed == 0
    assert not emulator.log_entries("grip")
    control.mode = "auto"  # handed back: the same loop picks again
    assert loop.run(picks=1).counters.picks_ok == 1


@pytest.mark.slow  # beyond issue 7's acceptance list; run with -m slow
def test_a_noisy_line_retransmits_but_never_runs_a_command_twice(make_loop):
    # 0.5% of bytes dropped or flipped each way: frames are lost and retransmitted, picks still succeed.
    loop, _, emulator = make_loop(**{"link.url": "emu?noise=0.005&seed=5", "link.max_tries": 8})
    report = loop.run(picks=2)
    link = report.summary()["link"]
    assert report.counters.picks_ok == 2
    assert link["retransmits"] > 0 and link["crc_errors"] + link["cobs_errors"] + link["dropped_bytes"] > 0
    assert emulator.counters()["duplicates"] > 0  # a retransmit reached the MCU twice and was recognised
    assert not executed_twice(emulator)


def test_vacuum_failure_is_retried_then_the_carton_is_skipped(make_loop):
    loop, scene, emulator = make_loop()
    porous = []

    def probe(xyz_world_m):
        carton = scene.surface_at(xyz_world_m)
        if carton is not None and not porous:
            porous.append(carton)  # the first carton the cup touches has a face that will not seal
        return None if carton is not None and carton == porous[0] else carton

    emulator.set_hooks(surface_probe=probe)
    records = []
    report = loop.run(picks=3, on_pick=records.append)
    c = report.counters
    attempts = loop.config.planner.attempts
    assert [r.outcome.ok for r in records] == [False, True, True]
    assert records[0].outcome.reason == "no vacuum seal" and records[0].outcome.grasps == attempts
    assert c.skipped_cartons == 1 and c.grasp_retries == attempts - 1
    assert records[0].carton not in {r.carton for r in records[1:]}  # skipped means never tried again
    assert porous[0] in scene.remaining


def test_camera_dropout_then_recovery(make_loop):
    loop, _, _ = make_loop("sim?dropout_after=2&dropout_s=1.2", **{"source.reopen_backoff_s": 0.1})
    report = loop.run(picks=3)
    summary = report.summary()
    assert summary["picks_ok"] == 3
    cap = summary["capture"]
    assert cap["read_failures"] >= 1 and cap["reopens"] >= 1


def test_mcu_reset_mid_cycle_rehomes_and_continues(make_loop):
    loop, scene, emulator = make_loop()
    records = []

    def on_pick(record):
        records.append(record)
        if len(records) == 1:
            emulator.reset_mid_move(0.5)  # the reset pin fires half-way through the next move

    report = loop.run(picks=3, on_pick=on_pick)
    c = report.counters
    assert c.mcu_resets == 1
    assert c.rehomes == 2  # at start, and after the reset
    assert [r.outcome.ok for r in records] == [True, False, True]
    assert records[1].outcome.reason == "MCU reset mid-cycle"
    assert report.link["resets"] == 1
    assert len(emulator.log_entries("boot")) >= 2


def trip_watchdog(link) -> None:
    """Go silent past the MCU's watchdog (a host that hung): it stops the motors and latches WATCHDOG."""
    link.set_heartbeat(False)
    deadline = time.monotonic() + 5
    while not link.emulator.mcu.faults & FAULT["WATCHDOG"] and time.monotonic() < deadline:
        time.sleep(0.05)
    link.set_heartbeat(True)


@pytest.mark.slow
def test_a_watchdog_fault_is_cleared_and_the_gantry_rehomed_at_start_and_between_picks(make_loop):
    loop, _, emulator = make_loop()
    trip_watchdog(loop.link)  # left over from a host that went away: the service was restarted
    records = []

    def on_pick(record):
        records.append(record)
        if len(records) == 1:
            trip_watchdog(loop.link)  # the host stalls between two picks

    report = loop.run(picks=3, on_pick=on_pick)
    c = report.counters
    assert [r.outcome.ok for r in records] == [True, True, True]  # no pick was lost to the faults
    assert c.mcu_faults == 2 and c.rehomes == 2 and c.picks_failed == 0
    resets = [e for e in emulator.log_entries("exec") if e.name == "RESET"]
    assert len(resets) == 2 and len(emulator.log_entries("grip")) == 3


@pytest.mark.slow
def test_a_latched_estop_is_never_cleared_by_the_loop(make_loop):
    loop, _, emulator = make_loop()
    records = []

    def on_pick(record):
        records.append(record)
        loop.link.estop()  # someone hits the e-stop after the first pick

    report = loop.run(picks=3, on_pick=on_pick)
    assert len(records) == 1 and report.stop_reason == "e-stop latched on the MCU"
    assert report.counters.estops == 1
    executed = [e.name for e in emulator.log_entries("exec")]
    assert "RESET" not in executed and "MOVE_TO" not in executed[executed.index("ESTOP"):]
    assert loop.link.get_status().state == "ESTOP"


def bare_copy(model: Path, out: Path) -> Path:
    """The same graph with only yolov5's own metadata (stride and names), as an ONNX exported elsewhere."""
    import onnx

    m = onnx.load(str(model))
    del m.metadata_props[:]
    onnx.helper.set_model_props(m, {"stride": "32", "names": "{0: 'carton'}"})
    onnx.save(m, str(out))
    return out


def test_a_bare_yolov5_onnx_runs_the_loop_too(make_loop, tmp_path):
    loop, _, _ = make_loop(**{"model.path": str(bare_copy(MODEL, tmp_path / "bare.onnx"))})
    meta = loop.perceive.detector.meta
    assert meta.bare and meta.stride == 32 and meta.names == ("carton",)
    records = []
    report = loop.run(picks=2, on_pick=records.append)
    assert report.counters.picks_ok == 2
    assert all(r.error_mm is not None and r.error_mm < LOC_ERROR_BOUND_MM for r in records)


def run_coldpick(tmp_path, args, wait_for: str, then_sleep_s: float, signum=signal.SIGTERM):
    """Start `coldpick run`, wait for a log line, send a signal; return (rc, stdout, stderr)."""
    config = load_config(overrides={"link.emulator_time_scale": 2.0, "model.path": str(MODEL)})
    path = tmp_path / "coldpick.toml"
    path.write_text(to_toml(config))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen([sys.executable, "-m", "edge_runtime.cli", "run", "--config", str(path), *args],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = []
    deadline = time.monotonic() + 90
    for line in proc.stderr:
        seen.append(line)
        if wait_for in line or time.monotonic() > deadline:
            break
    assert any(wait_for in line for line in seen), "".join(seen)
    time.sleep(then_sleep_s)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=30)
    return proc.returncode, out, "".join(seen) + err


@pytest.mark.parametrize("moment, holding, signum", [
    ("travel to the carton", False, signal.SIGTERM),
    ("carton held", True, signal.SIGTERM),
    pytest.param("carton held", True, signal.SIGINT, marks=pytest.mark.slow),  # the same handler as SIGTERM
])
def test_a_signal_mid_move_stops_safely_and_exits_zero(tmp_path, moment, holding, signum):
    rc, out, err = run_coldpick(tmp_path, ["--picks", "5", "--json"], wait_for=moment, then_sleep_s=0.3,
                                signum=signum)
    assert rc == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["stop_reason"].startswith("stopped"), summary["stop_reason"]
    final = summary["final_status"]
    assert final["moving"] is False
    assert final["suction_on"] is holding and final["vacuum_ok"] is holding
    assert f"{signal.Signals(signum).name} received" in err and "link closed" in err
