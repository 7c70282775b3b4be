"""Password hashes, the users file, sessions, CSRF, rate limits, the audit log and the [console] settings."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from console.audit import AuditLog
from console.auth import (Authenticator, SessionStore, csrf_ok, hash_password, load_users, parse_hash,
                          verify_password)
from console.config import ConsoleSettings
from console.errors import ConsoleConfigError
from console.ratelimit import RateLimiter
from edge_runtime.errors import ConfigError


def test_hash_is_salted_scrypt_and_verifies():
    h1, h2 = hash_password("hunter22"), hash_password("hunter22")
    assert h1.startswith("scrypt$16384$8$1$") and h1 != h2  # salted
    assert "hunter22" not in h1
    assert verify_password("hunter22", h1) and not verify_password("hunter23", h1)


def test_weak_or_malformed_hashes_are_refused():
    for bad in ("plain", "scrypt$16$8$1$AAAA$AAAA", "md5$1$2$3$4$5", "scrypt$16384$8$1$!!$??"):
        with pytest.raises(ConsoleConfigError):
            parse_hash(bad)


def test_users_file_errors_name_the_file_and_line(tmp_path):
    good = hash_password("pw123456", n=1024)
    path = tmp_path / "users"
    path.write_text(f"# operators\n\nalice:{good}\nbob:not-a-hash\n")
    with pytest.raises(ConsoleConfigError, match=r"users:4: password hash"):
        load_users(path)
    path.write_text(f"alice:{good}\nalice:{good}\n")
    with pytest.raises(ConsoleConfigError, match=r"users:2: user 'alice' appears twice"):
        load_users(path)
    path.write_text("# nobody\n")
    with pytest.raises(ConsoleConfigError, match="has no users"):
        load_users(path)
    with pytest.raises(ConsoleConfigError, match="cannot read"):
        load_users(tmp_path / "missing")


def test_authenticator_checks_user_and_password():
    auth = Authenticator({"alice": hash_password("pw123456", n=1024)})
    assert auth.check("alice", "pw123456")
    assert not auth.check("alice", "pw1234567") and not auth.check("eve", "pw123456")


def test_sessions_expire_and_are_stored_by_digest():
    store = SessionStore(idle_s=0.05, max_age_s=10)
    token, session = store.create("alice")
    assert store.get(token) is session and store.get("forged") is None
    assert token.encode() not in b"".join(store._by_digest)  # only the digest is kept
    import time

    time.sleep(0.08)
    assert store.get(token) is None and len(store) == 0


def test_csrf_needs_the_exact_session_token():
    _, session = SessionStore().create("alice")
    assert csrf_ok(session, session.csrf)
    assert not csrf_ok(session, None) and not csrf_ok(session, "") and not csrf_ok(session, session.csrf[:-1])


def test_rate_limiter_bursts_then_refills():
    now = [0.0]
    limiter = RateLimiter(rate_per_s=2.0, burst=3, clock=lambda: now[0])
    assert [limiter.allow("a") for _ in range(4)] == [True, True, True, False]
    assert limiter.allow("b")  # per key
    assert limiter.retry_after_s("a") == pytest.approx(0.5)
    now[0] = 0.5
    assert limiter.allow("a") and not limiter.allow("a")
    assert limiter.refused == 2


def test_audit_log_is_json_lines_and_private(tmp_path):
    path = tmp_path / "sub" / "audit.jsonl"
    audit = AuditLog(path)
    audit.record(user="alice", client="10.0.0.5", action="jog", args={"axis": "x"}, result="ok", message="moved")
    audit.record(user=None, client="10.0.0.6", action="command", result="refused", message="401 log in first")
    audit.close()
    lines = [json.loads(ln) for ln in path.read_text().splitlines()]
    assert [(e["user"], e["action"], e["result"]) for e in lines] == [("alice", "jog", "ok"), (None, "command", "refused")]
    assert lines[0]["args"] == {"axis": "x"} and lines[0]["time_utc"].endswith("+00:00")
    assert os.stat(path).st_mode & 0o777 == 0o600
    AuditLog(path).close()  # reopening appends
    assert len(path.read_text().splitlines()) == 2


def test_settings_are_range_checked_and_name_the_key():
    assert ConsoleSettings.from_mapping({}).enabled is False
    assert ConsoleSettings.from_mapping({}).host == "127.0.0.1"
    with pytest.raises(ConfigError, match=r"\[console\] video_fps: expected 0.5..30.0, got 100"):
        ConsoleSettings.from_mapping({"video_fps": 100})
    with pytest.raises(ConfigError, match=r"\[console\] port: expected int, got str"):
        ConsoleSettings.from_mapping({"port": "80"})
    with pytest.raises(ConfigError, match=r"\[console\] unknown key\(s\): colour"):
        ConsoleSettings.from_mapping({"colour": "red"})
    with pytest.raises(ConfigError, match=r"\[console\] users_file: required when enabled"):
        ConsoleSettings.from_mapping({"enabled": True})


def test_settings_from_the_loop_config_section():
    from edge_runtime.config import load_config

    section = load_config().console
    settings = ConsoleSettings.from_config(section)
    assert settings.enabled is False and settings.host == "127.0.0.1" and settings.port == section.port


def test_hash_password_command_writes_a_private_users_file(tmp_path):
    path = tmp_path / "users"
    for user, pw in (("alice", "first-password"), ("bob", "second-password"), ("alice", "third-password")):
        proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "console", "hash-password", "--user", user,
                               "--file", str(path), "--password-stdin"], input=pw + "\n", capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
    users = load_users(path)
    assert sorted(users) == ["alice", "bob"] and verify_password("third-password", users["alice"])
    assert os.stat(path).st_mode & 0o777 == 0o600
    proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "console", "hash-password", "--user", "eve",
                           "--password-stdin"], input="short\n", capture_output=True, text=True)
    assert proc.returncode == 2 and "too short" in proc.stderr and "Traceback" not in proc.stderr


def test_hash_password_adds_only_to_a_users_file_and_needs_a_terminal_or_stdin(tmp_path):
    config = tmp_path / "coldpick.toml"
    config.write_text('[source]\nurl = "sim"\n')
    proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "console", "hash-password", "--user", "dave",
                           "--file", str(config), "--password-stdin"], input="long-enough-1\n", capture_output=True,
                          text=True)
    assert proc.returncode == 2 and "is not a console users file" in proc.stderr, proc.stderr
    assert config.read_text() == '[source]\nurl = "sim"\n' and os.stat(config).st_mode & 0o777 != 0o600
    comments = tmp_path / "users"
    comments.write_text("# operators of cell 3\n")  # comments only: still a users file to start
    proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "console", "hash-password", "--user", "dave",
                           "--file", str(comments), "--password-stdin"], input="long-enough-1\n", capture_output=True,
                          text=True)
    assert proc.returncode == 0 and list(load_users(comments)) == ["dave"], proc.stderr
    proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "console", "hash-password", "--user", "erin"],
                          stdin=subprocess.DEVNULL, capture_output=True, text=True)
    assert proc.returncode == 2 and "pipe it in with --password-stdin" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
