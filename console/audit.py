"""The audit log: one JSON line per operator command or security-relevant refusal (who, what, when, result)."""

from __future__ import annotations

import collections
import datetime as dt
import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

log = logging.getLogger("coldpick.console.audit")


class AuditLog:
    """Appends records to a JSON-lines file (fsync'd per line) and keeps the last few in memory."""

    def __init__(self, path: str | Path | None, keep: int = 200, fsync: bool = True):
        self.path = Path(path) if path else None
        self.fsync = fsync
        self._recent: collections.deque[dict[str, Any]] = collections.deque(maxlen=keep)
        self._lock = threading.Lock()
        self._file = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # Line-buffered append: a crash loses at most the line being written.
            self._file = open(self.path, "a", encoding="utf-8", buffering=1)
            os.chmod(self.path, 0o600)

    def record(self, *, user: str | None, client: str, action: str, result: str,
               message: str = "", args: dict[str, Any] | None = None) -> dict[str, Any]:
        """Write one record and return it; also logged at INFO (refusals at WARNING)."""
        now = dt.datetime.now(dt.timezone.utc)
        entry = {
            "time_utc": now.isoformat(timespec="milliseconds"),
            "t_mono": round(time.monotonic(), 3),
            "user": user,
            "client": client,
            "action": action,
            "args": args or {},
            "result": result,
            "message": message,
        }
        line = json.dumps(entry, separators=(",", ":"), default=str)
        with self._lock:
            self._recent.append(entry)
            if self._file is not None:
                self._file.write(line + "\n")
                if self.fsync:
                    os.fsync(self._file.fileno())
        level = logging.INFO if result == "ok" else logging.WARNING
        log.log(level, "%s@%s %s %s -> %s %s", user or "-", client, action, entry["args"] or "", result, message)
        return entry

    def recent(self) -> list[dict[str, Any]]:
        """The last records, oldest first."""
        with self._lock:
            return list(self._recent)

    def close(self) -> None:
        """Close the file."""
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None
