"""A real console server on a free loopback port, with a users file, an audit file and an HTTP client."""

from __future__ import annotations

import http.client
from contextlib import ExitStack
import json
import threading
import time
import urllib.parse
from dataclasses import dataclass, field

import numpy as np
import pytest

from console.auth import hash_password
from console.session import free_port
from console.bridge import Command, ConsoleBridge, Snapshot
from console.config import ConsoleSettings
from console.server import ConsoleServer

USER, PASSWORD = "alice", "correct horse battery"
# Cheap scrypt for tests (the format and checks are the same; only the cost differs).
FAST_HASH = {"n": 2**10, "r": 8, "p": 1}
SCENE_SEED = 8  # 15 cartons in view, every face measurable
WATCHDOG_S = 3.0


class Client:
    """A raw HTTP client that keeps the session cookie and sends exactly the headers a test asks for."""

    def __init__(self, url: str):
        parts = urllib.parse.urlsplit(url)
        self.host, self.port = parts.hostname, parts.port
        self.cookie: str | None = None
        self.csrf: str | None = None

    def request(self, method: str, path: str, body=None, headers=None, *, cookie=True, raw: bytes | None = None):
        conn = http.client.HTTPConnection(self.host, self.port, timeout=60)  # a loaded machine renders slowly
        hdrs = dict(headers or {})
        if cookie and self.cookie:
            hdrs["Cookie"] = self.cookie
        data = raw
        if body is not None:
            data = json.dumps(body).encode()
            hdrs.setdefault("Content-Type", "application/json")
        conn.request(method, path, body=data, headers=hdrs)
        resp = conn.getresponse()
        payload = resp.read()
        conn.close()
        set_cookie = resp.getheader("Set-Cookie")
        if set_cookie:
            self.cookie = set_cookie.split(";")[0]
        return resp, payload

    def json(self, method: str, path: str, body=None, headers=None, **kw):
        resp, payload = self.request(method, path, body, headers, **kw)
        return resp.status, (json.loads(payload) if payload and resp.getheader("Content-Type") == "application/json" else None), resp

    def login(self, user: str = USER, password: str = PASSWORD):
        status, body, resp = self.json("POST", "/api/login", {"user": user, "password": password})
        if status == 200:
            self.csrf = body["csrf"]
        return status, body, resp

    def command(self, cmd: dict, *, csrf: str | None | bool = True):
        headers = {}
        token = self.csrf if csrf is True else csrf
        if token:
            headers["X-CSRF-Token"] = token
        return self.json("POST", "/api/command", cmd, headers)


@dataclass
class RecordingLoop:
    """The loop's side of the seam, run on its own thread: dispatches commands and records what it ran."""

    bridge: ConsoleBridge
    ran: list[Command] = field(default_factory=list)
    mode: str = "auto"
    stop: threading.Event = field(default_factory=threading.Event)

    def handle(self, cmd: Command) -> str:
        self.ran.append(cmd)
        if cmd.action == "mode":
            self.mode = cmd.args["mode"]
        return f"{cmd.action} done"

    def run(self) -> None:
        frame = np.full((720, 1280, 3), 60, np.uint8)
        dets = np.array([[100, 100, 300, 260, 0.9, 0]], np.float32)
        xyz = np.array([[1.0, 2.0, 1.5]])
        seq = 0
        while not self.stop.is_set():
            seq += 1
            self.bridge.publish(Snapshot(seq=seq, t_capture=time.monotonic(), frame_bgr=frame, dets=dets,
                                         xyz_world_m=xyz, mode=self.mode, stage_ms={"infer": 10.0}))
            self.bridge.dispatch(self.handle)
            time.sleep(0.02)


@pytest.fixture
def users_file(tmp_path):
    path = tmp_path / "users"
    path.write_text(f"{USER}:{hash_password(PASSWORD, **FAST_HASH)}\n")
    return path


@pytest.fixture
def console_env(tmp_path, users_file):
    """A running server, a recording loop thread, and the audit file path; torn down after the test."""
    from console.auth import load_users

    settings = ConsoleSettings(enabled=True, port=0, users_file=str(users_file),
                               audit_log=str(tmp_path / "audit.jsonl"), control_rate_per_s=2.0, control_burst=4,
                               login_rate_per_min=60.0, login_burst=5, command_timeout_s=2.0)
    bridge = ConsoleBridge()
    loop = RecordingLoop(bridge)
    thread = threading.Thread(target=loop.run, daemon=True)
    thread.start()
    server = ConsoleServer(settings, bridge, load_users(users_file)).start()
    try:
        yield Env(server, loop, Client(server.url), tmp_path / "audit.jsonl", server.url)
    finally:
        loop.stop.set()
        thread.join(2)
        server.close()


@dataclass
class Env:
    """What a console test works with: the server, the loop thread, a client and the audit file."""

    server: ConsoleServer | None  # None when the loop's own glue started it (EdgeLoopUnderTest)
    loop: object  # RecordingLoop or EdgeLoopUnderTest
    client: Client
    audit_path: object
    url: str = ""
    user: str = USER
    password: str = PASSWORD

    def new_client(self) -> Client:
        return Client(self.url)

    def audit(self) -> list[dict]:
        return [json.loads(line) for line in self.audit_path.read_text().splitlines()]


@dataclass
class Frame:
    """What the loop needs of a capture frame."""

    left: np.ndarray
    right: np.ndarray
    t_capture: float
    seq: int
    truth: list


class RenderedStereoSource:
    """One synthetic scene from sim.stereo, fresh sensor noise per frame, paced at the camera's rate."""

    def __init__(self, seed: int, fps: float):
        from sim.effects import Conditions
        from sim.rig import StereoRig
        from sim.scene import generate_scene
        from sim.stereo import StereoCamera, render_stereo

        rig = StereoRig.zed2i()
        self.render = render_stereo(rig, generate_scene(rig, seed))
        rng = np.random.default_rng(seed)
        self.camera = StereoCamera(rig, self.render, Conditions.sample(rng), lens_seed=seed)
        self.rng = rng
        self.period_s = 1.0 / fps
        self.seq = 0
        self.t_next = time.monotonic()

    def next_frame(self, timeout_s: float) -> Frame:
        pause = self.t_next - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        self.t_next = max(time.monotonic(), self.t_next + self.period_s)
        left, right = self.camera.capture(self.rng)
        self.seq += 1
        return Frame(left, right, time.monotonic(), self.seq, self.render.truth)

    def close(self) -> None:
        pass


class TruthPerception:
    """edge_runtime.loop.Perception with the sim's ground-truth boxes in place of the ONNX detector.

    Rectification and stereo localization are the real stages; there is no trained model to run in a unit
    test, and the console shows whatever detections the loop publishes.
    """

    def __init__(self, calibration):
        from edge_runtime.locate import Locator
        from edge_runtime.rectify import Rectifier

        self.rectifier = Rectifier(calibration)
        self.locator = Locator(calibration)

    def dets(self, truth) -> np.ndarray:
        """(M, 6) xyxy_px, conf, cls in rectified pixels from the sim's per-carton truth (unignored only)."""
        rows = []
        for t in truth:
            if t.left.ignore or not np.isfinite(t.left.xyxy_px).all():
                continue
            x1, y1, x2, y2 = t.left.xyxy_px
            corners = self.rectifier.raw_to_rect_px(np.array([[x1, y1], [x2, y1], [x1, y2], [x2, y2]]))
            (u1, v1), (u2, v2) = corners.min(axis=0), corners.max(axis=0)
            rows.append([u1, v1, u2, v2, 1.0, 0])
        return np.array(rows, np.float32).reshape(-1, 6)

    def __call__(self, frame):
        from edge_runtime.loop import Seen

        stage_ms = {}
        t = time.monotonic()
        left_rect, right_rect = self.rectifier.rectify(frame.left, frame.right)
        stage_ms["rectify"] = (time.monotonic() - t) * 1e3
        dets = self.dets(frame.truth)
        t = time.monotonic()
        located = self.locator.locate(left_rect, right_rect, dets)
        stage_ms["locate"] = (time.monotonic() - t) * 1e3
        return Seen(dets, located.xyz_world_m, located.confidence, np.asarray(located.ok, bool), stage_ms,
                    left_rect=left_rect)


class EdgeLoopUnderTest:
    """edge_runtime.loop.EdgeLoop with the console attached exactly as `coldpick run` does, on a thread."""

    def __init__(self, console: dict, time_scale: float = 20.0):
        from calib.calibfile import load_or_default
        from edge_runtime.capture import CaptureStats, open_capture
        from edge_runtime.config import load_config
        from edge_runtime.loop import EdgeLoop
        from edge_runtime.run_cli import attach_console, wire_sim_to_emulator
        from firmware_protocol.emulator import EmulatorOptions
        from firmware_protocol.link import open_link
        from firmware_protocol.mcu import McuConfig

        # A scene of its own: a wide stack with faces the locator measures (the default demo seed may change).
        overrides = {"link.emulator_time_scale": time_scale, "source.seed": SCENE_SEED,
                     **{f"console.{k}": v for k, v in console.items()}}
        self.config = cfg = load_config(overrides=overrides)
        self.stack = ExitStack()
        # The MCU watchdog widened from 0.5 s: on a loaded machine a starved test process (the emulator shares
        # it) must not trip it mid-test. The watchdog has its own tests in tests/firmware_protocol.
        self.link = open_link(f"emu?time_scale={cfg.link.emulator_time_scale}",
                              emulator_options=EmulatorOptions(config=McuConfig(watchdog_s=WATCHDOG_S)))
        self.stack.callback(self.link.close)
        try:
            self.capture = open_capture("sim", cfg.source)
            wire_sim_to_emulator(self.capture.backend.stack, self.link.emulator)
        except ModuleNotFoundError:  # sim.live not landed yet: the same renderer, one scene, noise per frame
            self.capture = RenderedStereoSource(seed=cfg.source.seed, fps=cfg.source.fps)
            self.capture.stats = CaptureStats()
        self.stack.callback(self.capture.close)
        self.stop = threading.Event()
        perception = TruthPerception(load_or_default(cfg.stereo.calibration))
        self.loop = EdgeLoop(cfg, self.capture, self.link, perception, stop=self.stop)
        attach_console(self.loop, cfg, self.stack)
        self.bridge, self.control = self.loop.bridge, self.loop.control
        self.report = None
        self._thread = threading.Thread(target=self._run, name="edge-loop", daemon=True)

    def _run(self) -> None:
        self.report = self.loop.run()

    def start(self) -> "EdgeLoopUnderTest":
        self._thread.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self._thread.join(30)
        self.stack.close()


def _real_loop_env(tmp_path, users_file, time_scale: float):
    port = free_port()
    audit = tmp_path / "audit.jsonl"
    loop = EdgeLoopUnderTest({"enabled": True, "port": port, "users_file": str(users_file),
                              "audit_log": str(audit), "command_timeout_s": 30.0}, time_scale=time_scale)
    loop.start()
    url = f"http://127.0.0.1:{port}/"
    env = Env(None, loop, Client(url), audit, url)
    env.link, env.control, env.bridge = loop.link, loop.control, loop.bridge
    try:
        yield env
    finally:
        loop.close()
        assert loop.report is not None and loop.report.stop_reason.startswith("stopped"), loop.report


@pytest.fixture
def real_loop_console(tmp_path, users_file):
    """The console of a real EdgeLoop (emulator over a pty, mechanics 20x): Env plus .link (.link.emulator),
    .control and .bridge."""
    yield from _real_loop_env(tmp_path, users_file, time_scale=20.0)


@pytest.fixture
def real_time_loop_console(tmp_path, users_file):
    """The same with the emulator's mechanics in real time, for motions long enough to watch."""
    yield from _real_loop_env(tmp_path, users_file, time_scale=1.0)
