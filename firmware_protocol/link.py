"""The host side of the MCU link: handshake, stop-and-wait commands with retransmit, heartbeat, events, stats.

    link = open_link("emu", emulator_options=EmulatorOptions(time_scale=10))   # or "serial:///dev/ttyACM0?baud=921600"
    link.home(); link.wait_motion_done(timeout_s=30)
    link.move_to(1_200_000, 2_000_000, 600_000, speed_um_s=250_000); link.wait_motion_done(timeout_s=10)
    link.close()

Every public method is thread-safe. Commands are serialised (one in flight, PROTOCOL.md section 6); a
failed command raises (CommandFailed for a NACK, LinkTimeout after the last try), never returns quietly.
Events (MOTION_DONE, FAULT, BOOT, and the link's own RESET, LINK_LOST, LINK_RESTORED) go to `link.events`
(a queue) and to `on_event`, which runs on the reader thread: keep it quick and never call the link from it.
"""

from __future__ import annotations

import logging
import os
import queue
import secrets
import select
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Callable
from urllib.parse import parse_qs, urlsplit

import serial

try:
    from serial.serialposix import Serial as _PosixSerial
except ImportError:  # not a posix system: every port goes through pyserial's own read and write
    _PosixSerial = ()

from firmware_protocol import codec
from firmware_protocol.codec import FLAG, Message
from firmware_protocol.emulator import Emulator, EmulatorOptions, LineFaults
from firmware_protocol.errors import (
    CommandFailed, HandshakeError, LinkError, LinkTimeout, McuResetDetected, MotionFailed, ProtocolError,
)

log = logging.getLogger("coldpick.link")

READ_TIMEOUT_S = 0.02
WRITE_TIMEOUT_S = 1.0
RECENT_FRAMES = 64  # kept each way and dumped, decoded, when a command fails
EVENT_QUEUE_SIZE = 1000
KNOWN_STATUS_MAX_AGE_S = 0.25  # 2.5 MCU heartbeat periods: one lost heartbeat does not force a round trip
FAULT_LOG_INTERVAL_S = 1.0  # line faults are logged as one summary line at most this often
# The counters that mean the line or the MCU misbehaved; each increase is logged (summed per interval).
FAULT_COUNTERS = ("retransmits", "timeouts", "stale_replies", "crc_errors", "cobs_errors", "dropped_bytes",
                  "malformed", "events_missed", "events_dropped", "io_errors")


@dataclass(frozen=True)
class Event:
    """Something the caller should know about; `message` is the MCU frame behind it, if any."""

    kind: str  # MOTION_DONE, FAULT, BOOT, RESET, LINK_LOST, LINK_RESTORED
    t_s: float  # monotonic
    message: Message | None = None
    detail: str = ""


@dataclass(frozen=True)
class Status:
    """A STATUS reply, decoded: positions in um, vacuum in kPa, temperature in degC."""

    position_um: tuple[int, int, int]
    state: str
    homed: bool
    moving: bool
    suction_on: bool
    vacuum_ok: bool
    vacuum_kpa: float
    faults: tuple[str, ...]
    temperature_c: float
    motion_seq: int
    motion_result: str
    host_lost: bool
    uptime_ms: int

    @classmethod
    def from_message(cls, msg: Message) -> "Status":
        """Build from a STATUS message."""
        flags = msg.flags
        return cls(
            position_um=(msg.x_um, msg.y_um, msg.z_um), state=codec.STATES.get(msg.state, str(msg.state)),
            homed=bool(flags & FLAG["HOMED"]), moving=bool(flags & FLAG["MOVING"]),
            suction_on=bool(flags & FLAG["SUCTION_ON"]), vacuum_ok=bool(flags & FLAG["VACUUM_OK"]),
            vacuum_kpa=msg.vacuum_pa / 1000.0, faults=tuple(codec.bit_names(msg.faults, codec.FAULTS)),
            temperature_c=msg.temp_cdeg / 100.0, motion_seq=msg.motion_seq,
            motion_result=codec.MOTION_RESULTS.get(msg.motion_result, str(msg.motion_result)),
            host_lost=bool(flags & FLAG["HOST_LOST"]), uptime_ms=msg.uptime_ms)

    @property
    def position_world_m(self) -> tuple[float, float, float]:
        """The tool position in metres."""
        return tuple(v / 1e6 for v in self.position_um)


@dataclass(frozen=True)
class McuInfo:
    """What HELLO_REPLY said: versions, the last reset cause, and the envelope the MCU enforces."""

    proto_version: tuple[int, int]
    fw_version: tuple[int, int]
    reset_cause: str
    envelope_um: tuple[tuple[int, int], tuple[int, int], tuple[int, int]]
    speed_max_um_s: int

    @classmethod
    def from_message(cls, m: Message) -> "McuInfo":
        """Build from a HELLO_REPLY message."""
        return cls((m.proto_major, m.proto_minor), (m.fw_major, m.fw_minor),
                   codec.RESET_CAUSES.get(m.reset_cause, str(m.reset_cause)),
                   ((m.x_min_um, m.x_max_um), (m.y_min_um, m.y_max_um), (m.z_min_um, m.z_max_um)),
                   m.speed_max_um_s)


@dataclass(frozen=True)
class MotionResult:
    """How a HOME or MOVE_TO ended, and where the tool stood then (None if only a heartbeat told us)."""

    seq: int
    result: str
    position_um: tuple[int, int, int] | None

    @property
    def ok(self) -> bool:
        """True when the target was reached."""
        return self.result == "REACHED"


@dataclass
class LinkStats:
    """Link counters; `rtt_p50_ms`/`rtt_p99_ms` cover commands answered on their first try (Karn's rule)."""

    commands: int = 0
    retransmits: int = 0
    timeouts: int = 0
    nacks: int = 0
    stale_replies: int = 0
    frames_tx: int = 0
    frames_rx: int = 0
    crc_errors: int = 0
    cobs_errors: int = 0
    dropped_bytes: int = 0
    malformed: int = 0
    events: int = 0
    events_missed: int = 0
    events_dropped: int = 0  # the event queue was full
    callback_errors: int = 0
    resets: int = 0
    link_lost: int = 0
    io_errors: int = 0
    rtt_s: deque = field(default_factory=lambda: deque(maxlen=4096), repr=False)

    def percentile_ms(self, q: float) -> float:
        """The q-th percentile (0..100) of recent round-trip times in ms, NaN with no samples."""
        samples = sorted(self.rtt_s)
        if not samples:
            return float("nan")
        k = min(len(samples) - 1, max(0, round(q / 100.0 * (len(samples) - 1))))
        return samples[k] * 1000.0

    @property
    def rtt_p50_ms(self) -> float:
        """Median round-trip time, ms."""
        return self.percentile_ms(50)

    @property
    def rtt_p99_ms(self) -> float:
        """99th-percentile round-trip time, ms."""
        return self.percentile_ms(99)

    def counters(self) -> dict[str, int]:
        """Every counter (the RTT samples left out)."""
        return {k: v for k, v in self.__dict__.items() if k != "rtt_s"}

    def line(self) -> str:
        """One log line: the frame counts, every fault counter that is not zero, the RTT p50/p99."""
        counts = self.counters()
        always = ("commands", "frames_tx", "frames_rx")
        faults = [f"{k} {v}" for k, v in counts.items() if k not in always and v]
        return (", ".join(f"{counts[k]} {k.replace('_', ' ')}" for k in always) + "; " +
                (", ".join(faults) if faults else "no faults") +
                f"; RTT p50/p99 {self.rtt_p50_ms:.2f}/{self.rtt_p99_ms:.2f} ms over {len(self.rtt_s)} replies")

    def as_dict(self) -> dict:
        """Every counter plus the RTT percentiles, for logs and reports."""
        out = self.counters()
        out.update(rtt_samples=len(self.rtt_s), rtt_p50_ms=self.rtt_p50_ms, rtt_p99_ms=self.rtt_p99_ms)
        return out


REPLY_FOR = {"HELLO": "HELLO_REPLY", "GET_STATUS": "STATUS"}  # every other command is answered by ACK
MOTIONS = ("HOME", "MOVE_TO")  # acknowledged at the start; MOTION_DONE reports the end
MOTION_IDS = frozenset(codec.BY_NAME[m].msg_id for m in MOTIONS)


class HostLink:
    """One serial connection to one MCU. Use open_link(); start() and hello() are what it calls."""

    def __init__(self, port: serial.SerialBase, *, emulator: Emulator | None = None,
                 ack_timeout_s: float = codec.ACK_TIMEOUT_S, max_tries: int = codec.MAX_TRIES,
                 heartbeat_period_s: float = codec.HOST_HEARTBEAT_PERIOD_S,
                 link_lost_s: float = codec.HOST_LINK_LOST_S, on_event: Callable[[Event], None] | None = None):
        if not ack_timeout_s > 0 or max_tries < 1 or not heartbeat_period_s > 0:
            raise ProtocolError(f"link settings out of range: ack_timeout_s={ack_timeout_s} (>0), "
                                f"max_tries={max_tries} (>=1), heartbeat_period_s={heartbeat_period_s} (>0)")
        self.port = port
        self.emulator = emulator
        self.ack_timeout_s = ack_timeout_s
        self.max_tries = max_tries
        self.heartbeat_period_s = heartbeat_period_s
        self.link_lost_s = link_lost_s
        self.on_event = on_event
        self.events: queue.Queue[Event] = queue.Queue(EVENT_QUEUE_SIZE)
        self.stats = LinkStats()
        self.mcu_info: McuInfo | None = None
        self.heartbeat_enabled = True
        self._parser = codec.MessageParser()
        self._cmd_lock = threading.Lock()  # one command in flight
        self._write_lock = threading.Lock()
        self._cond = threading.Condition()  # guards everything the reader thread shares
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._seq = 0
        self._inflight_seq: int | None = None
        self._reply: Message | None = None
        self._session = 0
        self._session_valid = False
        self._needs_hello = False
        self._reset_generation = 0
        self._last_uptime_ms: int | None = None
        self._last_event_seq = 0
        self._last_rx = time.monotonic()
        self._lost = False
        self._io_error: Exception | None = None
        self._last_motion_seq = 0
        self._motion_started: dict[int, int] = {}  # motion seq -> reset generation when its ACK arrived
        self._motion_done: dict[int, MotionResult] = {}
        # What the MCU last said of itself (known_status): the last STATUS, kept current by MCU_HEARTBEAT
        # (state, flags, faults, motion), FAULT and MOTION_DONE (position at rest). _known_t: the newest
        # confirmation; _known_at_rest: no motion ACKed since the position was last reported at rest.
        self._known: Status | None = None
        self._known_t = 0.0
        self._known_at_rest = False
        self._newest_motion = 0  # SEQ of the last motion the MCU acknowledged if a MOVE_TO (0 for HOME)
        # (time, "tx"/"rx", message): described only when dumped, not on every frame sent or received
        self._recent: deque[tuple[float, str, Message]] = deque(maxlen=2 * RECENT_FRAMES)
        self._faults_logged = {name: 0 for name in FAULT_COUNTERS}
        self._faults_logged_t = time.monotonic()
        self._closed = False
        # time.monotonic() when the last frame's write returned (its bytes handed to the port): the bench's
        # "to the command written" span ends there, as its end-to-end span ends at the ACK.
        self.last_write_s = 0.0

    # ---- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the reader and heartbeat threads."""
        self.port.reset_input_buffer()
        self._faults_logged_t = time.monotonic()
        for target, name in ((self._reader, "coldpick-link-rx"), (self._heartbeat, "coldpick-link-hb")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)

    def close(self) -> None:
        """Stop the threads, close the port, and stop the emulator if this link started it (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        for thread in self._threads:
            thread.join(timeout=2)
        self._threads.clear()
        self.port.close()
        if self.emulator is not None:
            self.emulator.close()
        self._log_faults(time.monotonic(), force=True)
        log.info("link closed: %s", self.stats.line())

    def __enter__(self) -> "HostLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- commands -------------------------------------------------------------------------------
    def send(self, name: str, *, ack_timeout_s: float | None = None, tries: int | None = None,
             **fields: int) -> Message:
        """Send one command and return its reply (ACK, STATUS or HELLO_REPLY); raise on NACK or timeout."""
        with self._cmd_lock:
            self._check_usable()
            if self._needs_hello and name != "HELLO":
                log.warning("MCU was reset: handshaking again before %s", name)
                self._handshake_locked()
            reply = self._send_locked(name, fields, ack_timeout_s or self.ack_timeout_s, tries or self.max_tries)
            if name in MOTIONS:  # also for send("MOVE_TO", ...): wait_motion_done() then waits for this one
                self._last_motion_seq = reply.seq
            return reply

    def hello(self) -> McuInfo:
        """(Re)do the version handshake; opens a fresh session."""
        with self._cmd_lock:
            self._check_usable()
            return self._handshake_locked()

    def home(self) -> int:
        """Start homing; returns the motion's SEQ for wait_motion_done."""
        return self.send("HOME").seq

    def move_to(self, x_um: int, y_um: int, z_um: int, speed_um_s: int) -> int:
        """Start a straight-line move to (x, y, z) um at most at speed_um_s; returns the motion's SEQ."""
        return self.send("MOVE_TO", x_um=x_um, y_um=y_um, z_um=z_um, speed_um_s=speed_um_s).seq

    def suction(self, on: bool) -> None:
        """Open (True) or vent (False) the vacuum valve."""
        self.send("SUCTION", on=int(bool(on)))

    def get_status(self) -> Status:
        """Ask the MCU for its status."""
        reply = self.send("GET_STATUS")
        status = Status.from_message(reply)
        with self._cond:
            if not self._needs_hello:
                self._known, self._known_t = status, time.monotonic()
                self._known_at_rest = not status.moving and status.motion_result != "RUNNING"
        return status

    def known_status(self, max_age_s: float = KNOWN_STATUS_MAX_AGE_S) -> Status | None:
        """The MCU's status as its own messages report it, without a round trip; None when not sure.

        The last STATUS reply, with state, flags, faults and the last motion updated by every MCU_HEARTBEAT
        (every 100 ms) and FAULT, and the position by MOTION_DONE (the tool at rest). None while a motion
        may be running, after a reset, or when nothing confirmed it within max_age_s: then read STATUS.
        vacuum_kpa and temperature_c are those of the last STATUS reply (the VACUUM_OK flag is current).
        The MCU checks every command itself, so a move sent on this view in the instant after a fault is
        refused (NACK), never run.
        """
        with self._cond:
            if (self._known is None or not self._known_at_rest or self._needs_hello or not self._session_valid
                    or time.monotonic() - self._known_t > max_age_s):
                return None
            return self._known

    def stop(self) -> None:
        """Decelerate any motion to rest (MOTION_DONE STOPPED follows)."""
        self.send("STOP")

    def estop(self) -> None:
        """Stop at once and latch the e-stop; suction is kept. Clear with reset(), then home()."""
        self.send("ESTOP")

    def reset(self) -> None:
        """Clear latched faults and the e-stop latch (CommandFailed CANNOT_CLEAR if a cause persists)."""
        self.send("RESET", mode=0)

    def reboot(self, timeout_s: float = 2.0) -> McuInfo:
        """Reboot the MCU, wait until the reset is seen, and handshake again."""
        generation = self._reset_generation
        self.send("RESET", mode=1)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._reset_generation == generation:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise LinkTimeout(f"MCU did not reboot within {timeout_s:.1f} s of RESET mode 1")
                self._cond.wait(remaining)
        return self.hello()

    def wait_motion_done(self, timeout_s: float, seq: int | None = None, check: bool = True) -> MotionResult:
        """Block until motion `seq` (default: the last one started) ends; MotionFailed unless it REACHED."""
        seq = self._last_motion_seq if seq is None else seq
        deadline = time.monotonic() + timeout_s
        with self._cond:
            generation = self._motion_started.get(seq, self._reset_generation)
            while seq not in self._motion_done:
                if self._reset_generation != generation:
                    raise McuResetDetected(f"MCU reset while motion seq {seq} was running; re-home before moving")
                self._raise_if_broken()
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise LinkTimeout(f"motion seq {seq} not done within {timeout_s:.2f} s")
                self._cond.wait(min(remaining, 0.1))
            result = self._motion_done[seq]
        if check and not result.ok:
            raise MotionFailed(result.seq, result.result, result.position_um)
        return result

    def wait_vacuum(self, timeout_s: float, poll_s: float = 0.02) -> bool:
        """Poll STATUS until VACUUM_OK (True) or the timeout (False)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self.get_status().vacuum_ok:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def next_event(self, timeout_s: float) -> Event | None:
        """The next queued event, or None after timeout_s."""
        try:
            return self.events.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def set_heartbeat(self, enabled: bool) -> None:
        """Pause or resume the host heartbeat (pausing it trips the MCU watchdog, as a hung host would)."""
        self.heartbeat_enabled = enabled

    def recent_frames(self) -> list[str]:
        """The last frames each way, decoded, oldest first (heartbeats left out)."""
        with self._cond:
            return [f"{t:12.3f} {d} {codec.describe(msg)}" for t, d, msg in self._recent]

    @property
    def reset_count(self) -> int:
        """How many MCU resets this link has detected."""
        return self.stats.resets

    # ---- internals: sending ---------------------------------------------------------------------
    def _check_usable(self) -> None:
        if self._closed:
            raise LinkError("link is closed")
        with self._cond:
            self._raise_if_broken()

    def _raise_if_broken(self) -> None:
        if self._io_error is not None:
            raise LinkError(f"serial port {self.port.port!r} failed: {self._io_error}")

    def _next_seq(self) -> int:
        self._seq = self._seq % 255 + 1
        return self._seq

    def _handshake_locked(self) -> McuInfo:
        nonce = secrets.randbits(32) or 1
        with self._cond:
            self._session_valid = False
        self._write(b"\x00", None)  # flush any half frame in the MCU's receive buffer
        try:
            reply = self._send_locked("HELLO", dict(proto_major=codec.PROTO_MAJOR, proto_minor=codec.PROTO_MINOR,
                                                   host_nonce=nonce), self.ack_timeout_s, self.max_tries)
        except CommandFailed as exc:
            if exc.code == "VERSION":
                raise HandshakeError(f"MCU speaks protocol major version {exc.detail}, "
                                     f"this host speaks {codec.PROTO_MAJOR}") from None
            raise HandshakeError(f"HELLO refused: {exc}") from None
        if reply.proto_major != codec.PROTO_MAJOR or reply.session != nonce:
            raise HandshakeError(f"bad HELLO_REPLY: proto {reply.proto_major}.{reply.proto_minor}, "
                                 f"session {reply.session:#x} for nonce {nonce:#x}")
        info = McuInfo.from_message(reply)
        with self._cond:
            self._session = nonce
            self._session_valid = True
            self._needs_hello = False
            self._last_uptime_ms = reply.uptime_ms
            self.mcu_info = info
        log.info("MCU session %#010x: protocol %d.%d, firmware %d.%d, last reset %s", nonce, *info.proto_version,
                 *info.fw_version, info.reset_cause)
        return info

    def _send_locked(self, name: str, fields: dict, ack_timeout_s: float, tries: int) -> Message:
        seq = self._next_seq()
        msg = codec.build(name, seq, **fields)
        wire = codec.encode(msg)
        with self._cond:
            self.stats.commands += 1
            self._inflight_seq, self._reply = seq, None
            self._motion_started.pop(seq, None)
            self._motion_done.pop(seq, None)
        reply, attempt, t_sent = None, 0, 0.0
        try:
            for attempt in range(1, tries + 1):
                if attempt > 1:
                    with self._cond:
                        self.stats.retransmits += 1
                    log.debug("%s seq %d: no reply in %.0f ms, sending try %d of %d", name, seq,
                              ack_timeout_s * 1000, attempt, tries)
                t_sent = time.monotonic()
                self._write(wire, msg)
                deadline = t_sent + ack_timeout_s
                with self._cond:
                    while self._reply is None:
                        self._raise_if_broken()
                        remaining = deadline - time.monotonic()
                        if remaining <= 0 or self._stop.is_set():
                            break
                        self._cond.wait(remaining)
                    reply = self._reply
                if reply is not None:
                    break
        finally:
            with self._cond:
                self._inflight_seq = None
        if reply is None:
            with self._cond:
                self.stats.timeouts += 1
            self._dump_recent(f"{name} seq {seq} timed out")
            raise LinkTimeout(f"{name} seq {seq}: no reply after {tries} tries of {ack_timeout_s * 1000:.0f} ms "
                              "(it may or may not have run; read STATUS)")
        if attempt == 1:
            with self._cond:
                self.stats.rtt_s.append(time.monotonic() - t_sent)
        return self._check_reply(msg, reply)

    def _check_reply(self, msg: Message, reply: Message) -> Message:
        if reply.name == "NACK":
            code = codec.NACK_CODES.get(reply.code, str(reply.code))
            with self._cond:
                self.stats.nacks += 1
            if code == "NO_SESSION" and msg.name != "HELLO":
                self._reset_detected("NACK NO_SESSION")
            raise CommandFailed(msg.name, code, reply.detail)
        expected = REPLY_FOR.get(msg.name, "ACK")
        if reply.name != expected or (expected == "ACK" and reply.cmd_id != msg.spec.msg_id):
            self._dump_recent(f"{msg.name} seq {msg.seq} got {reply.name}")
            raise ProtocolError(f"{msg.name} seq {msg.seq}: expected {expected}, got {codec.describe(reply)}")
        return reply

    def _write(self, wire: bytes, msg: Message | None) -> None:
        with self._write_lock:
            if msg is not None:
                with self._cond:  # recorded before the write, so the dump never shows a reply before its command
                    self.stats.frames_tx += 1
                    if msg.spec.kind != "heartbeat":
                        self._recent.append((time.monotonic(), "tx", msg))
            try:
                self._port_write(wire)
                self.last_write_s = time.monotonic()
            except (serial.SerialException, OSError) as exc:
                with self._cond:
                    self.stats.io_errors += 1
                raise LinkError(f"write to {self.port.port!r} failed: {exc}") from exc

    def _dump_recent(self, why: str) -> None:
        log.warning("%s; last frames:\n  %s", why, "\n  ".join(self.recent_frames()) or "(none)")

    # ---- internals: receiving -------------------------------------------------------------------
    def _read_some(self) -> bytes:
        """What has arrived (b"" after READ_TIMEOUT_S of nothing). On a posix serial device (a tty or the
        emulator's pty): select and one os.read of everything waiting, as pyserial's read does it but without
        reading the first byte alone (read(1), then in_waiting, then the rest: two passes a frame)."""
        fd = self.port.fd if isinstance(self.port, _PosixSerial) else None
        if fd is None:
            data = self.port.read(max(1, self.port.in_waiting))
            waiting = self.port.in_waiting if data else 0  # the rest of a frame that came with its first byte
            return data + self.port.read(waiting) if waiting else data
        if not select.select([fd], [], [], READ_TIMEOUT_S)[0]:
            return b""
        try:
            data = os.read(fd, 4096)
        except (BlockingIOError, InterruptedError):
            return b""
        if not data:  # pyserial's words for it
            raise serial.SerialException("device reports readiness to read but returned no data "
                                         "(device disconnected or multiple access on port?)")
        return data

    def _port_write(self, wire: bytes) -> None:
        """All of wire to the port; on a posix serial device by os.write, waiting for room only when it is
        full (pyserial's write waits for writability after every write, a select a frame), up to 1 s."""
        fd = self.port.fd if isinstance(self.port, _PosixSerial) else None
        if fd is None:
            self.port.write(wire)
            return
        view, deadline = memoryview(wire), None
        while view:
            try:
                view = view[os.write(fd, view):]
            except BlockingIOError:
                deadline = deadline or time.monotonic() + WRITE_TIMEOUT_S
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([], [fd], [], left)[1]:
                    raise serial.SerialTimeoutException(f"write timeout ({WRITE_TIMEOUT_S:g} s)") from None

    def _reader(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._read_some()
            except (serial.SerialException, OSError, TypeError) as exc:
                if self._stop.is_set():
                    return
                log.error("serial read failed, link is down: %s", exc)
                with self._cond:
                    self.stats.io_errors += 1
                    self._io_error = exc
                    self._cond.notify_all()
                return
            if not data:
                continue
            messages = self._parser.feed(data)
            frames = self._parser.frames  # its counters read straight (counters() builds two dicts a read)
            with self._cond:
                self.stats.crc_errors, self.stats.cobs_errors = frames.crc_errors, frames.cobs_errors
                self.stats.dropped_bytes, self.stats.malformed = frames.dropped_bytes, self._parser.malformed
            for msg in messages:
                self._dispatch(msg)

    def _dispatch(self, msg: Message) -> None:
        now = time.monotonic()
        restored = False
        with self._cond:
            self.stats.frames_rx += 1
            self._last_rx = now
            if self._lost:
                self._lost, restored = False, True
            kind = msg.spec.kind
            if kind != "heartbeat":
                self._recent.append((now, "rx", msg))
            if kind == "reply":
                if msg.seq == self._inflight_seq and self._reply is None:
                    self._reply = msg
                    if msg.name == "ACK" and msg.cmd_id in MOTION_IDS:
                        self._motion_started[msg.seq] = self._reset_generation
                        self._known_at_rest = False
                        self._newest_motion = msg.seq if msg.cmd_id == codec.BY_NAME["MOVE_TO"].msg_id else 0
                else:
                    self.stats.stale_replies += 1
                self._cond.notify_all()
        if restored:
            self._emit(Event("LINK_RESTORED", now, detail="MCU frames arriving again"))
        if kind == "heartbeat":
            self._on_mcu_state(msg, now)
        elif kind == "event":
            self._on_event(msg, now)

    def _on_mcu_state(self, msg: Message, now: float) -> None:
        with self._cond:
            reason = ""
            if self._session_valid and msg.session != self._session:
                reason = f"MCU heartbeat carries session {msg.session:#x}, not {self._session:#x}"
            elif (self._session_valid and self._last_uptime_ms is not None
                  and msg.uptime_ms < self._last_uptime_ms and self._last_uptime_ms - msg.uptime_ms < 1 << 31):
                reason = f"MCU uptime went back from {self._last_uptime_ms} to {msg.uptime_ms} ms"
            self._last_uptime_ms = msg.uptime_ms
            recovered = not reason and self._motion_end_unseen(msg.motion_seq, msg.motion_result, from_state=True)
            if not reason:
                self._known_from_heartbeat(msg, now)
        if reason:
            self._reset_detected(reason)
        elif recovered:
            result = codec.MOTION_RESULTS.get(msg.motion_result, str(msg.motion_result))
            self._emit(Event("MOTION_DONE", now, None, f"motion seq {msg.motion_seq} {result} "
                                                      "(learned from MCU_HEARTBEAT; the event was lost)"))
            self._note_motion(msg.motion_seq, msg.motion_result, None)

    def _known_from_heartbeat(self, msg: Message, now: float) -> None:
        """Bring the known status up to date from an MCU_HEARTBEAT (under self._cond)."""
        known = self._known
        if known is None:
            return
        flags = msg.flags
        result = codec.MOTION_RESULTS.get(msg.motion_result, str(msg.motion_result))
        moving = bool(flags & FLAG["MOVING"]) or result == "RUNNING"
        if moving or msg.motion_seq != known.motion_seq:
            self._known_at_rest = False  # a motion the position does not reflect (yet): MOTION_DONE will tell
        self._known = replace(known, state=codec.STATES.get(msg.state, str(msg.state)),
                              homed=bool(flags & FLAG["HOMED"]), moving=moving,
                              suction_on=bool(flags & FLAG["SUCTION_ON"]), vacuum_ok=bool(flags & FLAG["VACUUM_OK"]),
                              host_lost=bool(flags & FLAG["HOST_LOST"]),
                              faults=tuple(codec.bit_names(msg.faults, codec.FAULTS)),
                              motion_seq=msg.motion_seq, motion_result=result, uptime_ms=msg.uptime_ms)
        self._known_t = now

    def _known_from_event(self, msg: Message) -> None:
        """FAULT and MOTION_DONE change the known status at once (under self._cond)."""
        known = self._known
        if known is None:
            return
        if msg.name == "FAULT":
            self._known = replace(known, state=codec.STATES.get(msg.state, str(msg.state)),
                                  faults=tuple(codec.bit_names(msg.faults, codec.FAULTS)))
        elif msg.name == "MOTION_DONE" and msg.motion_seq == self._newest_motion:
            # The end of the last MOVE_TO sent puts the tool at rest where the event says, and the MCU back
            # in IDLE (PROTOCOL.md section 5). A motion ended by a fault or an e-stop is followed by the FAULT
            # event: until a STATUS says more, the view is not trusted.
            result = codec.MOTION_RESULTS.get(msg.result, str(msg.result))
            state = "IDLE" if known.state in ("MOVING", "STOPPING") else known.state
            self._known = replace(known, position_um=(msg.x_um, msg.y_um, msg.z_um), moving=False, state=state,
                                  motion_seq=msg.motion_seq, motion_result=result)
            self._known_at_rest = result in ("REACHED", "STOPPED")

    def _on_event(self, msg: Message, now: float) -> None:
        with self._cond:
            self.stats.events += 1
            self._known_from_event(msg)
            if msg.name != "BOOT" and self._last_event_seq:
                gap = (msg.seq - self._last_event_seq % 255 - 1) % 255
                self.stats.events_missed += gap
            self._last_event_seq = msg.seq
        if msg.name == "FAULT":
            log.warning("MCU fault: %s (state %s)", "|".join(codec.bit_names(msg.raised, codec.FAULTS)),
                        codec.STATES.get(msg.state))
        # Queue the event before waking waiters, so a caller that returns from a wait finds it queued.
        self._emit(Event(msg.name, now, msg, codec.describe(msg)))
        if msg.name == "MOTION_DONE":
            self._note_motion(msg.motion_seq, msg.result, (msg.x_um, msg.y_um, msg.z_um))
        elif msg.name == "BOOT":
            self._reset_detected(f"BOOT event, cause {codec.RESET_CAUSES.get(msg.reset_cause, msg.reset_cause)}")

    def _motion_end_unseen(self, seq: int, result: int, from_state: bool) -> bool:
        """True if (seq, result) reports an end not yet recorded. A heartbeat counts only after the ACK."""
        name = codec.MOTION_RESULTS.get(result, str(result))
        if seq == 0 or name in ("NONE", "RUNNING") or seq in self._motion_done:
            return False
        return not (from_state and seq not in self._motion_started)

    def _note_motion(self, seq: int, result: int, position_um) -> None:
        with self._cond:
            if not self._motion_end_unseen(seq, result, from_state=False):
                return
            name = codec.MOTION_RESULTS.get(result, str(result))
            self._motion_done[seq] = MotionResult(seq, name, tuple(position_um) if position_um else None)
            self._cond.notify_all()

    def _reset_detected(self, reason: str) -> None:
        with self._cond:
            if not self._session_valid:
                return
            self._session_valid = False
            self._needs_hello = True
            self._known = None
            self.stats.resets += 1
        log.warning("MCU reset detected (%s): session lost, homing lost, valve vented", reason)
        self._emit(Event("RESET", time.monotonic(), detail=reason))
        with self._cond:
            self._reset_generation += 1
            self._cond.notify_all()

    def _emit(self, event: Event) -> None:
        try:
            self.events.put_nowait(event)
        except queue.Full:
            with self._cond:
                self.stats.events_dropped += 1
            self.events.get_nowait()
            self.events.put_nowait(event)
        if self.on_event is not None:
            try:
                self.on_event(event)
            except Exception:  # a broken callback must not kill the reader thread; it is logged and counted
                with self._cond:
                    self.stats.callback_errors += 1
                log.exception("on_event callback failed for %s", event.kind)

    def _heartbeat(self) -> None:
        t0 = time.monotonic()
        while not self._stop.wait(self.heartbeat_period_s):
            now = time.monotonic()
            if self.heartbeat_enabled:
                beat = codec.build("HEARTBEAT", 0, host_uptime_ms=int((now - t0) * 1000) & 0xFFFFFFFF)
                try:
                    self._write(codec.encode(beat), beat)
                except LinkError as exc:
                    log.error("heartbeat not sent: %s", exc)
            with self._cond:
                lost = not self._lost and now - self._last_rx > self.link_lost_s
                if lost:
                    self._lost = True
                    self.stats.link_lost += 1
            if lost:
                log.error("no frame from the MCU for %.0f ms: link lost", self.link_lost_s * 1000)
                self._emit(Event("LINK_LOST", now, detail=f"no MCU frame for {self.link_lost_s:.1f} s"))
            self._log_faults(now)

    def _log_faults(self, now: float, force: bool = False) -> None:
        """One warning line with what the fault counters gained since the last one (at most once per interval)."""
        if not force and now - self._faults_logged_t < FAULT_LOG_INTERVAL_S:
            return
        with self._cond:
            totals = {name: getattr(self.stats, name) for name in FAULT_COUNTERS}
        gained = {name: totals[name] - self._faults_logged[name] for name in FAULT_COUNTERS}
        if not any(gained.values()):
            return
        log.warning("link faults in the last %.1f s: %s (totals: %s)", now - self._faults_logged_t,
                    ", ".join(f"+{v} {k}" for k, v in gained.items() if v),
                    ", ".join(f"{k} {v}" for k, v in totals.items() if v))
        self._faults_logged, self._faults_logged_t = totals, now


def _emu_options(base: EmulatorOptions | None, query: dict[str, list[str]]) -> EmulatorOptions:
    """`emu?time_scale=10&seed=3&noise=0.01` query keys layered over the given options."""
    changes: dict = {}
    try:
        if "time_scale" in query:
            changes["time_scale"] = float(query["time_scale"][0])
        if "seed" in query:
            changes["seed"] = int(query["seed"][0])
        if "noise" in query:
            noise = float(query["noise"][0])
            if not 0.0 <= noise <= 1.0:
                raise LinkError(f"emu URL option noise={query['noise'][0]}: expected a per-byte fault rate in 0..1")
            changes["rx_faults"] = changes["tx_faults"] = LineFaults(drop_rate=noise / 2, flip_rate=noise / 2)
    except ValueError as exc:
        raise LinkError(f"bad emu URL option: {exc}; expected time_scale=<float>, seed=<int>, noise=<rate>") from None
    unknown = set(query) - {"time_scale", "seed", "noise"}
    if unknown:
        raise LinkError(f"unknown emu URL option(s) {sorted(unknown)}; known: time_scale, seed, noise")
    return replace(base or EmulatorOptions(), **changes)


# pyserial's serial_for_url handlers (serial/urlhandler/protocol_*.py)
PYSERIAL_SCHEMES = ("socket", "rfc2217", "loop", "spy", "alt", "hwgrep", "cp2110")


def open_link(url: str, *, emulator_options: EmulatorOptions | None = None, handshake: bool = True,
              baudrate: int = codec.BAUD, **link_options) -> HostLink:
    """Open a link by URL and handshake: `emu[?time_scale=10]`, `serial:///dev/ttyACM0?baud=921600`,
    a device path, or any pyserial URL (`socket://host:port`, `rfc2217://...`, `loop://`)."""
    split = urlsplit(url)
    emulator = None
    port_url = url
    if split.scheme in ("", "emu") and (split.path == "emu" or split.scheme == "emu"):
        emulator = Emulator(_emu_options(emulator_options, parse_qs(split.query))).start()
        port_url = emulator.tty_path
    elif split.scheme == "serial":
        query = parse_qs(split.query)
        port_url = split.path
        try:
            baudrate = int(query.get("baud", [baudrate])[0])
        except ValueError:
            raise LinkError(f"{url!r}: baud must be an integer, got {query['baud'][0]!r}") from None
        if not port_url:
            raise LinkError(f"{url!r}: no device path; expected serial:///dev/ttyACM0?baud=921600")
    elif split.scheme and split.scheme not in PYSERIAL_SCHEMES and len(split.scheme) > 1:  # (C: is a path)
        raise LinkError(f"unknown link URL {url!r}; use emu, serial:///dev/ttyACM0?baud=921600, a device path, or "
                        f"a pyserial URL ({', '.join(s + '://' for s in PYSERIAL_SCHEMES)})")
    try:
        port = serial.serial_for_url(port_url, baudrate=baudrate, timeout=READ_TIMEOUT_S,
                                     write_timeout=WRITE_TIMEOUT_S)
    except (serial.SerialException, ValueError) as exc:
        if emulator is not None:
            emulator.close()
        raise LinkError(f"cannot open serial link {url!r}: {exc}") from None
    link = HostLink(port, emulator=emulator, **link_options)
    try:
        link.start()
        if handshake:
            link.hello()
    except BaseException:
        link.close()
        raise
    return link
