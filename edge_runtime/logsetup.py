"""Logging for a terminal or for journald: under systemd, no timestamps and `<N>` level prefixes."""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Mapping
from typing import TextIO

# syslog priorities that journald reads from a `<N>` line prefix (sd-daemon(3)), by minimum logging level.
_SD_PRIORITY = [
    (logging.CRITICAL, 2),
    (logging.ERROR, 3),
    (logging.WARNING, 4),
    (logging.INFO, 6),
]
_SD_DEBUG = 7


def sd_priority(levelno: int) -> int:
    """The syslog priority for a logging level; levels between the standard ones round down."""
    return next((prio for level, prio in _SD_PRIORITY if levelno >= level), _SD_DEBUG)


class JournalFormatter(logging.Formatter):
    """Format records as `<N>name: message` so journald keeps the level and adds its own time.

    journald makes one entry per line of the stream, so every line of a multi-line record (a
    traceback, say) carries the prefix; otherwise the continuation lines would land at info.
    """

    def format(self, record: logging.LogRecord) -> str:
        prefix = f"<{sd_priority(record.levelno)}>"
        lines = super().format(record).splitlines() or [""]
        return "\n".join([f"{prefix}{record.name}: {lines[0]}", *(prefix + line for line in lines[1:])])


def under_journald(stream: TextIO | None = None, environ: Mapping[str, str] | None = None) -> bool:
    """True when `stream` (stderr) is the journal's stream itself, as JOURNAL_STREAM names it.

    systemd sets JOURNAL_STREAM=<device>:<inode> of the stream it connected; a child whose stderr
    was redirected elsewhere (a file, a pipe to `less`) still inherits the variable, so it must be
    compared with the stream's own fstat (systemd.exec(5)), not merely found set. INVOCATION_ID is
    set under any StandardError=, including files and ttys, so it decides nothing here.
    """
    env = os.environ if environ is None else environ
    value = env.get("JOURNAL_STREAM", "")
    device, _, inode = value.partition(":")
    if not (device.isdigit() and inode.isdigit()):
        return False
    try:
        st = os.fstat((sys.stderr if stream is None else stream).fileno())
    except (OSError, ValueError, AttributeError):  # closed, or not a real file (pytest's capture, say)
        return False
    return (st.st_dev, st.st_ino) == (int(device), int(inode))


def setup_logging(verbose: int = 0) -> None:
    """Configure the root logger once, for a terminal or for journald.

    verbose 0: info and up; 1 (-v): coldpick's own loggers at debug; 2 (-vv): every logger at debug.
    """
    handler = logging.StreamHandler(sys.stderr)
    if under_journald(sys.stderr):
        handler.setFormatter(JournalFormatter("%(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname).1s %(name)s: %(message)s", "%H:%M:%S"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose >= 2 else logging.INFO)
    logging.getLogger("coldpick").setLevel(logging.DEBUG if verbose >= 1 else logging.NOTSET)
