"""A real console server on a free loopback port, with a users file, an audit file and an HTTP client."""

from __future__ import annotations

import http.client
import json
import threading
import time
import urllib.parse
from dataclasses import dataclass, field

import numpy as np
import pytest

from console.auth import hash_password
from console.bridge import Command, ConsoleBridge, Snapshot
from console.config import ConsoleSettings
from console.server import ConsoleServer

USER, PASSWORD = "alice", "correct horse battery"
# Cheap scrypt for tests (the format and checks are the same; only the cost differs).
FAST_HASH = {"n": 2**10, "r": 8, "p": 1}


class Client:
    """A raw HTTP client that keeps the session cookie and sends exactly the headers a test asks for."""

    def __init__(self, url: str):
        parts = urllib.parse.urlsplit(url)
        self.host, self.port = parts.hostname, parts.port
        self.cookie: str | None = None
        self.csrf: str | None = None

    def request(self, method: str, path: str, body=None, headers=None, *, cookie=True, raw: bytes | None = None):
        conn = http.client.HTTPConnection(self.host, self.port, timeout=10)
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
        yield Env(server, loop, Client(server.url), tmp_path / "audit.jsonl")
    finally:
        loop.stop.set()
        thread.join(2)
        server.close()


@dataclass
class Env:
    """What a console test works with: the server, the loop thread, a client and the audit file."""

    server: ConsoleServer
    loop: RecordingLoop
    client: Client
    audit_path: object
    user: str = USER
    password: str = PASSWORD

    def new_client(self) -> Client:
        return Client(self.server.url)

    def audit(self) -> list[dict]:
        return [json.loads(line) for line in self.audit_path.read_text().splitlines()]
