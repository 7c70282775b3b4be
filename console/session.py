"""A real edge loop with its console on and a headless Chromium logged in: for the console bench and screenshot.

The loop is built by `run_cli.build_loop`, exactly as `coldpick run` builds it, from the embedded defaults,
an optional config file and a model file; the console gets a throw-away operator and audit log.

    with console_session(None, model="m.onnx") as s:
        s.loop.run(frames=5)          # on this thread, or on one of your own
        s.page.wait_frames(1)
"""

from __future__ import annotations

import secrets
import socket
import tempfile
import threading
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator


@dataclass
class ConsoleSession:
    """What a session gives: the config, the loop (console attached), the logged-in page and its address."""

    config: Any
    loop: Any  # edge_runtime.loop.EdgeLoop
    page: Any  # console.headless.HeadlessConsole
    url: str
    user: str
    password: str


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def console_session(config_path: str | None, *, model: str | None = None,
                    overrides: dict[str, Any] | None = None) -> Iterator[ConsoleSession]:
    """Build the loop with the console on, open a headless Chromium on it and log in; close it all on exit."""
    from console.auth import user_line
    from console.headless import HeadlessConsole, chromium_missing
    from edge_runtime.config import load_config
    from edge_runtime.errors import ColdpickError
    from edge_runtime.run_cli import build_loop

    missing = chromium_missing()
    if missing:
        raise ColdpickError(f"a console session needs a headless browser: {missing}")
    with ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="coldpick-console-")))
        user, password = "operator", secrets.token_urlsafe(12)
        (tmp / "users").write_text(user_line(user, password) + "\n")
        port = free_port()
        settings: dict[str, Any] = {
            "console.enabled": True, "console.port": port, "console.users_file": str(tmp / "users"),
            "console.audit_log": str(tmp / "audit.jsonl"), **(overrides or {}),
        }
        if model:
            settings["model.path"] = str(Path(model).resolve())
        config = load_config(config_path, settings)
        loop = build_loop(config, stack, threading.Event())
        url = f"http://127.0.0.1:{port}/"
        page = stack.enter_context(HeadlessConsole(url, timeout_s=60.0))
        page.login(user, password)
        yield ConsoleSession(config, loop, page, url, user, password)
