"""sd_notify against a real AF_UNIX datagram socket: READY, watchdog cadence, a hang, STOPPING on SIGTERM."""

from __future__ import annotations

import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import pytest

from edge_runtime.sdnotify import Notifier, WatchdogPacer

ROOT = Path(__file__).resolve().parents[2]
PERIOD_S = 0.2  # WATCHDOG_USEC for the worker tests: pings due every 0.1 s
FRAME_S = 0.01


class Receiver:
    """A stand-in for systemd's notify socket: records (monotonic receive time, message) pairs."""

    def __init__(self, abstract: bool = False):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        if abstract:
            name = f"coldpick-test-{os.getpid()}-{id(self)}"
            self.sock.bind(b"\0" + name.encode())
            self.env_value = "@" + name
            self._dir = None
        else:
            self._dir = tempfile.mkdtemp(prefix="cpnotify-", dir="/tmp")  # short: sun_path is 108 bytes
            path = os.path.join(self._dir, "notify")
            self.sock.bind(path)
            self.env_value = path
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def wait_for(self, text: str, timeout_s: float = 10.0) -> float:
        """The receive time of the first message containing `text` line, waiting for it to come."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, msg in list(self.messages):
                if text in msg.split("\n"):
                    return t
            time.sleep(0.01)
        raise AssertionError(f"no {text!r} within {timeout_s} s; got {[m for _, m in self.messages]}")

    def times_of(self, text: str) -> list[float]:
        return [t for t, msg in list(self.messages) if text in msg.split("\n")]

    def close(self):
        self._stop.set()
        self._thread.join()
        self.sock.close()
        if self._dir:
            os.unlink(self.env_value)
            os.rmdir(self._dir)


@pytest.fixture
def receiver():
    r = Receiver()
    yield r
    r.close()


# A real worker loop built like the edge loop: start-up, READY, then frames with progress() after each one.
# argv: hang_after_frames hang_s (hang_s < 0: hang forever).
WORKER = textwrap.dedent(
    """
    import signal, sys, threading, time
    from edge_runtime.sdnotify import Notifier
    hang_after, hang_s = int(sys.argv[1]), float(sys.argv[2])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    notifier = Notifier.from_env()
    time.sleep(0.3)  # start-up: model load, handshake, first frame
    notifier.ready("worker up")
    frame = 0
    while not stop.is_set():
        time.sleep(FRAME_S)  # one frame's work
        frame += 1
        if frame == hang_after:
            threading.Event().wait(None if hang_s < 0 else hang_s)  # the injected hang: no frames come out
        notifier.progress()
        if frame % 25 == 0:
            notifier.status(f"frames {frame}")
    notifier.stopping("stopping on SIGTERM")
    notifier.close()
    """
).replace("FRAME_S", repr(FRAME_S))


def _start_worker(receiver: Receiver, hang_after: int, hang_s: float) -> tuple[subprocess.Popen, float]:
    env = dict(os.environ, NOTIFY_SOCKET=receiver.env_value, WATCHDOG_USEC=str(int(PERIOD_S * 1e6)))
    env.pop("WATCHDOG_PID", None)
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-c", WORKER, str(hang_after), str(hang_s)], env=env, cwd=ROOT)
    return proc, t0


def test_ready_after_startup_then_pings_at_half_the_period_and_a_hang_stops_them(receiver):
    hang_s = 1.0
    proc, t0 = _start_worker(receiver, hang_after=40, hang_s=hang_s)
    try:
        t_ready = receiver.wait_for("READY=1")
        assert t_ready - t0 >= 0.3, "READY came before start-up finished"
        assert not receiver.times_of("WATCHDOG=1") or receiver.times_of("WATCHDOG=1")[0] > t_ready
        # 40 frames, a 1 s hang, then frames again: wait for pings to resume after the hang.
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            pings = receiver.times_of("WATCHDOG=1")
            gaps = [b - a for a, b in zip(pings, pings[1:])]
            if any(g >= hang_s for g in gaps) and len(pings) - 1 - gaps.index(max(gaps)) >= 8:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    pings = receiver.times_of("WATCHDOG=1")
    gaps = [b - a for a, b in zip(pings, pings[1:])]
    i_hang = gaps.index(max(gaps))
    # The hang: not one ping for the whole hang, which is longer than systemd's period.
    assert max(gaps) >= hang_s > PERIOD_S
    steady = gaps[:i_hang] + gaps[i_hang + 1 :]
    assert len(steady) >= 8, gaps
    # Cadence: never faster than half the period (minus receive jitter), and typically about half of it.
    assert min(steady) >= PERIOD_S / 2 - 0.02, steady
    assert PERIOD_S / 2 - 0.01 <= statistics.median(steady) <= PERIOD_S / 2 + 0.05, steady
    assert max(steady) < PERIOD_S, "a ping came too late for systemd even without a hang"
    assert any(msg.startswith("STATUS=frames ") for _, msg in receiver.messages)
    t_stop = receiver.wait_for("STOPPING=1")
    assert t_stop > pings[-1] - 0.02


def test_a_loop_that_hangs_for_good_is_killed_by_the_watchdog(receiver):
    """The test plays systemd: no ping within WATCHDOG_USEC -> SIGABRT (systemd's WatchdogSignal)."""
    proc, _ = _start_worker(receiver, hang_after=30, hang_s=-1)
    try:
        receiver.wait_for("READY=1")
        fired_at = None
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and proc.poll() is None:
            pings = receiver.times_of("WATCHDOG=1")
            if pings and time.monotonic() - pings[-1] > PERIOD_S:
                fired_at = time.monotonic()
                proc.send_signal(signal.SIGABRT)
                break
            time.sleep(0.01)
        assert fired_at is not None, "the hung worker kept pinging (or never pinged)"
        assert proc.wait(10) == -signal.SIGABRT
    finally:
        if proc.poll() is None:
            proc.kill()
    pings = receiver.times_of("WATCHDOG=1")
    # About 30 frames of 10 ms were processed before the hang, so pings ran for ~0.3 s, then stopped.
    assert len(pings) >= 2
    assert fired_at - pings[-1] > PERIOD_S
    assert not receiver.times_of("STOPPING=1")


def test_unset_notify_socket_makes_every_call_a_no_op():
    notifier = Notifier.from_env({})
    assert not notifier.enabled
    assert notifier.ready("x") is False
    assert notifier.status("x") is False
    assert notifier.progress() is False
    assert notifier.watchdog() is False
    assert notifier.stopping() is False
    assert (notifier.sent, notifier.errors) == (0, 0)


def test_abstract_socket():
    receiver = Receiver(abstract=True)
    try:
        assert receiver.env_value.startswith("@")
        notifier = Notifier.from_env({"NOTIFY_SOCKET": receiver.env_value})
        assert notifier.ready("up\nand running")
        assert notifier.status("picks 3 ok, 9.8 FPS")
        receiver.wait_for("READY=1")
        receiver.wait_for("STATUS=picks 3 ok, 9.8 FPS")
        ready_msg = next(m for _, m in receiver.messages if "READY=1" in m)
        assert ready_msg == "READY=1\nSTATUS=up and running"  # a newline in STATUS must not start a new key
        notifier.close()
    finally:
        receiver.close()


def test_send_failure_is_counted_not_raised(tmp_path, caplog):
    notifier = Notifier.from_env({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    assert notifier.enabled
    assert notifier.ready() is False
    assert notifier.status("x") is False
    assert (notifier.sent, notifier.errors) == (0, 2)
    assert "sd_notify" in caplog.text


def test_unsupported_address_is_refused_with_a_warning(caplog):
    notifier = Notifier.from_env({"NOTIFY_SOCKET": "vsock:2:1234"})
    assert not notifier.enabled
    assert "vsock" in caplog.text


def test_pacer_reads_the_watchdog_environment():
    pid = os.getpid()
    assert WatchdogPacer.from_env({}).enabled is False
    assert WatchdogPacer.from_env({"WATCHDOG_USEC": "30000000"}).interval_s == 15.0
    assert WatchdogPacer.from_env({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": str(pid)}).enabled
    assert not WatchdogPacer.from_env({"WATCHDOG_USEC": "30000000", "WATCHDOG_PID": str(pid + 1)}).enabled
    assert not WatchdogPacer.from_env({"WATCHDOG_USEC": "soon"}).enabled
    assert not WatchdogPacer.from_env({"WATCHDOG_USEC": "0"}).enabled


def test_pacer_is_due_every_half_period():
    pacer = WatchdogPacer(10.0)
    assert pacer.due(100.0)  # nothing sent yet
    pacer.mark(100.0)
    assert not pacer.due(104.9)
    assert pacer.due(105.0)
    assert not WatchdogPacer(None).due(1e9)


def test_progress_pings_only_when_due(receiver):
    notifier = Notifier(receiver.env_value, WatchdogPacer(10.0))
    assert notifier.progress()  # the first one goes out
    assert not notifier.progress()  # half the period has not passed
    assert notifier.pings == 1
    receiver.wait_for("WATCHDOG=1")
    time.sleep(0.1)
    assert len(receiver.times_of("WATCHDOG=1")) == 1
    notifier.close()


# ---- the real edge loop and the real `coldpick run` --------------------------------------------------------


@pytest.fixture(scope="module")
def blank_model(tmp_path_factory) -> Path:
    """A bare yolov5-format ONNX (stride + names only) that sees nothing: the loop runs frames, never picks."""
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    graph = helper.make_graph(
        [helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
         helper.make_node("Mul", ["m", "zero"], ["z"]),
         helper.make_node("Add", ["z", "boxes"], ["output0"])],
        "blank",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 64, 64])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 4, 6])],
        [numpy_helper.from_array(np.zeros((), np.float32), "zero"),
         numpy_helper.from_array(np.zeros((1, 4, 6), np.float32), "boxes")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.helper.set_model_props(model, {"stride": "32", "names": "{0: 'carton'}"})
    path = tmp_path_factory.mktemp("blank") / "blank.onnx"
    onnx.save(model, str(path))
    return path


def _gaps(times: list[float]) -> list[float]:
    return [b - a for a, b in zip(times, times[1:])]


def test_the_edge_loop_pings_only_while_frames_flow_and_a_hung_stage_stops_it(receiver, blank_model):
    """The real loop (sim camera, model, emulator on a pty): a ping goes out at the first frame after half
    the period, and a stage that hangs stops the pings while the link's own threads run on."""
    from contextlib import ExitStack

    from edge_runtime.config import load_config
    from edge_runtime.run_cli import build_loop

    period_s, hang_s, hang_at, frames = 2.0, 3.0, 8, 20
    config = load_config(overrides={"model.path": str(blank_model), "link.emulator_time_scale": 25.0,
                                    "service.status_interval_s": 0.5})
    notifier = Notifier(receiver.env_value, WatchdogPacer(period_s))
    frame_t: list[float] = []  # when each frame reached perception
    hang = {}
    with ExitStack() as stack:
        loop = build_loop(config, stack, threading.Event(), notifier)
        perceive = loop.perceive

        def perceive_then_hang(frame):
            frame_t.append(time.monotonic())
            if len(frame_t) == hang_at:  # the injected hang, inside the loop thread
                hang.update(t0=time.monotonic(), tx0=loop.link.stats.frames_tx)
                time.sleep(hang_s)
                hang.update(t1=time.monotonic(), tx1=loop.link.stats.frames_tx)
            return perceive(frame)

        loop.perceive = perceive_then_hang
        loop.run(frames=frames)
    t_ready = receiver.wait_for("READY=1")
    pings = receiver.times_of("WATCHDOG=1")
    assert t_ready < frame_t[1] and all(t > t_ready - 0.01 for t in pings), "READY after the first frame, pings after it"
    assert not [t for t in pings if hang["t0"] + 0.02 < t < hang["t1"] - 0.02], "a ping while the loop hung"
    assert hang["tx1"] - hang["tx0"] >= hang_s / 0.1 / 2, "the link's heartbeat thread stopped too"
    after = [t for t in pings if t > hang["t1"]]
    assert after, "pings did not resume after the hang"
    frame_gap_s = max(g for g in _gaps(frame_t) if g < hang_s)  # the slowest frame, hang excluded
    for a, b in zip(pings, pings[1:]):
        assert b - a >= period_s / 2 - 0.02, "pinged faster than every half period"
        if not a < hang["t0"] < b:
            assert b - a <= period_s / 2 + frame_gap_s + 0.1, "a due ping waited longer than one frame"
    status = [m for _, m in receiver.messages if m.startswith("STATUS=picks ")]
    assert status and all(" FPS" in m for m in status), status
    notifier.close()


def test_coldpick_run_under_a_notify_socket(receiver, blank_model, tmp_path):
    """`coldpick run` as systemd starts it: READY, pings never faster than half WATCHDOG_USEC that stop
    while the camera is unplugged (frames stop flowing), STATUS with picks and FPS, STOPPING on SIGTERM, exit 0."""
    from edge_runtime.config import load_config, to_toml

    period_s, dropout_s = 1.2, 6.0  # no frame on this box takes 6 s, so a 6 s silence is the dropout
    config = load_config(overrides={
        "model.path": str(blank_model), "link.emulator_time_scale": 25.0, "service.status_interval_s": 0.5,
        # 40 reads in: the grab thread reads ahead of the loop, so after 6 reads the camera went away right
        # after READY, before the first WATCHDOG=1, and the silence fell outside the ping gaps measured below.
        "source.url": f"sim?dropout_after=40&dropout_s={dropout_s}", "source.read_timeout_s": 0.3})
    path = tmp_path / "coldpick.toml"
    path.write_text(to_toml(config))
    env = dict(os.environ, NOTIFY_SOCKET=receiver.env_value, WATCHDOG_USEC=str(int(period_s * 1e6)))
    env.pop("WATCHDOG_PID", None)
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "edge_runtime.cli", "run", "--config", str(path)], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_ready = receiver.wait_for("READY=1", timeout_s=120)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # until the dropout is over and pings have come again
            pings = receiver.times_of("READY=1")[:1] + receiver.times_of("WATCHDOG=1")  # armed at READY
            gaps = _gaps(pings)
            if gaps and max(gaps) >= dropout_s - 0.5 and len(pings) - 1 - gaps.index(max(gaps)) >= 2:
                break
            time.sleep(0.05)
        t_term = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert t_ready - t0 > 0.5 and "READY=1\nSTATUS=picking: model loaded, link up, first frame processed" in \
        [m for _, m in receiver.messages]
    # systemd arms the watchdog at READY, so the silence may start right after it (the grab thread reads ahead
    # of the loop, and the camera can go away before the first WATCHDOG=1)
    alive = receiver.times_of("READY=1")[:1] + receiver.times_of("WATCHDOG=1")
    assert max(_gaps(alive)) >= dropout_s - 0.5, _gaps(alive)  # the camera was silent: no pings
    assert "virtual camera unplugged" in err or "no frame" in err
    gaps = _gaps(receiver.times_of("WATCHDOG=1"))
    assert min(gaps) >= period_s / 2 - 0.03, gaps
    assert any(m.startswith("STATUS=picks 0 ok 0 failed, ") and " FPS" in m for _, m in receiver.messages)
    assert receiver.wait_for("STOPPING=1") >= t_term and "SIGTERM received" in err
