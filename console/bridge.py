"""The thread-safe seam between the edge loop and the console: snapshots out, operator commands in.

The loop, on its own thread, once per frame:

    bridge.publish(Snapshot(seq=frame.seq, t_capture=frame.t_capture, frame_bgr=left_rect,
                            dets=dets, xyz_world_m=xyz_world_m, stage_ms=timings, ...))
    bridge.dispatch(handler)        # runs queued operator commands through the loop's own checks

`publish` only swaps a reference under a lock: no copy, no JSON, no JPEG. The console's threads do
that work later, and only while a browser is watching. The loop must not modify a published array
afterwards (every stage already returns fresh arrays).

Stop, e-stop, and the mode and system switches must not wait for a pick cycle (or a slow frame) to
finish, so the loop may pass `urgent=`, a thread-safe callable that the HTTP thread calls at once for
those four actions. Every other command waits in a queue for the loop thread. A command that waits
longer than its deadline expires unexecuted: a jog clicked five seconds ago must never run now.
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from console.errors import CommandRefused
from edge_runtime.errors import ColdpickError

log = logging.getLogger("coldpick.console")

# Actions the console can send, and the arguments each carries (validated by console.commands).
URGENT_ACTIONS = frozenset({"stop", "estop"})  # never rate limited
SWITCH_ACTIONS = frozenset({"mode", "system"})  # flags (and a stop when they take over from the loop)
IMMEDIATE_ACTIONS = URGENT_ACTIONS | SWITCH_ACTIONS  # run on the HTTP thread at once, not queued
MANUAL_ACTIONS = frozenset({"jog", "goto", "suction", "home"})
ALWAYS_ACTIONS = frozenset({"mode", "stop", "estop", "reset", "system"})
ACTIONS = MANUAL_ACTIONS | ALWAYS_ACTIONS

HISTORY_FRAMES = 64  # snapshots kept so a click on a slightly old frame resolves to what the operator saw
EVENT_LOG_LEN = 200


@dataclass
class Snapshot:
    """One frame's view of the loop. Arrays are referenced, not copied; units are in the names."""

    seq: int
    t_capture: float  # time.monotonic() s when the camera delivered the frame
    # (H, W, 3) uint8 left rectified eye, annotated by the console; or a rectify.LazyEye (a real calibration:
    # the loop rectified only what it read), which the console remaps at the size it shows, on its own thread
    frame_bgr: Any = None
    jpeg: bytes | None = None  # an already annotated JPEG, used as is instead of frame_bgr
    dets: np.ndarray | None = None  # (M, 6) xyxy_px, conf, cls in left rectified pixels
    xyz_world_m: np.ndarray | None = None  # (M, 3) front-face centres, NaN where locate failed
    class_names: Sequence[str] = ("carton",)
    pick_queue: Sequence[Mapping[str, Any]] = ()  # [{"det": i, "xyz_world_m": [x, y, z], "state": "next"}, ...]
    target: Mapping[str, Any] | None = None  # the pick in progress, same keys as a pick_queue entry
    stage_ms: Mapping[str, float] = field(default_factory=dict)  # this frame, per stage
    e2e_ms: float | None = None  # capture to plan, this frame
    link: Any = None  # link stats: a mapping or a dataclass (retransmits, crc_errors, rtt...)
    mcu: Any = None  # last MCU status: a mapping or a dataclass (position, vacuum, faults, temperature)
    counters: Mapping[str, int] = field(default_factory=dict)  # dropped frames, failed locates, link faults
    mode: str = "auto"  # "auto" or "manual", as the loop is actually running
    system_on: bool = True  # the paper's system switch, as the loop sees it
    t_published: float = 0.0  # set by publish()


@dataclass
class CommandResult:
    """How a command ended: ok, refused (by a check), failed (an error), expired or rate_limited."""

    status: str
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class Command:
    """One operator command on its way to the loop; `resolve` wakes the HTTP thread waiting on it."""

    action: str
    args: dict[str, Any]
    user: str
    id: int = 0
    t_issued: float = 0.0
    deadline: float = 0.0
    result: CommandResult | None = None
    _done: threading.Event = field(default_factory=threading.Event, repr=False)

    def resolve(self, status: str, message: str = "") -> None:
        """Record the outcome once; later calls are ignored (the first outcome is the true one)."""
        if self.result is None:
            self.result = CommandResult(status, message)
            self._done.set()

    def wait(self, timeout_s: float) -> CommandResult | None:
        """Block until the loop resolves the command, or return None after timeout_s."""
        self._done.wait(timeout_s)
        return self.result


# Handler signature: takes a Command, returns a short message on success, raises to refuse.
Handler = Callable[[Command], str]


class ConsoleBridge:
    """Latest snapshot, recent history, event log and the command queue, shared by loop and console."""

    def __init__(self, *, urgent: Handler | None = None, command_timeout_s: float = 5.0):
        self._lock = threading.Lock()
        self._new_snapshot = threading.Condition(self._lock)  # notified on every change of what the page shows
        self._version = 0  # bumped by publish, update_status and event: the page's state long-poll waits on it
        self._latest: Snapshot | None = None
        self._history: collections.OrderedDict[int, Snapshot] = collections.OrderedDict()
        self._publish_times: collections.deque[float] = collections.deque(maxlen=60)
        self._stage_window: collections.deque[Mapping[str, float]] = collections.deque(maxlen=120)
        self._events: collections.deque[dict[str, Any]] = collections.deque(maxlen=EVENT_LOG_LEN)
        self._event_seq = itertools.count(1)
        self._queue: collections.deque[Command] = collections.deque()
        self._command_ids = itertools.count(1)
        self._urgent = urgent
        self._refusals = (CommandRefused, ColdpickError, *link_error_types())
        self.command_timeout_s = command_timeout_s
        self.counters = collections.Counter()  # published, commands_ok/refused/failed/expired, handler_errors
        self.t_last_viewer = -1e9  # monotonic time a client last asked for video or state

    # ---- loop side -------------------------------------------------------------------------

    def publish(self, snapshot: Snapshot) -> None:
        """Make this the latest snapshot. O(1): a reference swap, no copy and no encoding."""
        now = time.monotonic()
        snapshot.t_published = now
        with self._lock:
            self._latest = snapshot
            self._history[snapshot.seq] = snapshot
            if len(self._history) > HISTORY_FRAMES:
                self._history.popitem(last=False)
            self._publish_times.append(now)
            if snapshot.stage_ms:
                self._stage_window.append(snapshot.stage_ms)
            self.counters["published"] += 1
            self._version += 1
            self._new_snapshot.notify_all()

    def take_commands(self) -> list[Command]:
        """Drain the queue for the loop thread; expired commands are resolved as such and not returned."""
        now = time.monotonic()
        with self._lock:
            pending = list(self._queue)
            self._queue.clear()
        live = []
        for cmd in pending:
            if now > cmd.deadline:
                self._finish(cmd, "expired", f"not executed: waited {now - cmd.t_issued:.1f} s for the loop")
            else:
                live.append(cmd)
        return live

    def dispatch(self, handler: Handler) -> int:
        """Run every queued command through the loop's handler on this thread; returns how many ran."""
        commands = self.take_commands()
        for cmd in commands:
            self._run(handler, cmd)
        return len(commands)

    def update_status(self, **fields: Any) -> None:
        """Refresh the latest snapshot's non-frame fields (mcu=, link=, mode=...) while no frame comes.

        The loop calls this while it waits on a motion, so the operator sees the gantry move. The frame, its
        sequence number and capture time stay as they were: the page shows how old the picture is.
        """
        with self._lock:
            if self._latest is not None:
                self._latest = dataclasses.replace(self._latest, **fields)
                self._version += 1
                self._new_snapshot.notify_all()

    def event(self, message: str, level: str = "info") -> None:
        """Append a line to the operator's event log (thread-safe; the loop and console both call it)."""
        entry = {"n": next(self._event_seq), "t_wall": time.time(), "level": level, "message": message}
        with self._lock:
            self._events.append(entry)
            self._version += 1
            self._new_snapshot.notify_all()

    # ---- console side ----------------------------------------------------------------------

    def submit(self, action: str, args: dict[str, Any], user: str) -> Command:
        """Hand a validated command to the loop: urgent ones run now, the rest are queued."""
        now = time.monotonic()
        cmd = Command(action, args, user, next(self._command_ids), now, now + self.command_timeout_s)
        if action in IMMEDIATE_ACTIONS and self._urgent is not None:
            self._run(self._urgent, cmd)
            return cmd
        with self._lock:
            self._queue.append(cmd)
        return cmd

    def expire(self, cmd: Command) -> None:
        """Withdraw a queued command whose requester gave up waiting, so it never runs late."""
        with self._lock:
            try:
                self._queue.remove(cmd)
            except ValueError:
                return  # the loop already took it; its result will still be recorded
        self._finish(cmd, "expired", "not executed: the loop did not take it in time")

    def latest(self) -> Snapshot | None:
        """The newest snapshot, or None before the first publish."""
        with self._lock:
            return self._latest

    def snapshot_at(self, seq: int) -> Snapshot | None:
        """A recent snapshot by frame sequence number, if still in the history."""
        with self._lock:
            return self._history.get(seq)

    def wait_newer(self, seq: int, timeout_s: float) -> Snapshot | None:
        """Block until a snapshot newer than seq is published; returns it or None on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self._latest is None or self._latest.seq <= seq:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._new_snapshot.wait(left)
            return self._latest

    def wait_changed(self, version: int, timeout_s: float) -> int:
        """Block until something the page shows changed after `version` (or timeout_s); the current version."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self._version <= version:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._new_snapshot.wait(left)
            return self._version

    def fps(self) -> float:
        """Publish rate over the last ~60 frames, in frames per second."""
        with self._lock:
            times = list(self._publish_times)
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def stage_percentiles(self) -> dict[str, dict[str, float]]:
        """Per-stage p50/p95 in ms over the last ~120 frames."""
        with self._lock:
            window = list(self._stage_window)
        stages: dict[str, list[float]] = {}
        for timings in window:
            for name, ms in timings.items():
                stages.setdefault(name, []).append(float(ms))
        return {
            name: {"p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95))}
            for name, v in stages.items()
        }

    def events(self, after: int = 0) -> list[dict[str, Any]]:
        """Event log entries numbered above `after`, oldest first."""
        with self._lock:
            return [e for e in self._events if e["n"] > after]

    def pending_count(self) -> int:
        """Commands waiting for the loop thread."""
        with self._lock:
            return len(self._queue)

    def touch_viewer(self) -> None:
        """Note that a client is watching, so the video encoder runs."""
        self.t_last_viewer = time.monotonic()

    # ---- shared ----------------------------------------------------------------------------

    def _run(self, handler: Handler, cmd: Command) -> None:
        try:
            message = handler(cmd)
        except self._refusals as exc:
            self._finish(cmd, "refused", str(exc))
        except Exception as exc:  # noqa: BLE001 - a handler bug must not kill the loop; counted and logged
            self.counters["handler_errors"] += 1
            log.exception("console command %s failed in the handler", cmd.action)
            self._finish(cmd, "failed", f"{type(exc).__name__}: {exc}")
        else:
            self._finish(cmd, "ok", message or "done")

    def _finish(self, cmd: Command, status: str, message: str) -> None:
        cmd.resolve(status, message)
        self.counters[f"commands_{status}"] += 1
        level = "info" if status == "ok" else "warning"
        self.event(f"{cmd.user}: {cmd.action} {_brief_args(cmd.args)} -> {status}: {message}", level)


def link_error_types() -> tuple[type[BaseException], ...]:
    """The link's own errors (a NACK, a timeout) are refusals too; firmware_protocol may be absent."""
    try:
        from firmware_protocol.errors import ProtocolError
    except ModuleNotFoundError:
        return ()
    return (ProtocolError,)


def _brief_args(args: Mapping[str, Any]) -> str:
    return " ".join(f"{k}={v}" for k, v in args.items() if k != "xyxy_px")


class EventLogHandler(logging.Handler):
    """The loop's log lines an operator needs, copied into the console's event log.

    Warnings and errors from every `coldpick.*` logger (link faults, MCU resets, failed picks, a silent
    camera), and the pick steps the planner logs at INFO. The console's own loggers are left out: its
    commands already reach the event log with their verdicts.
    """

    INFO_LOGGERS = ("coldpick.plan",)
    SKIP_LOGGERS = ("coldpick.console",)

    def __init__(self, bridge: ConsoleBridge):
        super().__init__(logging.INFO)
        self.bridge = bridge

    def filter(self, record: logging.LogRecord) -> bool:
        name = record.name
        if name.startswith(self.SKIP_LOGGERS):
            return False
        return record.levelno >= logging.WARNING or name.startswith(self.INFO_LOGGERS)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            level = "error" if record.levelno >= logging.ERROR else "warning" if record.levelno >= logging.WARNING else "info"
            self.bridge.event(record.getMessage(), level)
        except Exception:  # noqa: BLE001 - logging must never break the caller
            self.handleError(record)

