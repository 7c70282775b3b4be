"""The firmware emulator: the Mcu served on a real pty, with line-fault injection, in one background thread.

    with Emulator(EmulatorOptions(time_scale=10)) as emu:
        print(emu.tty_path)               # open it with pyserial, or open_link("emu") does all of this
        emu.stall_axis("z")               # fault injection, thread-safe, at any time

Hooks for the synthetic scene: `surface_probe(xyz_world_m) -> carton or None` decides whether the cup
seals (without one the cup seals on nothing and vacuum never builds: `mcu.no_surface`);
`on_grip(carton, xyz_world_m)` / `on_release(carton, xyz_world_m)` run when vacuum takes or lets go of it.
Hooks run on the emulator thread with its lock held: keep them quick, and never call the emulator from them.
"""

from __future__ import annotations

import errno
import logging
import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass, field, replace
from typing import Any

from firmware_protocol import codec
from firmware_protocol.errors import ProtocolError
from firmware_protocol.kinematics import AXES
from firmware_protocol.mcu import GripHook, LogEntry, Mcu, McuConfig, ScaledClock, SurfaceProbe

log = logging.getLogger("coldpick.emulator")

TX_BUFFER_LIMIT = 64 * 1024  # like a USB CDC FIFO that nobody drains: beyond this, the oldest bytes go
IDLE_TICK_S = 0.020
BUSY_TICK_S = 0.002


@dataclass(frozen=True)
class LineFaults:
    """Per-byte fault rates on one direction of the line (each in 0..1)."""

    drop_rate: float = 0.0
    flip_rate: float = 0.0  # one random bit of the byte inverted
    dup_rate: float = 0.0  # the byte sent twice

    def __post_init__(self):
        for name in ("drop_rate", "flip_rate", "dup_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ProtocolError(f"line fault {name} = {value}: expected a rate in 0..1")

    @property
    def active(self) -> bool:
        """True when any rate is nonzero."""
        return bool(self.drop_rate or self.flip_rate or self.dup_rate)


class LineNoise:
    """Applies LineFaults to a byte stream with its own seeded RNG, counting what it did."""

    def __init__(self, faults: LineFaults, rng: random.Random):
        self.faults = faults
        self.rng = rng
        self.dropped = self.flipped = self.duplicated = 0

    def apply(self, data: bytes) -> bytes:
        """The bytes as the far end receives them."""
        f = self.faults
        if not f.active:
            return data
        out = bytearray()
        for byte in data:
            r = self.rng.random()
            if r < f.drop_rate:
                self.dropped += 1
                continue
            if r < f.drop_rate + f.flip_rate:
                byte ^= 1 << self.rng.randrange(8)
                self.flipped += 1
            out.append(byte)
            if self.rng.random() < f.dup_rate:
                out.append(byte)
                self.duplicated += 1
        return bytes(out)

    def counters(self) -> dict[str, int]:
        """What the noise did so far."""
        return dict(dropped=self.dropped, flipped=self.flipped, duplicated=self.duplicated)


@dataclass
class EmulatorOptions:
    """Everything an emulator is built from; `open_link("emu", emulator_options=...)` takes one too."""

    time_scale: float = 1.0  # mechanics (axes, vacuum) run this much faster; protocol timers stay real
    config: McuConfig = field(default_factory=McuConfig)
    surface_probe: SurfaceProbe | None = None  # None: the cup seals on nothing (mcu.no_surface)
    on_grip: GripHook | None = None
    on_release: GripHook | None = None
    rx_faults: LineFaults = field(default_factory=LineFaults)  # host -> MCU bytes
    tx_faults: LineFaults = field(default_factory=LineFaults)  # MCU -> host bytes
    reply_delay_s: float = 0.0  # replies (not events or heartbeats) held back this long
    seed: int = 0


def axis_index(axis: str | int) -> int:
    """'x'/'y'/'z' or 0/1/2 -> 0/1/2."""
    if isinstance(axis, int) and 0 <= axis < 3:
        return axis
    if isinstance(axis, str) and axis.lower() in AXES:
        return AXES.index(axis.lower())
    raise ProtocolError(f"unknown axis {axis!r}: expected x, y, z or 0..2")


class Emulator:
    """The MCU on a fresh pty. start() opens it; close() stops the thread and closes both fds."""

    def __init__(self, options: EmulatorOptions | None = None, **overrides: Any):
        self.options = replace(options or EmulatorOptions(), **overrides)
        opts = self.options
        self.clock = ScaledClock(opts.time_scale)
        self._lock = threading.RLock()
        self.mcu = Mcu(opts.config, self.clock, surface_probe=opts.surface_probe,
                       on_grip=opts.on_grip, on_release=opts.on_release)
        rng = random.Random(opts.seed)
        self.rx_noise = LineNoise(opts.rx_faults, random.Random(rng.random()))
        self.tx_noise = LineNoise(opts.tx_faults, random.Random(rng.random()))
        self.parser = codec.FrameParser()
        self.rx_bytes = self.tx_bytes = self.tx_overflow_bytes = 0
        self.muted = False
        self._pending: list[tuple[float, bytes]] = []  # (due wall time, frame), for delayed replies
        self._txbuf = bytearray()
        self._master = self._slave = self._wake_r = self._wake_w = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.tty_path = ""

    # ---- lifecycle ------------------------------------------------------------------------------
    def start(self) -> "Emulator":
        """Open the pty and start serving it; returns self."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: bytes pass untouched
        os.set_blocking(self._master, False)
        self._wake_r, self._wake_w = os.pipe()
        self.tty_path = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self._run, name="coldpick-emulator", daemon=True)
        self._thread.start()
        log.info("emulator serving %s (time_scale %g)", self.tty_path, self.options.time_scale)
        return self

    def close(self) -> None:
        """Stop the thread and close every fd it owns (idempotent)."""
        self._stop.set()
        if self._wake_w >= 0:
            os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout=5)
            if self._thread.is_alive():
                raise ProtocolError("emulator thread did not stop within 5 s")
            self._thread = None
        for name in ("_master", "_slave", "_wake_r", "_wake_w"):
            fd = getattr(self, name)
            if fd >= 0:
                os.close(fd)
                setattr(self, name, -1)

    def __enter__(self) -> "Emulator":
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the serving loop -----------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            readable, _, _ = select.select([self._master, self._wake_r], [self._master] if self._txbuf else [], [],
                                           self._timeout())
            data = b""
            if self._master in readable:
                data = self._read()
            with self._lock:
                out: list[tuple[str, bytes]] = []
                if data:
                    self.rx_bytes += len(data)
                    for frame in self.parser.feed(self.rx_noise.apply(data)):
                        out += self.mcu.handle_frame(frame, defer=True)  # a motion starts after its reply
                    if out:  # the replies go out before the mechanics' tick, as a real MCU answers first
                        self._schedule(out)
                        self._flush()
                        out = []
                    self.mcu.start_deferred()
                out += self.mcu.tick()
                self._schedule(out)
                self._flush()

    def _timeout(self) -> float:
        with self._lock:
            now = time.monotonic()
            deadline = self.mcu.next_deadline_wall()
            if self._pending:
                deadline = min(deadline, self._pending[0][0])
            cap = BUSY_TICK_S if self.mcu.busy else IDLE_TICK_S
        return min(max(deadline - now, 0.0), cap)

    def _read(self) -> bytes:
        try:
            return os.read(self._master, 4096)
        except BlockingIOError:
            return b""
        except OSError as exc:  # EIO would mean nobody holds the slave; we always do, so it is a real error
            if exc.errno == errno.EIO:
                log.error("emulator: pty read failed with EIO")
                time.sleep(BUSY_TICK_S)
                return b""
            raise

    def _schedule(self, out: list[tuple[str, bytes]]) -> None:
        now = time.monotonic()
        for kind, wire in out:
            if self.muted:
                continue
            delay = self.options.reply_delay_s if kind == "reply" else 0.0
            self._pending.append((now + delay, wire))
        self._pending.sort(key=lambda item: item[0])

    def _flush(self) -> None:
        now = time.monotonic()
        while self._pending and self._pending[0][0] <= now:
            _, wire = self._pending.pop(0)
            self._txbuf += self.tx_noise.apply(wire)
        if len(self._txbuf) > TX_BUFFER_LIMIT:
            excess = len(self._txbuf) - TX_BUFFER_LIMIT
            del self._txbuf[:excess]
            self.tx_overflow_bytes += excess
        if self._txbuf:
            try:
                written = os.write(self._master, self._txbuf)
            except BlockingIOError:
                return
            self.tx_bytes += written
            del self._txbuf[:written]

    # ---- fault injection and hooks (thread-safe) ------------------------------------------------
    def set_line_faults(self, rx: LineFaults | None = None, tx: LineFaults | None = None) -> None:
        """Change the byte fault rates of either direction (None leaves it as it is)."""
        with self._lock:
            if rx is not None:
                self.rx_noise.faults = rx
            if tx is not None:
                self.tx_noise.faults = tx

    def set_reply_delay(self, delay_s: float) -> None:
        """Hold every reply back by delay_s (events and heartbeats are not delayed)."""
        with self._lock:
            self.options.reply_delay_s = delay_s

    def stall_axis(self, axis: str | int, stalled: bool = True) -> None:
        """Jam an axis (it stops following its command; the firmware latches STALL) or free it again."""
        i = axis_index(axis)
        with self._lock:
            (self.mcu.plant.stalled.add if stalled else self.mcu.plant.stalled.discard)(i)

    def press_limit(self, axis: str | int, pressed: bool = True) -> None:
        """Hold an axis's hard limit switch pressed (LIMIT fault, all axes stop) or release it."""
        i = axis_index(axis)
        with self._lock:
            (self.mcu.plant.limit_pressed.add if pressed else self.mcu.plant.limit_pressed.discard)(i)

    def press_estop(self, pressed: bool = True) -> None:
        """Push the machine's e-stop button (ESTOP latched, FAULT event) or pull it out again (RESET then works)."""
        with self._lock:
            self.mcu.plant.estop_pressed = pressed

    def set_vacuum_leak(self, leaking: bool = True) -> None:
        """A torn cup: vacuum cannot hold, so a gripped carton slips (VACUUM_LOST)."""
        with self._lock:
            self.mcu.plant.vacuum_leak = leaking

    def reset_mid_move(self, fraction: float = 0.5) -> None:
        """Reboot the MCU when the next MOVE_TO is `fraction` of the way through its duration."""
        if not 0.0 <= fraction <= 1.0:
            raise ProtocolError(f"reset_mid_move fraction {fraction}: expected 0..1")
        with self._lock:
            self.mcu.reset_at_fraction = fraction

    def reset_now(self) -> None:
        """Reboot the MCU at once (reset pin)."""
        with self._lock:
            self._schedule(self.mcu.reboot())

    def mute(self, muted: bool = True) -> None:
        """Stop sending anything (a hung MCU or a pulled cable, seen from the host)."""
        with self._lock:
            self.muted = muted

    def set_hooks(self, surface_probe: SurfaceProbe | None = None, on_grip: GripHook | None = None,
                  on_release: GripHook | None = None) -> None:
        """Install the scene hooks; a None argument leaves that hook as it is."""
        with self._lock:
            if surface_probe is not None:
                self.mcu.set_surface_probe(surface_probe)
            if on_grip is not None:
                self.mcu.on_grip = on_grip
            if on_release is not None:
                self.mcu.on_release = on_release

    # ---- introspection --------------------------------------------------------------------------
    def log_entries(self, kind: str | None = None) -> list[LogEntry]:
        """A copy of the firmware log, optionally of one kind (exec, dup, nack, event, boot, fault...)."""
        with self._lock:
            return [e for e in self.mcu.log if kind is None or e.kind == kind]

    def position_world_m(self) -> tuple[float, float, float]:
        """Where the cup truly is, metres."""
        with self._lock:
            return self.mcu.position_world_m()

    def counters(self) -> dict[str, Any]:
        """Byte, frame and noise counters of both directions."""
        with self._lock:
            return dict(rx_bytes=self.rx_bytes, tx_bytes=self.tx_bytes, tx_overflow_bytes=self.tx_overflow_bytes,
                        rx_parser=self.parser.counters(), rx_noise=self.rx_noise.counters(),
                        tx_noise=self.tx_noise.counters(), boots=self.mcu.boots,
                        duplicates=sum(1 for e in self.mcu.log if e.kind == "dup"))
