"""The edge loop's per-frame path, timed stage by stage: capture, rectify, letterbox, infer, nms, locate, plan, link.

The parts are the loop's own, built the way `coldpick run` builds them (run_cli.build_perception: the
Detector with its warm-up, the Rectifier and Locator from the calibration file; the host link to the
firmware emulator over a real pty). The emulator runs as its own process (`coldpick emulator`), as the MCU is
its own device: inside the loop's process its thread would take the GIL and wake-ups that the edge box never
spends on a real MCU (emulator="thread" keeps it in-process, as `coldpick run --link emu` does). Per frame, after the planner has chosen a carton, the link stage sends
the pick's first command (MOVE_TO the travel point above it; GET_STATUS when nothing is pickable) and waits
for its ACK. End-to-end is from asking the capture for a frame to that ACK. The choice is on the coarse faces;
the target's refine (the full fit and the front-face narrowing) runs after the ACK, while the move travels,
as the loop runs it: its own span, "refine", outside end-to-end. The emulator runs its mechanics
1000x fast, and the wait for the motion to finish is outside every timed span, so the next frame's command
is never refused as BUSY. The span to the command written (HostLink.last_write_s, before the ACK's wait) is
kept too: the issue's stage list ends at the link write, and the ACK is the MCU's round trip on top.

With `overlap`, a second thread captures and rectifies frame k+1 while the main thread runs frame k; the
latency of a frame then also counts the time it waited for the main thread.

    stages = build_stages(model_path, threads=2)
    run = run_frames(stages, replay_capture(frames), n_frames=100)
    run.stage_ms["infer"], run.e2e_ms, run.fps
    stages.close()
"""

from __future__ import annotations

import queue
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.cli import BenchError
from edge_runtime.capture import Capture, StereoFrame
from edge_runtime.config import Config, load_config
from edge_runtime.loop import Perception, plan_frame
from edge_runtime.plan import Picker
from edge_runtime.rectify import RectifiedPair
from firmware_protocol.errors import CommandFailed

STAGES = ("capture", "rectify", "letterbox", "infer", "nms", "locate", "plan", "link")
# CPU time of the whole process (every thread) per span: robust to other processes loading the machine.
# Perception times letterbox, infer, nms and the coarse locate itself, so on CPU they are one span,
# "detect+coarse"; "refine" is the planner's refine of the carton it picks, which the loop runs while the
# pick's first move travels: after the end-to-end span, and not in it.
CPU_SPANS = ("capture", "rectify", "detect+coarse", "refine", "plan", "link", "e2e")
EMULATOR_TIME_SCALE = 1000.0
MOTION_WAIT_S = 5.0


@dataclass
class Stages:
    """The loop's parts for one model: perception (rectify, detect, locate), the link and the planner."""

    config: Config
    perception: Perception
    link: Any
    picker: Picker
    open_s: dict[str, float] = field(default_factory=dict)  # how long each part took to open
    emulator: subprocess.Popen | None = None  # the emulator process, when it runs as one

    def close(self) -> None:
        """Close the link and stop its emulator."""
        self.link.close()
        if self.emulator is not None:
            self.emulator.terminate()
            try:
                self.emulator.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.emulator.kill()
                self.emulator.wait()
            self.emulator = None


def start_emulator_process(time_scale: float = EMULATOR_TIME_SCALE) -> tuple[subprocess.Popen, str]:
    """`coldpick emulator` in its own process; returns it and the pty path it serves."""
    proc = subprocess.Popen([sys.executable, "-m", "edge_runtime.cli", "emulator", "--time-scale", str(time_scale)],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    tty = proc.stdout.readline().strip()  # it prints the pty path once it serves it
    if not tty.startswith("/dev/"):
        proc.kill()
        proc.wait()
        raise BenchError(f"the emulator process did not report its pty (got {tty!r})")
    return proc, tty


def bench_config(model_path: Path, threads: int, calibration: Path | None = None) -> Config:
    """The embedded default config with the model, its thread count and optionally a calibration file."""
    overrides: dict[str, Any] = {"model.path": str(model_path), "model.threads": threads}
    if calibration is not None:
        overrides["stereo.calibration"] = str(calibration)
    return load_config(None, overrides)


def build_stages(model_path: Path, threads: int = 2, calibration: Path | None = None,
                 emulator: str = "process") -> Stages:
    """Open the model, the calibration and an emulator link as `coldpick run` does, and home the gantry.

    emulator: "process" (its own process, as a real MCU is its own device) or "thread" (in this process).
    """
    from edge_runtime.run_cli import build_perception
    from firmware_protocol.emulator import EmulatorOptions
    from firmware_protocol.link import open_link

    if emulator not in ("process", "thread"):
        raise BenchError(f"emulator must be 'process' or 'thread', got {emulator!r}")
    config = bench_config(model_path, threads, calibration)
    t0 = time.monotonic()
    perception = build_perception(config)
    t1 = time.monotonic()
    proc, url = start_emulator_process() if emulator == "process" else (None, "emu")
    try:
        link = open_link(url, emulator_options=EmulatorOptions(time_scale=EMULATOR_TIME_SCALE),
                         ack_timeout_s=config.link.ack_timeout_s, max_tries=config.link.max_tries)
    except BaseException:
        if proc is not None:
            proc.kill()
            proc.wait()
        raise
    t2 = time.monotonic()
    stages = Stages(config, perception, link, Picker(link, config.planner, config.workspace),
                    {"model_and_calibration": t1 - t0, "link_handshake": t2 - t1}, proc)
    try:
        stages.picker.home()
    except BaseException:
        stages.close()
        raise
    stages.open_s["home"] = time.monotonic() - t2
    return stages


@dataclass
class Run:
    """Per-frame timings of one run, in milliseconds, and what the frames held."""

    stage_ms: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})
    e2e_ms: list[float] = field(default_factory=list)
    # From asking for the frame to the frame's command written to the port (HostLink.last_write_s): the
    # end-to-end span less the wait for the MCU's ACK.
    to_write_ms: list[float] = field(default_factory=list)
    cpu_ms: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in CPU_SPANS})
    wall_s: float = 0.0  # timed wall time (motion waits excluded)
    detections: int = 0
    located: int = 0  # detections with a (coarse or refined) face
    refined: int = 0  # detections the planner had refined (the target, and any the refine rejected first)
    retargets: int = 0  # frames whose refine picked another carton than the coarse choice (or none)
    refine_ms: list[float] = field(default_factory=list)  # per frame with a target, outside e2e
    moves: int = 0
    refused: int = 0  # commands the MCU refused (counted, never hidden)
    overlap: bool = False
    # With paired_bare: after each frame (outside its spans), a bare `session.run` of the loop's own session on
    # the frame's input blob, right after another one: the floor, sampled at the same moments as the frames.
    bare_ms: list[float] = field(default_factory=list)
    bare_cpu_ms: list[float] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return len(self.e2e_ms)

    def extend(self, other: Run) -> None:
        """Add another run's frames to this one (runs in rounds, interleaved with other measurements)."""
        for name in STAGES:
            self.stage_ms[name] += other.stage_ms[name]
        for name in CPU_SPANS:
            self.cpu_ms[name] += other.cpu_ms[name]
        self.e2e_ms += other.e2e_ms
        self.to_write_ms += other.to_write_ms
        self.wall_s += other.wall_s
        self.detections += other.detections
        self.located += other.located
        self.refined += other.refined
        self.retargets += other.retargets
        self.refine_ms += other.refine_ms
        self.moves += other.moves
        self.refused += other.refused
        self.bare_ms += other.bare_ms
        self.bare_cpu_ms += other.bare_cpu_ms

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0


def _capture(capture: Capture, stages: Stages,
             cpu_spans: bool = False) -> tuple[StereoFrame, RectifiedPair, float, dict]:
    c0, t0 = time.process_time(), time.monotonic()
    frame = capture.next_frame(timeout_s=stages.config.source.read_timeout_s)
    c1, t1 = time.process_time() if cpu_spans else 0.0, time.monotonic()
    pair = stages.perception.rectify(frame)  # as the loop does: with a real calibration, only what is read
    c2, t2 = time.process_time() if cpu_spans else 0.0, time.monotonic()
    return frame, pair, t0, {"capture": (t1 - t0) * 1e3, "rectify": (t2 - t1) * 1e3, "cpu_spans": cpu_spans,
                             "cpu": {"t0": c0, "t_rect": c2, "capture": (c1 - c0) * 1e3, "rectify": (c2 - c1) * 1e3}}


def _rest(stages: Stages, pair: RectifiedPair, ms: dict, run: Run) -> float | None:
    """detect -> coarse locate -> plan -> first command for one rectified pair; returns the motion seq.

    As the loop does it (Perception.on_rectified, loop.plan_frame on the coarse faces, the pick's first
    move from Picker.first_move, sent on the status the plan read), up to that command's ACK: the frame's
    end-to-end span. Then, outside it, the refine the loop runs while that move travels (plan_frame with
    the frame's refine callback), timed as its own span.
    """
    p = stages.perception
    picker = stages.picker
    cpu, spans = ms["cpu"], ms["cpu_spans"]
    seen = p.on_rectified(pair, {})
    c_plan, t1 = time.process_time() if spans else 0.0, time.monotonic()
    tool = picker.tool_world_m()
    choice = plan_frame(seen, tool, stages.config)
    c2, t2 = time.process_time() if spans else 0.0, time.monotonic()
    seq = None
    try:
        if choice.target is not None:
            picker.ready_status(picker.last_status)
            first, what = picker.first_move(choice.target, tool)
            seq = picker.send_move(first, stages.config.planner.travel_speed_m_s, what)
            run.moves += 1
        else:
            stages.link.get_status()
    except CommandFailed:
        run.refused += 1
    t3 = time.monotonic()
    c3 = time.process_time()  # read after the span ends, as c0 before it begins: none of it inside the span
    ms["t_end"] = t3
    ms["t_write"] = stages.link.last_write_s  # this frame's command (MOVE_TO or GET_STATUS), however it ended
    refine_ms = cpu_refine = 0.0
    if choice.target is not None and seen.refine is not None:
        refined = plan_frame(seen, tool, stages.config, refine=seen.refine)  # while the first move travels
        cpu_refine = time.process_time() - c3
        refine_ms = (time.monotonic() - t3) * 1e3
        run.refined += refined.refined
        run.retargets += int(refined.target is None or refined.target.index != choice.target.index)
    sm = seen.stage_ms  # letterbox, infer, nms, locate (the coarse pass), from the loop's own timing
    ms.update(letterbox=sm["letterbox"], infer=sm["infer"], nms=sm["nms"], locate=sm["locate"],
              plan=(t2 - t1) * 1e3, link=(t3 - t2) * 1e3, refine=refine_ms)
    cpu.update({"detect+coarse": (c_plan - cpu["t_rect"]) * 1e3, "refine": cpu_refine * 1e3,
                "plan": (c2 - c_plan) * 1e3, "link": (c3 - c2) * 1e3, "e2e": (c3 - cpu["t0"]) * 1e3})
    run.detections += len(seen.dets)
    run.located += int(np.asarray(seen.ok).sum())
    return seq


def _record(run: Run, ms: dict, t_start: float) -> None:
    run.e2e_ms.append((ms["t_end"] - t_start) * 1e3)
    run.to_write_ms.append((ms["t_write"] - t_start) * 1e3)
    for name in STAGES:
        run.stage_ms[name].append(ms[name])
    if ms["refine"] > 0:
        run.refine_ms.append(ms["refine"])
    if not run.overlap:  # with a second thread, process CPU time mixes two frames
        for name in CPU_SPANS if ms["cpu_spans"] else ("e2e", "refine"):
            if name != "refine" or ms["refine"] > 0:
                run.cpu_ms[name].append(ms["cpu"][name])


def _wait_motion(stages: Stages, seq: int | None) -> float:
    """Let the (fast) emulated motion finish, outside the timed spans; returns the seconds it took."""
    if seq is None:
        return 0.0
    t0 = time.monotonic()
    stages.link.wait_motion_done(timeout_s=MOTION_WAIT_S, seq=seq, check=False)
    return time.monotonic() - t0


def _bare(stages: Stages, run: Run) -> float:
    """Two bare inferences of the loop's session on the input blob of the frame just run, the second timed;
    the wall seconds of both.

    The first only brings the machine back from the frame's motion wait: timed, a run right after that idle
    wait was 0.15-0.26 ms slower at p50 than the loop's own inference, a floor that flattered the ratio by
    about 1 %. The second runs right after an inference, as a tight loop of `session.run` does.
    """
    detector = stages.perception.detector
    t_first = time.monotonic()
    detector.infer(detector.input_blob)
    c0, t0 = time.process_time(), time.monotonic()
    detector.infer(detector.input_blob)
    t1 = time.monotonic()
    run.bare_ms.append((t1 - t0) * 1e3)
    run.bare_cpu_ms.append((time.process_time() - c0) * 1e3)
    return t1 - t_first


def run_frames(stages: Stages, capture: Capture, n_frames: int, overlap: bool = False,
               paired_bare: bool = False, cpu_spans: bool = False) -> Run:
    """Process n_frames frames one after another (or with capture+rectify in a second thread).

    paired_bare: after each frame, bare inference (Run.bare_ms, see _bare; outside every span and the FPS), so
    the floor is sampled at the same moments as the frames: on a VM whose speed drifts by a third within
    minutes, blocks of bare inference between blocks of frames gave overhead ratios 1.09-1.17 for one build.
    (Not with overlap, whose second thread would run beside it.)

    cpu_spans: also the CPU time of each span inside end-to-end (Run.cpu_ms). Each reading is a system call
    (CLOCK_PROCESS_CPUTIME_ID has no vDSO path), 3-12 us after an inference, and five of them sit inside the
    span they would measure; without it only end-to-end's CPU is read, at its two ends, outside it.
    """
    if overlap and paired_bare:
        raise BenchError("paired bare inference needs the sequential loop (overlap=False)")
    run = Run(overlap=overlap)
    if overlap:
        return _run_overlapped(stages, capture, n_frames, run)
    untimed = 0.0
    t_begin = time.monotonic()
    for _ in range(n_frames):
        _frame, pair, t_start, ms = _capture(capture, stages, cpu_spans)
        seq = _rest(stages, pair, ms, run)
        _record(run, ms, t_start)
        untimed += _wait_motion(stages, seq)
        if paired_bare:
            untimed += _bare(stages, run)
    run.wall_s = time.monotonic() - t_begin - untimed
    return run


def _run_overlapped(stages: Stages, capture: Capture, n_frames: int, run: Run) -> Run:
    ready: queue.Queue = queue.Queue(maxsize=1)
    stop = threading.Event()
    failure: list[BaseException] = []

    def producer() -> None:
        try:
            for _ in range(n_frames):
                item = _capture(capture, stages)
                while not stop.is_set():
                    try:
                        ready.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
        except BaseException as exc:  # handed to the main thread, which re-raises it
            failure.append(exc)
            ready.put(None)

    thread = threading.Thread(target=producer, name="bench-prefetch", daemon=True)
    untimed = 0.0
    t_begin = time.monotonic()
    thread.start()
    try:
        for _ in range(n_frames):
            item = ready.get()
            if item is None:
                raise failure[0]
            _frame, pair, t_start, ms = item
            seq = _rest(stages, pair, ms, run)
            _record(run, ms, t_start)
            untimed += _wait_motion(stages, seq)
    finally:
        stop.set()
        thread.join(timeout=5)
    run.wall_s = time.monotonic() - t_begin - untimed
    return run
