"""Operator credentials and sessions: scrypt hashes at rest, constant-time checks, random session keys.

The credentials file has one `user:hash` line per operator (like htpasswd), where the hash is
`scrypt$N$r$p$<salt b64>$<key b64>`. `coldpick console hash-password --user NAME` writes the line.
Sessions live in memory only, keyed by the SHA-256 of the cookie value, so neither a dict lookup's
timing nor a memory dump gives away a usable cookie.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import re
import secrets
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from console.errors import ConsoleConfigError
from edge_runtime.errors import read_text

# scrypt cost: N=2**14, r=8, p=1 is the RFC 7914 interactive-login setting (about 16 MiB, ~50 ms here).
SCRYPT_N, SCRYPT_R, SCRYPT_P = 2**14, 8, 1
SALT_BYTES, KEY_BYTES = 16, 32
_USER_RE = re.compile(r"^[A-Za-z0-9_.-]{1,32}$")


def hash_password(password: str, *, n: int = SCRYPT_N, r: int = SCRYPT_R, p: int = SCRYPT_P) -> str:
    """A salted scrypt hash string, safe to store: `scrypt$N$r$p$salt$key`."""
    if not password:
        raise ConsoleConfigError("refusing an empty password")
    salt = secrets.token_bytes(SALT_BYTES)
    key = _scrypt(password, salt, n, r, p, KEY_BYTES)
    return f"scrypt${n}${r}${p}${_b64(salt)}${_b64(key)}"


def verify_password(password: str, stored: str) -> bool:
    """True when password matches the stored hash; the final comparison is constant-time."""
    n, r, p, salt, key = parse_hash(stored)
    candidate = _scrypt(password, salt, n, r, p, len(key))
    return hmac.compare_digest(candidate, key)


def parse_hash(stored: str) -> tuple[int, int, int, bytes, bytes]:
    """Split a `scrypt$N$r$p$salt$key` string, or raise ConsoleConfigError saying what is malformed."""
    parts = stored.strip().split("$")
    if len(parts) != 6 or parts[0] != "scrypt":
        raise ConsoleConfigError("password hash must look like scrypt$N$r$p$salt$key (use `coldpick console hash-password`)")
    try:
        n, r, p = int(parts[1]), int(parts[2]), int(parts[3])
        salt, key = base64.b64decode(parts[4], validate=True), base64.b64decode(parts[5], validate=True)
    except ValueError as exc:
        raise ConsoleConfigError(f"password hash has a bad field: {exc}") from None
    if n < 2**10 or n & (n - 1) or not (1 <= r <= 32) or not (1 <= p <= 16) or len(salt) < 8 or len(key) < 16:
        raise ConsoleConfigError(f"password hash parameters are too weak or invalid: N={n} r={r} p={p}")
    return n, r, p, salt, key


def load_users(path: str | Path) -> dict[str, str]:
    """Read `user:hash` lines (blank lines and # comments allowed); every error names the file and line."""
    path = Path(path)
    text = read_text(path, "console users file", ConsoleConfigError)
    users: dict[str, str] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, stored = line.partition(":")
        where = f"{path}:{lineno}"
        if not sep or not _USER_RE.match(user):
            raise ConsoleConfigError(f"{where}: expected `user:scrypt$...` with a user name of letters, digits, _.-")
        try:
            parse_hash(stored)
        except ConsoleConfigError as exc:
            raise ConsoleConfigError(f"{where}: {exc}") from None
        if user in users:
            raise ConsoleConfigError(f"{where}: user {user!r} appears twice")
        users[user] = stored
    if not users:
        raise ConsoleConfigError(f"console users file {path} has no users; add one with `coldpick console hash-password`")
    return users


def user_line(user: str, password: str) -> str:
    """The credentials-file line for one operator."""
    if not _USER_RE.match(user):
        raise ConsoleConfigError(f"user name {user!r} must be 1-32 letters, digits, '_', '.' or '-'")
    return f"{user}:{hash_password(password)}"


class Authenticator:
    """Checks a user name and password against the loaded hashes, in the same time whether or not the user exists."""

    def __init__(self, users: dict[str, str]):
        self._users = dict(users)
        # A real hash to burn the same scrypt time on for unknown users, so timing does not reveal names.
        self._decoy = hash_password(secrets.token_urlsafe(16))

    def check(self, user: str, password: str) -> bool:
        """True for a known user with the right password."""
        stored = self._users.get(user)
        ok = verify_password(password, stored or self._decoy)
        return ok and stored is not None


@dataclass
class Session:
    """A logged-in operator: who, the CSRF token bound to the session, and its clock."""

    user: str
    csrf: str
    t_created: float
    t_seen: float


class SessionStore:
    """In-memory sessions with idle and absolute timeouts; thread-safe."""

    def __init__(self, idle_s: float = 1800.0, max_age_s: float = 12 * 3600.0):
        self.idle_s = idle_s
        self.max_age_s = max_age_s
        self._by_digest: dict[bytes, Session] = {}
        self._lock = threading.Lock()

    def create(self, user: str) -> tuple[str, Session]:
        """A new session; returns the cookie value (shown once, never stored) and the session."""
        token = secrets.token_urlsafe(32)
        now = time.monotonic()
        session = Session(user, secrets.token_urlsafe(32), now, now)
        with self._lock:
            self._purge(now)
            self._by_digest[_digest(token)] = session
        return token, session

    def get(self, token: str | None) -> Session | None:
        """The live session for a cookie value, refreshing its idle clock, or None."""
        if not token:
            return None
        now = time.monotonic()
        with self._lock:
            session = self._by_digest.get(_digest(token))
            if session is None:
                return None
            if now - session.t_seen > self.idle_s or now - session.t_created > self.max_age_s:
                del self._by_digest[_digest(token)]
                return None
            session.t_seen = now
            return session

    def drop(self, token: str | None) -> None:
        """End a session (logout)."""
        if token:
            with self._lock:
                self._by_digest.pop(_digest(token), None)

    def __len__(self) -> int:
        with self._lock:
            return len(self._by_digest)

    def _purge(self, now: float) -> None:
        stale = [
            d for d, s in self._by_digest.items()
            if now - s.t_seen > self.idle_s or now - s.t_created > self.max_age_s
        ]
        for d in stale:
            del self._by_digest[d]


def csrf_ok(session: Session, presented: str | None) -> bool:
    """Constant-time check of the CSRF header against the session's token."""
    if not presented:
        return False
    return hmac.compare_digest(session.csrf.encode(), presented.encode())


def _digest(token: str) -> bytes:
    return hashlib.sha256(token.encode()).digest()


def _scrypt(password: str, salt: bytes, n: int, r: int, p: int, dklen: int) -> bytes:
    maxmem = 128 * r * (n + p + 2) + 1024 * 1024  # scrypt needs 128*r*N bytes and a little more
    return hashlib.scrypt(password.encode("utf-8"), salt=salt, n=n, r=r, p=p, maxmem=maxmem, dklen=dklen)


def _b64(raw: bytes) -> str:
    return base64.b64encode(raw).decode("ascii")
