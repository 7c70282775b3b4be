"""The whole loop on the synthetic stack and the firmware emulator: real model, real pty, real faults.

Each scenario builds the loop exactly as `coldpick run` does (run_cli.build_loop), with the emulator's
mechanics sped up so that a pick takes a fraction of a second, then injects one fault through the real
part that would fail: the emulator's surface probe (a porous carton face), the sim camera's dropout
URL option, the emulator's reset pin, a real SIGTERM to a real `coldpick run` process.
"""

import json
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

ROOT = Path(__file__).resolve().parents[2]
MODEL = shipped_model_path()
pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason=f"no shipped model at {MODEL} yet (helper D ships it)")

FAST = {"link.emulator_time_scale": 25.0}


def config_for(source: str = "sim", **overrides):
    return load_config(overrides={"source.url": source, **FAST, **overrides})


@pytest.fixture
def make_loop():
    with ExitStack() as stack:
        def make(source: str = "sim", **overrides):
            loop = build_loop(config_for(source, **overrides), stack, threading.Event())
            return loop, loop.capture.backend.stack, loop.link.emulator
        yield make


def test_full_pick_cycle_removes_the_picked_cartons_from_the_stack(make_loop):
    loop, scene, emulator = make_loop()
    before = len(scene.remaining())
    records = []
    report = loop.run(picks=3, on_pick=records.append)
    summary = report.summary()
    assert summary["picks_ok"] == 3 and summary["picks_failed"] == 0
    assert len(scene.remaining()) == before - 3
    assert len({r.carton for r in records}) == 3  # three different cartons
    assert all(r.error_mm is not None and r.error_mm < 30 for r in records)
    assert summary["loc_error_mm"]["n"] > 0 and summary["loc_error_mm"]["mean"] < 20
    for stage in ("capture", "rectify", "letterbox", "infer", "nms", "locate", "plan"):
        assert summary["stage_ms"][stage]["p50"] is not None
    assert summary["e2e_ms"]["p99"] >= summary["e2e_ms"]["p50"] > 0
    grips = emulator.log_entries("grip")
    assert len(grips) == 3 and len(emulator.log_entries("release")) == 3
    status = loop.link.get_status()
    assert not status.suction_on and not status.moving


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
    assert porous[0] in {t.carton_id for t in scene.remaining()}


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


def run_coldpick(tmp_path, args, wait_for: str, then_sleep_s: float):
    """Start `coldpick run`, wait for a log line, send SIGTERM; return (rc, stdout, stderr)."""
    config = load_config(overrides={"link.emulator_time_scale": 2.0})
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
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    return proc.returncode, out, "".join(seen) + err


@pytest.mark.parametrize("moment, holding", [("travel to the carton", False), ("carton held", True)])
def test_sigterm_mid_move_stops_safely_and_exits_zero(tmp_path, moment, holding):
    rc, out, err = run_coldpick(tmp_path, ["--picks", "5", "--json"], wait_for=moment, then_sleep_s=0.3)
    assert rc == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["stop_reason"].startswith("stopped"), summary["stop_reason"]
    final = summary["final_status"]
    assert final["moving"] is False
    assert final["suction_on"] is holding and final["vacuum_ok"] is holding
    assert "SIGTERM received" in err and "link closed" in err
