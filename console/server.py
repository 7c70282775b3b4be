"""The console's HTTP server, in the edge process: stdlib `http.server`, one thread per connection.

Why the stdlib: the console serves one or two operators, a dozen small JSON routes and a JPEG
long-poll, so a framework would add a dependency (and its updates) to the edge box for nothing it
needs; TLS, HTTP/2 and public exposure belong to the reverse proxy in front (docs/console.md).

Routes (everything under /api except login and session needs a valid session cookie):

    GET  /                      the page (login form until authenticated)
    GET  /static/<file>         console.js, console.css
    GET  /api/session           {"authenticated", "user", "csrf"}
    POST /api/login             {"user", "password"} -> session cookie (HttpOnly, SameSite=Strict)
    POST /api/logout
    GET  /api/state?after=V&events_after=N   detections, queue, timings, link, MCU, events (JSON); waits
                                up to STATE_POLL_S for a change after version V (a long-poll)
    GET  /api/frame?after=SEQ          the next annotated JPEG (long-poll), stamped with capture time
    GET  /api/time                     the server's monotonic clock, for the page's delay measurement
    POST /api/command           {"action": ...} -> the loop's verdict; CSRF header + rate limit
    POST /api/client-stats      the page's measured video delay and frame rate

Every POST needs `Content-Type: application/json` (a cross-site form cannot send it without a CORS
preflight, which this server never grants), a same-origin `Origin` when the browser sends one, and,
once logged in, the session's `X-CSRF-Token`.
"""

from __future__ import annotations

import http.cookies
import json
import logging
import math
import threading
import time
import urllib.parse
from dataclasses import asdict, is_dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

import numpy as np

from console.audit import AuditLog
from console.auth import Authenticator, Session, SessionStore, csrf_ok
from console.bridge import URGENT_ACTIONS, ConsoleBridge, EventLogHandler
from console.commands import BadCommand, parse_command, resolve_click
from console.errors import ConsoleConfigError
from console.config import ConsoleSettings
from console.ratelimit import RateLimiter
from console.video import VideoEncoder

log = logging.getLogger("coldpick.console")

COOKIE = "coldpick_session"
MAX_BODY_BYTES = 4096
FRAME_POLL_S = 2.0  # a frame long-poll returns 204 after this long with nothing new
# A state long-poll answers at a change (a frame, a status refresh, an event) or after this long, so the
# page asks about once per frame, not at a fixed rate: on a slow loop a fixed 4 Hz cost ~10 ms of CPU per frame.
STATE_POLL_S = 1.0
STATIC_FILES = {
    "console.js": "text/javascript; charset=utf-8",
    "console.css": "text/css; charset=utf-8",
}
SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; img-src 'self' blob:; script-src 'self'; style-src 'self'; "
        "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'self'"
    ),
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}


class ConsoleServer:
    """The console: HTTP server thread, video encoder thread, sessions, limits and the audit log."""

    def __init__(self, settings: ConsoleSettings, bridge: ConsoleBridge, users: dict[str, str]):
        self.settings = settings
        self.bridge = bridge
        self.bridge.command_timeout_s = settings.command_timeout_s
        self.auth = Authenticator(users)
        self.sessions = SessionStore(settings.session_idle_s, settings.session_max_s)
        self.control_limit = RateLimiter(settings.control_rate_per_s, settings.control_burst)
        self.login_limit = RateLimiter(settings.login_rate_per_min / 60.0, settings.login_burst)
        self.audit = AuditLog(settings.audit_log or None)
        self.video = VideoEncoder(bridge, fps=settings.video_fps, width_px=settings.video_width_px,
                                  quality=settings.jpeg_quality)
        self.client_stats: dict[str, Any] = {}
        self._log_handler = EventLogHandler(bridge)
        self.disconnects = 0
        self._httpd = _Server((settings.host, settings.port), _Handler)
        self._httpd.console = self
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="console-http", daemon=True)
        self._page = resources.files("console").joinpath("static", "index.html").read_bytes()
        self._static = {
            name: resources.files("console").joinpath("static", name).read_bytes() for name in STATIC_FILES
        }

    @property
    def url(self) -> str:
        """The address the server listens on, e.g. http://127.0.0.1:8088/."""
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def start(self) -> "ConsoleServer":
        """Start serving on a daemon thread, and copy the loop's log lines to the event log; returns self."""
        self.video.start()
        self._thread.start()
        logging.getLogger("coldpick").addHandler(self._log_handler)
        log.info("operator console at %s (users: %d, audit log: %s)", self.url, len(self.auth._users),
                 self.settings.audit_log or "memory only")
        self.bridge.event(f"console started at {self.url}")
        return self

    def close(self) -> None:
        """Stop serving, stop the encoder, close the audit log."""
        logging.getLogger("coldpick").removeHandler(self._log_handler)
        self._httpd.shutdown()
        self._httpd.server_close()
        self.video.close()
        self.audit.close()
        self._thread.join(timeout=2.0)

    def __enter__(self) -> "ConsoleServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def state(self, session: Session, events_after: int) -> dict[str, Any]:
        """The JSON the page polls: the latest snapshot made plain, plus the console's own counters."""
        snap = self.bridge.latest()
        now = time.monotonic()
        out: dict[str, Any] = {
            "user": session.user,
            "t_server": now,
            "fps": round(self.bridge.fps(), 2),
            "stage_window_ms": self.bridge.stage_percentiles(),
            "events": self.bridge.events(events_after),
            "console": {
                **self.bridge.counters,
                "pending": self.bridge.pending_count(),
                "video_encoded": self.video.encoded,
                "video_encode_ms_mean": round(self.video.encode_ms_total / max(1, self.video.encoded), 2),
                "rate_limited": self.control_limit.refused,
                "disconnects": self.disconnects,
                "client": self.client_stats,
            },
        }
        if snap is None:
            out["seq"] = None
            return out
        dets = np.zeros((0, 6)) if snap.dets is None else np.asarray(snap.dets, dtype=np.float64)
        xyz = snap.xyz_world_m
        names = list(snap.class_names)
        out.update({
            "seq": snap.seq,
            "age_ms": round((now - snap.t_capture) * 1e3, 1),
            "mode": snap.mode,
            "system_on": snap.system_on,
            "detections": [
                {
                    "det": i,
                    "xyxy_px": [round(float(c), 1) for c in d[:4]],
                    "conf": round(float(d[4]), 3),
                    "cls": names[int(d[5])] if 0 <= int(d[5]) < len(names) else str(int(d[5])),
                    "xyz_world_m": (
                        [round(float(c), 4) for c in xyz[i]]
                        if xyz is not None and i < len(xyz) and np.isfinite(xyz[i]).all() else None
                    ),
                }
                for i, d in enumerate(dets)
            ],
            "pick_queue": plain(snap.pick_queue),
            "target": plain(snap.target),
            "stage_ms": plain(snap.stage_ms),
            "e2e_ms": plain(snap.e2e_ms),
            "link": plain(snap.link),
            "mcu": plain(snap.mcu),
            "counters": plain(snap.counters),
        })
        return out


def plain(obj: Any) -> Any:
    """Dataclasses (their as_dict() if they have one), mappings, arrays and scalars as JSON values; NaN -> null."""
    if obj is None or isinstance(obj, (bool, str, int)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if callable(getattr(obj, "as_dict", None)):  # e.g. LinkStats: counters and RTT percentiles, not raw samples
        return plain(obj.as_dict())
    if is_dataclass(obj) and not isinstance(obj, type):
        return plain(asdict(obj))
    if isinstance(obj, dict) or hasattr(obj, "items"):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, np.generic):
        return plain(obj.item())
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [plain(v) for v in obj]
    if hasattr(obj, "name") and hasattr(obj, "value"):  # enum
        return obj.name
    return str(obj)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    console: ConsoleServer


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive: the frame long-poll reuses one connection
    server_version = "coldpick-console"
    sys_version = ""
    server: _Server

    # ---- plumbing --------------------------------------------------------------------------

    @property
    def console(self) -> ConsoleServer:
        return self.server.console

    def handle(self) -> None:
        try:
            super().handle()
        except (BrokenPipeError, ConnectionResetError):
            self.console.disconnects += 1  # the browser went away mid-reply (tab closed, reload): counted
            log.debug("%s disconnected mid-reply (%d so far)", self.client_address[0], self.console.disconnects)

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base class's name
        log.debug("%s %s", self.client(), format % args)

    def client(self) -> str:
        """The client's address; behind a trusted proxy, the last X-Forwarded-For hop."""
        if self.console.settings.trust_proxy:
            forwarded = self.headers.get("X-Forwarded-For", "")
            if forwarded:
                return forwarded.split(",")[-1].strip()
        return self.client_address[0]

    def send(self, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for k, v in {**SECURITY_HEADERS, **(headers or {})}.items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def send_json(self, status: int, obj: Any, headers: dict[str, str] | None = None) -> None:
        body = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
        self.send(status, body, "application/json", headers)

    def error_json(self, status: int, message: str, headers: dict[str, str] | None = None) -> None:
        self.send_json(status, {"ok": False, "error": message}, headers)

    def cookie_token(self) -> str | None:
        raw = self.headers.get("Cookie")
        if not raw:
            return None
        jar = http.cookies.SimpleCookie()
        try:
            jar.load(raw)
        except http.cookies.CookieError:
            return None
        morsel = jar.get(COOKIE)
        return morsel.value if morsel else None

    def session(self) -> Session | None:
        return self.console.sessions.get(self.cookie_token())

    def read_json(self) -> Any:
        """The JSON body of a POST, or raise BadCommand; size, type and origin are checked first."""
        ctype = self.headers.get("Content-Type", "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise _Refusal(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "expected Content-Type: application/json")
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            raise _Refusal(HTTPStatus.BAD_REQUEST, "bad Content-Length") from None
        if length > MAX_BODY_BYTES:
            raise _Refusal(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"body over {MAX_BODY_BYTES} bytes")
        raw = self.rfile.read(length) if length else b""
        try:
            return json.loads(raw or b"{}")
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise _Refusal(HTTPStatus.BAD_REQUEST, f"body is not JSON: {exc}") from None

    def same_origin(self) -> bool:
        """False when the browser says the request comes from another site."""
        origin = self.headers.get("Origin")
        if origin is None:  # not a browser, or a same-origin GET-like request; CSRF still applies
            return True
        host = self.headers.get("X-Forwarded-Host") if self.console.settings.trust_proxy else None
        host = host or self.headers.get("Host", "")
        return urllib.parse.urlsplit(origin).netloc == host

    # ---- routes ----------------------------------------------------------------------------

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        url = urllib.parse.urlsplit(self.path)
        query = urllib.parse.parse_qs(url.query)
        if url.path in ("/", "/index.html"):
            return self.send(HTTPStatus.OK, self.console._page, "text/html; charset=utf-8")
        if url.path == "/favicon.ico":
            return self.send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
        if url.path.startswith("/static/"):
            name = url.path[len("/static/"):]
            if name in STATIC_FILES:
                return self.send(HTTPStatus.OK, self.console._static[name], STATIC_FILES[name])
            return self.error_json(HTTPStatus.NOT_FOUND, "no such file")
        if url.path == "/api/session":
            s = self.session()
            if s is None:
                return self.send_json(HTTPStatus.OK, {"authenticated": False})
            return self.send_json(HTTPStatus.OK, {"authenticated": True, "user": s.user, "csrf": s.csrf})
        session = self.session()
        if session is None:
            return self.error_json(HTTPStatus.UNAUTHORIZED, "log in first")
        if url.path == "/api/state":
            version = self.console.bridge.wait_changed(_int(query.get("after", ["-1"])[0], default=-1), STATE_POLL_S)
            state = self.console.state(session, _int(query.get("events_after", ["0"])[0]))
            return self.send_json(HTTPStatus.OK, {**state, "version": version})
        if url.path == "/api/time":
            return self.send_json(HTTPStatus.OK, {"t_server": time.monotonic()})
        if url.path == "/api/frame":
            return self.frame(_int(query.get("after", ["-1"])[0], default=-1))
        return self.error_json(HTTPStatus.NOT_FOUND, "no such route")

    def do_POST(self) -> None:  # noqa: N802 - http.server's name
        path = urllib.parse.urlsplit(self.path).path
        try:
            if not self.same_origin():
                raise _Refusal(HTTPStatus.FORBIDDEN, "cross-origin request refused")
            if path == "/api/login":
                return self.login()
            session = self.session()
            if session is None:
                raise _Refusal(HTTPStatus.UNAUTHORIZED, "log in first")
            if not csrf_ok(session, self.headers.get("X-CSRF-Token")):
                raise _Refusal(HTTPStatus.FORBIDDEN, "missing or wrong CSRF token")
            if path == "/api/command":
                return self.command_route(session)
            if path == "/api/logout":
                self.console.sessions.drop(self.cookie_token())
                self.console.audit.record(user=session.user, client=self.client(), action="logout", result="ok")
                return self.send_json(HTTPStatus.OK, {"ok": True}, {"Set-Cookie": self.cookie("", 0)})
            if path == "/api/client-stats":
                body = self.read_json()
                if isinstance(body, dict):
                    self.console.client_stats = {k: plain(v) for k, v in list(body.items())[:16]}
                return self.send_json(HTTPStatus.OK, {"ok": True})
            raise _Refusal(HTTPStatus.NOT_FOUND, "no such route")
        except _Refusal as refusal:
            if path in ("/api/command", "/api/logout", "/api/login") and refusal.status != HTTPStatus.TOO_MANY_REQUESTS:
                s = self.session()
                self.console.audit.record(
                    user=s.user if s else None, client=self.client(), action=path.rsplit("/", 1)[-1],
                    result="refused", message=f"{int(refusal.status)} {refusal.message}",
                )
            self.close_connection = True  # a refused POST may leave an unread body behind
            return self.error_json(refusal.status, refusal.message, refusal.headers)

    # ---- handlers --------------------------------------------------------------------------

    def login(self) -> None:
        client = self.client()
        if not self.console.login_limit.allow(client):
            wait = self.console.login_limit.retry_after_s(client)
            self.console.audit.record(user=None, client=client, action="login", result="rate_limited")
            raise _Refusal(HTTPStatus.TOO_MANY_REQUESTS, "too many login attempts; wait and retry",
                           {"Retry-After": str(max(1, math.ceil(wait)))})
        body = self.read_json()
        user = body.get("user") if isinstance(body, dict) else None
        password = body.get("password") if isinstance(body, dict) else None
        if not isinstance(user, str) or not isinstance(password, str):
            raise _Refusal(HTTPStatus.BAD_REQUEST, "expected {\"user\": ..., \"password\": ...}")
        if not self.console.auth.check(user, password):
            self.console.audit.record(user=user[:32], client=client, action="login", result="refused",
                                      message="wrong user or password")
            return self.error_json(HTTPStatus.UNAUTHORIZED, "wrong user or password")
        token, session = self.console.sessions.create(user)
        self.console.audit.record(user=user, client=client, action="login", result="ok")
        self.console.bridge.event(f"{user} logged in from {client}")
        self.send_json(HTTPStatus.OK, {"ok": True, "user": user, "csrf": session.csrf},
                       {"Set-Cookie": self.cookie(token, int(self.console.settings.session_max_s))})

    def cookie(self, value: str, max_age_s: int) -> str:
        secure = "; Secure" if self.console.settings.cookie_secure else ""
        return f"{COOKIE}={value}; Path=/; Max-Age={max_age_s}; HttpOnly; SameSite=Strict{secure}"

    def command_route(self, session: Session) -> None:
        console, client = self.console, self.client()
        body = self.read_json()
        try:
            action, args = parse_command(body, jog_max_step_m=console.settings.jog_max_step_m)
            if action == "goto":
                snap = console.bridge.snapshot_at(args["seq"])
                if snap is None:
                    raise BadCommand(f"frame {args['seq']} is too old; click the current picture")
                args = resolve_click(snap, args["u"], args["v"])
        except BadCommand as exc:
            console.audit.record(user=session.user, client=client, action=str(body.get("action") if isinstance(body, dict) else "?")[:16],
                                 args=body if isinstance(body, dict) else {}, result="bad_request", message=str(exc))
            return self.error_json(HTTPStatus.BAD_REQUEST, str(exc))
        # Stop and e-stop are never rate limited: an operator hammering STOP must always get through.
        if action not in URGENT_ACTIONS and not console.control_limit.allow(session.user):
            wait = console.control_limit.retry_after_s(session.user)
            console.audit.record(user=session.user, client=client, action=action, args=args, result="rate_limited")
            return self.error_json(HTTPStatus.TOO_MANY_REQUESTS, "too many commands; slow down",
                                   {"Retry-After": str(max(1, math.ceil(wait)))})
        cmd = console.bridge.submit(action, args, session.user)
        result = cmd.wait(console.settings.command_timeout_s)
        if result is None:
            console.bridge.expire(cmd)
            result = cmd.result
        console.audit.record(user=session.user, client=client, action=action, args=args,
                             result=result.status, message=result.message)
        status = {"ok": HTTPStatus.OK, "expired": HTTPStatus.GATEWAY_TIMEOUT}.get(result.status, HTTPStatus.CONFLICT)
        self.send_json(status, {"ok": result.ok, "status": result.status, "message": result.message,
                                "id": cmd.id, "args": args})

    def frame(self, after: int) -> None:
        encoded = self.console.video.wait_newer(after, FRAME_POLL_S)
        if encoded is None:
            return self.send(HTTPStatus.NO_CONTENT, b"", "image/jpeg")
        self.send(HTTPStatus.OK, encoded.jpeg, "image/jpeg", {
            "X-Frame-Seq": str(encoded.seq),
            "X-Capture-T": f"{encoded.t_capture:.6f}",
            "X-Encoded-T": f"{encoded.t_encoded:.6f}",
            "X-Server-T": f"{time.monotonic():.6f}",
            "X-Frame-Size": f"{encoded.width_px}x{encoded.height_px}",
        })


class _Refusal(Exception):
    """An HTTP refusal: status, message and extra headers (internal to the handler)."""

    def __init__(self, status: int, message: str, headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.message, self.headers = status, message, headers


def _int(text: str, default: int = 0) -> int:
    try:
        return int(text)
    except ValueError:
        return default


def start_console(section: Any, bridge: ConsoleBridge) -> ConsoleServer | None:
    """Start the console for the loop's `[console]` config section; None (and nothing started) when disabled."""
    settings = section if isinstance(section, ConsoleSettings) else ConsoleSettings.from_config(section)
    if not settings.enabled:
        return None
    from console.auth import load_users

    users = load_users(settings.users_file)
    try:
        server = ConsoleServer(settings, bridge, users)
    except OSError as exc:
        raise ConsoleConfigError(
            f"[console] host/port: cannot listen on {settings.host}:{settings.port}: {exc.strerror}"
        ) from None
    return server.start()
