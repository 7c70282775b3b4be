"""The console's settings: the `[console]` config section, typed and range-checked (off, loopback only).

The loop's config (edge_runtime/config.py) owns the `[console]` table; `ConsoleSettings.from_config`
reads every key that table has and uses the defaults below for the rest.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from console.errors import ConsoleConfigError

SECTION = "console"


@dataclass(frozen=True)
class ConsoleSettings:
    """How the console serves, authenticates, limits and streams. Every field is a `[console]` key."""

    enabled: bool = False  # off unless the operator turns it on
    host: str = "127.0.0.1"  # loopback: reach it through the TLS reverse proxy, not directly
    port: int = 8088  # 0 picks a free port (tests)
    users_file: str = ""  # `user:scrypt$...` lines; required when enabled
    audit_log: str = "runs/console/audit.jsonl"  # JSON lines, one per operator command or refusal
    video_fps: float = 10.0  # cap on JPEG encodes per second, and only while someone watches
    video_width_px: int = 960  # frames are downscaled to this width before encoding (cost and bandwidth)
    jpeg_quality: int = 75
    control_rate_per_s: float = 5.0  # per user; stop and e-stop are never limited
    control_burst: int = 10
    login_rate_per_min: float = 10.0  # per client address, against password guessing
    login_burst: int = 5
    session_idle_s: float = 1800.0
    session_max_s: float = 43200.0
    command_timeout_s: float = 5.0  # a command the loop has not taken by then expires unexecuted
    jog_max_step_m: float = 0.10
    cookie_secure: bool = False  # set true behind the TLS proxy so the cookie never travels in clear
    trust_proxy: bool = False  # take the client address from X-Forwarded-For (only behind your own proxy)

    @classmethod
    def from_config(cls, section: Any) -> "ConsoleSettings":
        """From the loop config's `[console]` dataclass: the keys it has, defaults for the keys it lacks."""
        names = [f.name for f in dataclasses.fields(cls)]
        return cls.from_mapping({n: getattr(section, n) for n in names if hasattr(section, n)})

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None) -> "ConsoleSettings":
        """Build from a parsed TOML table, checking every key's type and range; errors name the key."""
        values = dict(values or {})
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise ConsoleConfigError(f"[{SECTION}] unknown key(s): {', '.join(unknown)}; known: {', '.join(fields)}")
        kwargs = {}
        for name, value in values.items():
            default = fields[name].default
            kwargs[name] = _typed(name, value, type(default))
        cfg = cls(**kwargs)
        cfg.check()
        return cfg

    def check(self) -> None:
        """Range-check every field; raises ConsoleConfigError naming `[console] key`, expected and got."""
        _range("port", self.port, 0, 65535)
        _range("video_fps", self.video_fps, 0.5, 30.0)
        _range("video_width_px", self.video_width_px, 160, 4096)
        _range("jpeg_quality", self.jpeg_quality, 20, 95)
        _range("control_rate_per_s", self.control_rate_per_s, 0.1, 100.0)
        _range("control_burst", self.control_burst, 1, 1000)
        _range("login_rate_per_min", self.login_rate_per_min, 0.1, 600.0)
        _range("login_burst", self.login_burst, 1, 100)
        _range("session_idle_s", self.session_idle_s, 10.0, 7 * 86400.0)
        _range("session_max_s", self.session_max_s, 10.0, 30 * 86400.0)
        _range("command_timeout_s", self.command_timeout_s, 0.1, 120.0)
        _range("jog_max_step_m", self.jog_max_step_m, 0.0001, 1.0)
        if not self.host:
            raise ConsoleConfigError(f"[{SECTION}] host: expected an address such as 127.0.0.1, got an empty string")
        if self.enabled and not self.users_file:
            raise ConsoleConfigError(
                f"[{SECTION}] users_file: required when enabled = true; "
                "create one with `coldpick console hash-password --user NAME --file FILE`"
            )


def _typed(name: str, value: Any, want: type) -> Any:
    if want is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, want) or (want is int and isinstance(value, bool)):
        raise ConsoleConfigError(f"[{SECTION}] {name}: expected {want.__name__}, got {type(value).__name__} {value!r}")
    return value


def _range(name: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise ConsoleConfigError(f"[{SECTION}] {name}: expected {lo}..{hi}, got {value}")
