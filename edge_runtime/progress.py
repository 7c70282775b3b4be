"""A small progress bar for long commands (stdlib only, so the runtime and the torch side can share it).

On a terminal it redraws one line: `dataset train  [#########.........]  450/1000  7.9/s  ETA 1:10`.
When stderr is not a terminal (CI, journald, a pipe) it logs one plain line per 10 % instead, so logs
stay readable.

    with Progress(total=len(items), label="dataset") as bar:
        for item in items:
            work(item)
            bar.update()
"""

from __future__ import annotations

import logging
import sys
import time
from typing import TextIO

log = logging.getLogger("coldpick.progress")


def _clock(seconds: float) -> str:
    seconds = int(max(0, seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


class Progress:
    """Counts work done toward a known total and shows rate and time left."""

    def __init__(self, total: int, label: str = "", stream: TextIO | None = None, width: int = 30,
                 min_interval_s: float = 0.2, enabled: bool = True):
        self.total = max(0, int(total))
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.min_interval_s = min_interval_s
        self.enabled = enabled
        self.done = 0
        self.t_start = time.monotonic()
        self._t_drawn = 0.0
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._next_log_fraction = 0.1

    def update(self, n: int = 1) -> None:
        """Record n more items done, and redraw if it is time to."""
        self.done += n
        now = time.monotonic()
        if not self.enabled:
            return
        if self._tty:
            if now - self._t_drawn >= self.min_interval_s or self.done >= self.total:
                self._t_drawn = now
                self.stream.write("\r" + self.line(now))
                self.stream.flush()
        elif self.total and self.done / self.total >= self._next_log_fraction:
            while self.done / self.total >= self._next_log_fraction:
                self._next_log_fraction += 0.1
            log.info("%s", self.line(now))

    def line(self, now: float | None = None) -> str:
        """The status line as text."""
        now = time.monotonic() if now is None else now
        elapsed = max(1e-9, now - self.t_start)
        rate = self.done / elapsed
        fraction = self.done / self.total if self.total else 1.0
        filled = int(round(self.width * min(1.0, fraction)))
        bar = "#" * filled + "." * (self.width - filled)
        eta = (self.total - self.done) / rate if rate > 0 else 0.0
        tail = f"ETA {_clock(eta)}" if self.done < self.total else f"done in {_clock(elapsed)}"
        return f"{self.label}  [{bar}]  {self.done}/{self.total}  {rate:.1f}/s  {tail}"

    def close(self) -> None:
        """Finish the line (terminal) or log the final count."""
        if not self.enabled:
            return
        if self._tty:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()
        elif self._next_log_fraction <= 1.0 or not self.total:
            log.info("%s", self.line())

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
