"""A browser's traffic without the browser, in its own process: the console bench's stand-in for a remote operator.

It logs in and then asks for exactly what console.js asks for: the video as a long-poll of one JPEG per
request, the state as a long-poll and the server clock now and then. It decodes nothing and draws nothing, so
the edge box pays only for serving it, as it does for an operator's browser on another machine. Both
processes read the same CLOCK_MONOTONIC, so the delay from capture to a received JPEG needs no clock sync.

    python -m console.viewer http://127.0.0.1:8088/ alice < password     # stats as JSON when stdin closes
"""

from __future__ import annotations

import http.client
import json
import sys
import threading
import time
import urllib.parse
from typing import Any

STATE_GAP_S = 0.1  # console.js asks for the state again this soon after an answer (a long-poll)
TIME_PERIOD_S = 10.0  # and the server clock this often


class Viewer:
    """Logged-in HTTP traffic like one console page; `frames` and `delays_ms` are what it received."""

    def __init__(self, url: str, user: str, password: str):
        parts = urllib.parse.urlsplit(url)
        self.host, self.port = parts.hostname, parts.port
        self.stop = threading.Event()
        self.frames = 0
        self.bytes = 0
        self.states = 0
        self.errors = 0
        self.delays_ms: list[float] = []
        self._cookie = ""
        self._login(user, password)

    def _conn(self) -> http.client.HTTPConnection:
        return http.client.HTTPConnection(self.host, self.port, timeout=10)

    def _login(self, user: str, password: str) -> None:
        conn = self._conn()
        conn.request("POST", "/api/login", json.dumps({"user": user, "password": password}),
                     {"Content-Type": "application/json"})
        resp = conn.getresponse()
        resp.read()
        if resp.status != 200:
            raise RuntimeError(f"viewer: login refused ({resp.status})")
        self._cookie = resp.getheader("Set-Cookie", "").split(";")[0]
        conn.close()

    def video(self) -> None:
        """Long-poll frames on one keep-alive connection, as the page's frame loop does."""
        conn, seq = self._conn(), -1
        while not self.stop.is_set():
            try:
                conn.request("GET", f"/api/frame?after={seq}", headers={"Cookie": self._cookie})
                resp = conn.getresponse()
                body = resp.read()
            except (OSError, http.client.HTTPException):
                self.errors += 1
                conn.close()
                conn = self._conn()
                time.sleep(0.2)
                continue
            if resp.status != 200:
                continue
            now = time.monotonic()
            # The first answer is whatever frame was newest when the viewer came: maybe an old one.
            if seq >= 0:
                self.delays_ms.append((now - float(resp.getheader("X-Capture-T"))) * 1e3)
            seq = int(resp.getheader("X-Frame-Seq"))
            self.frames += 1
            self.bytes += len(body)
        conn.close()

    def panels(self) -> None:
        """Long-poll the state (and now and then the clock), as the page's state loop does."""
        conn, after, version, t_time = self._conn(), 0, -1, 0.0
        while not self.stop.wait(STATE_GAP_S):
            try:
                if time.monotonic() - t_time > TIME_PERIOD_S:
                    for _ in range(5):
                        conn.request("GET", "/api/time", headers={"Cookie": self._cookie})
                        conn.getresponse().read()
                    t_time = time.monotonic()
                conn.request("GET", f"/api/state?after={version}&events_after={after}", headers={"Cookie": self._cookie})
                state = json.loads(conn.getresponse().read())
                after = max([after] + [e["n"] for e in state.get("events", [])])
                version = state["version"]
                self.states += 1
            except (OSError, http.client.HTTPException, ValueError):
                self.errors += 1
                conn.close()
                conn = self._conn()
        conn.close()

    def run_until(self, done: threading.Event) -> dict[str, Any]:
        """Run both loops until `done` is set; returns what was received."""
        t0 = time.monotonic()
        threads = [threading.Thread(target=f, daemon=True) for f in (self.video, self.panels)]
        for t in threads:
            t.start()
        done.wait()
        self.stop.set()
        for t in threads:
            t.join(5)
        return {"frames": self.frames, "bytes": self.bytes, "states": self.states, "errors": self.errors,
                "seconds": time.monotonic() - t0, "delays_ms": self.delays_ms}


def main(argv: list[str]) -> int:
    """`python -m console.viewer URL USER`: password on stdin's first line; stats on stdout when stdin closes."""
    url, user = argv
    password = sys.stdin.readline().rstrip("\n")
    viewer = Viewer(url, user, password)
    print("watching", flush=True)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    print(json.dumps(viewer.run_until(done)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
