"""Tell systemd how the service is doing (sd_notify(3)), in the stdlib, and pace the watchdog.

systemd hands a `Type=notify` service the address of a datagram socket in `NOTIFY_SOCKET`
(a path, or `@name` for an abstract socket) and, with `WatchdogSec=`, the period in
`WATCHDOG_USEC` (plus `WATCHDOG_PID`, the process meant to ping). Each message is one
datagram of `KEY=value` lines. With `NOTIFY_SOCKET` unset (a terminal, a test) every call
is a no-op that returns False, so the loop calls it unconditionally.

How the loop uses it:

    notifier = Notifier.from_env()          # reads NOTIFY_SOCKET, WATCHDOG_USEC, WATCHDOG_PID
    ...load the model, shake hands with the MCU, take the first frame...
    notifier.ready("picking: model loaded, link up")
    while running:
        ...process one frame (or finish one pick step)...
        notifier.progress()                 # sends WATCHDOG=1 only when half the period has passed
        notifier.status(f"picks {ok} ok {failed} failed, {fps:.1f} FPS")   # at a few seconds' interval
    notifier.stopping()                     # on SIGTERM, before the safe stop
    notifier.close()

`progress()` is the only watchdog call: a loop that hangs stops calling it, the pings stop,
and systemd kills and restarts the service after `WatchdogSec`. Never ping from a timer
thread, which would keep a hung loop alive.

Send failures never raise into the loop: they are counted in `errors` and logged (the
first one at warning, the rest at debug), because the picking must not stop when
systemd is briefly unreachable.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

log = logging.getLogger("coldpick.sdnotify")


class WatchdogPacer:
    """Says when a WATCHDOG=1 ping is due: every half of systemd's period, as sd_watchdog_enabled(3) advises."""

    def __init__(self, period_s: float | None):
        self.period_s = period_s
        self.interval_s = None if period_s is None else period_s / 2.0
        self._last_ping = None  # monotonic seconds of the last ping; None: ping at the first chance

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, pid: int | None = None) -> WatchdogPacer:
        """The pacer for this process: off unless WATCHDOG_USEC is valid and WATCHDOG_PID (if set) is us."""
        env = os.environ if environ is None else environ
        usec = env.get("WATCHDOG_USEC", "")
        if not usec:
            return cls(None)
        try:
            period_us = int(usec)
        except ValueError:
            log.warning("WATCHDOG_USEC=%r is not an integer; the watchdog is off", usec)
            return cls(None)
        if period_us <= 0:
            log.warning("WATCHDOG_USEC=%r is not positive; the watchdog is off", usec)
            return cls(None)
        wd_pid = env.get("WATCHDOG_PID", "")
        if wd_pid and wd_pid != str(os.getpid() if pid is None else pid):
            # The watchdog is meant for another process (our parent, say): pinging would be a lie.
            return cls(None)
        return cls(period_us / 1e6)

    @property
    def enabled(self) -> bool:
        """True when systemd expects pings from this process."""
        return self.interval_s is not None

    def due(self, now: float | None = None) -> bool:
        """True when a ping should be sent now (monotonic seconds)."""
        if self.interval_s is None:
            return False
        if self._last_ping is None:
            return True
        return (time.monotonic() if now is None else now) - self._last_ping >= self.interval_s

    def mark(self, now: float | None = None) -> None:
        """Record that a ping was sent at `now` (monotonic seconds)."""
        self._last_ping = time.monotonic() if now is None else now


def _socket_address(spec: str) -> str | bytes:
    """The sendto() address for a NOTIFY_SOCKET value: a path, or `@name` as an abstract socket."""
    if spec.startswith("@"):
        return b"\0" + spec[1:].encode()
    return spec


class Notifier:
    """An sd_notify client: one unconnected AF_UNIX datagram socket, re-addressed on every send."""

    def __init__(self, notify_socket: str | None, pacer: WatchdogPacer | None = None):
        self.address = None
        self.pacer = pacer or WatchdogPacer(None)
        self.sent = 0
        self.errors = 0
        self.pings = 0
        self._sock = None
        if not notify_socket:
            return
        if not notify_socket.startswith(("/", "@")):
            # e.g. systemd >= 254's `vsock:` addresses, which a box running this service never gets.
            log.warning("NOTIFY_SOCKET=%r is neither a path nor @abstract; not notifying systemd", notify_socket)
            return
        self.address = _socket_address(notify_socket)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        # Never block the loop on a full queue: a dropped message is counted instead.
        self._sock.setblocking(False)

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Notifier:
        """The notifier systemd set up for this process (NOTIFY_SOCKET, WATCHDOG_USEC, WATCHDOG_PID)."""
        env = os.environ if environ is None else environ
        return cls(env.get("NOTIFY_SOCKET"), WatchdogPacer.from_env(env))

    @property
    def enabled(self) -> bool:
        """True when there is a systemd to talk to."""
        return self._sock is not None

    def notify(self, *lines: str) -> bool:
        """Send one datagram of `KEY=value` lines; True if it was sent."""
        if self._sock is None:
            return False
        payload = "\n".join(lines).encode()
        try:
            self._sock.sendto(payload, self.address)
        except OSError as exc:
            self.errors += 1
            level = logging.WARNING if self.errors == 1 else logging.DEBUG
            log.log(level, "sd_notify to %r failed (%d so far): %s", self.address, self.errors, exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """READY=1: start-up is complete (model loaded, link up, first frame in); starts systemd's watchdog."""
        lines = ["READY=1"] + ([f"STATUS={_one_line(status)}"] if status else [])
        sent = self.notify(*lines)
        if sent:
            self.pacer.mark()  # READY resets systemd's watchdog timer too
        return sent

    def status(self, text: str) -> bool:
        """STATUS=text: the one line `systemctl status coldpick` shows."""
        return self.notify(f"STATUS={_one_line(text)}")

    def stopping(self, status: str | None = None) -> bool:
        """STOPPING=1: a clean shutdown has begun (send it on SIGTERM, before the safe stop)."""
        return self.notify("STOPPING=1", *([f"STATUS={_one_line(status)}"] if status else []))

    def watchdog(self) -> bool:
        """WATCHDOG=1 right now, whether due or not; the loop calls progress() instead."""
        sent = self.notify("WATCHDOG=1")
        if sent:
            self.pings += 1
            self.pacer.mark()
        return sent

    def progress(self, now: float | None = None) -> bool:
        """Call after each processed frame: sends WATCHDOG=1 if half the period has passed; True if it did."""
        if self._sock is None or not self.pacer.due(now):
            return False
        return self.watchdog()

    def close(self) -> None:
        """Close the socket; later calls are no-ops."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    # A newline would start a new KEY=value assignment in the datagram.
    return " ".join(str(text).split())
