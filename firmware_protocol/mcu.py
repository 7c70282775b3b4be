"""The MCU firmware in pure Python: PROTOCOL.md sections 5-10 over a simulated gantry and vacuum cup.

`Mcu` does no I/O. It takes CRC-valid frames (`handle_frame`) and the passage of time (`tick`) and
returns the frames to send. The emulator (emulator.py) wraps it in a pty; the unit tests drive it with
a ManualClock. Two clocks: the mechanics (axes, vacuum) run on `clock.mech()`, which may be accelerated;
the protocol timers (watchdog, heartbeat, uptime) run on `clock.wall()`, because the host's timers do too.

The *plant* (true axis positions, vacuum, the carton on the cup, stalled axes, pressed limit switches)
survives a reboot; the firmware state does not.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

from firmware_protocol import codec
from firmware_protocol.codec import FAULT, FLAG, NACK, RESULT, STATE
from firmware_protocol.kinematics import AXES, AxisLimits, PathMotion, line_move

log = logging.getLogger("coldpick.emulator")

SurfaceProbe = Callable[[tuple[float, float, float]], Any]
GripHook = Callable[[Any, tuple[float, float, float]], None]
IDEMPOTENT = ("HELLO", "GET_STATUS")  # answered afresh on a retransmit; never deduplicated


def no_surface(xyz_world_m: tuple[float, float, float]) -> None:
    """The default surface probe: nothing to seal against, so vacuum never builds (the cup is in open air)."""
    return None


def surface_everywhere(xyz_world_m: tuple[float, float, float]) -> str:
    """A probe for manual demos: the cup seals wherever it is (explicit opt-in, never the default)."""
    return "surface"


@dataclass(frozen=True)
class McuConfig:
    """Firmware and plant parameters; the defaults are the coldpick gantry (DESIGN.md envelope)."""

    axes: tuple[AxisLimits, AxisLimits, AxisLimits] = (
        AxisLimits(0, 2_400_000, 1_000_000, 2_000_000),
        AxisLimits(0, 3_200_000, 1_000_000, 2_000_000),
        AxisLimits(0, 2_200_000, 500_000, 1_500_000),
    )
    speed_max_um_s: int = 1_000_000
    homing_speed_um_s: float = 200_000  # slow, so a switch is never hit hard
    limit_margin_um: float = 5_000  # hard limit switches sit this far outside the envelope
    stall_threshold_um: float = 2_000  # following error that latches STALL_*
    boot_position_um: tuple[float, float, float] = (1_000_000, 500_000, 1_000_000)
    vacuum_target_pa: float = 65_000  # sealed on a carton face
    vacuum_leak_pa: float = 1_500  # valve open in free air
    vacuum_ok_pa: float = 40_000
    vacuum_lost_pa: float = 25_000  # below this a gripped carton has slipped (valve open) or is released
    vacuum_build_tau_s: float = 0.15
    vacuum_vent_tau_s: float = 0.08
    ambient_cdeg: int = -1800  # a -18 degC cold store
    fw_version: tuple[int, int] = (1, 0)
    proto_version: tuple[int, int] = (codec.PROTO_MAJOR, codec.PROTO_MINOR)
    watchdog_s: float = codec.MCU_WATCHDOG_S
    heartbeat_period_s: float = codec.MCU_HEARTBEAT_PERIOD_S
    reboot_delay_s: float = 0.005  # RESET mode 1: time for the ACK to leave before the reboot

    @property
    def home_um(self) -> tuple[float, float, float]:
        """Where HOME ends: X and Y at their minimum switches, Z at its top switch."""
        x, y, z = self.axes
        return (float(x.min_um), float(y.min_um), float(z.max_um))


class ManualClock:
    """A clock the caller advances: `advance(dt)` moves wall time by dt and mechanics by dt * time_scale."""

    def __init__(self, time_scale: float = 1.0):
        self.time_scale = time_scale
        self._wall = 0.0
        self._mech = 0.0

    def wall(self) -> float:
        """Protocol time, seconds."""
        return self._wall

    def mech(self) -> float:
        """Mechanics time, seconds."""
        return self._mech

    def advance(self, dt_s: float) -> None:
        """Let dt_s of wall time pass."""
        self._wall += dt_s
        self._mech += dt_s * self.time_scale


class ScaledClock:
    """The real clock: wall = time.monotonic(), mechanics run `time_scale` times faster from creation."""

    def __init__(self, time_scale: float = 1.0):
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale}")
        self.time_scale = time_scale
        self._t0 = time.monotonic()

    def wall(self) -> float:
        """Protocol time, seconds (monotonic)."""
        return time.monotonic()

    def mech(self) -> float:
        """Mechanics time, seconds since the clock was made, scaled."""
        return (time.monotonic() - self._t0) * self.time_scale


@dataclass
class LogEntry:
    """One line of the emulator's log: what the firmware did with a frame, or an event it raised."""

    t_wall_s: float
    kind: str  # exec, dup, nack, event, boot, fault, grip, release, input
    name: str
    seq: int = 0
    values: dict = field(default_factory=dict)
    note: str = ""


@dataclass
class Plant:
    """The physical machine; it outlives firmware reboots."""

    mech_um: list[float]
    vacuum_pa: float = 0.0
    gripped: Any = None  # the object on the cup, as the surface probe returned it
    stalled: set[int] = field(default_factory=set)
    limit_pressed: set[int] = field(default_factory=set)
    vacuum_leak: bool = False
    estop_pressed: bool = False  # the machine's mushroom button: it latches mechanically until pulled out


class Mcu:
    """The firmware state machine over a Plant. Not thread-safe: the emulator serialises calls."""

    def __init__(self, config: McuConfig | None = None, clock=None, *,
                 surface_probe: SurfaceProbe | None = None,
                 on_grip: GripHook | None = None, on_release: GripHook | None = None,
                 log_size: int = 20_000):
        self.config = config or McuConfig()
        self.clock = clock or ScaledClock()
        self.surface_probe = surface_probe or no_surface
        self.on_grip = on_grip
        self.on_release = on_release
        self.plant = Plant(list(self.config.boot_position_um))
        self.log: deque[LogEntry] = deque(maxlen=log_size)
        self.boots = 0
        self.reset_at_fraction: float | None = None  # fault injection: reboot when a MOVE_TO is this far along
        self._probe_cache: tuple[tuple[float, ...], Any] | None = None
        self._last_mech_s = self.clock.mech()
        self._boot(codec.RESET_CAUSE["POWER_ON"])

    # ---- lifecycle ------------------------------------------------------------------------------
    def _boot(self, cause: int) -> None:
        now = self.clock.wall()
        self.boots += 1
        self.reset_cause = cause
        self.t_boot_wall = now
        self.state = STATE["IDLE"]
        self.session = 0
        self.homed = False
        self.valve_on = False
        self.faults = 0
        self.host_lost = False
        self.last_host_rx = now
        self.offset_um = list(self.plant.mech_um)  # step counters start at 0 where the axes stand
        self.motion: PathMotion | None = None
        self.motion_kind = ""  # "move", "home" or "brake"
        self.motion_seq = 0
        self.motion_result = RESULT["NONE"]
        self._brake_result = RESULT["STOPPED"]
        self._homing_axes: list[int] = []
        self._dedupe_key: tuple[int, int, bytes] | None = None
        self._dedupe_reply = b""
        self._event_seq = 0
        self._reboot_at: float | None = None
        self._next_heartbeat = now
        self._out: list[tuple[str, bytes]] = []
        self._deferred: Callable[[], None] | None = None  # an accepted motion's start (handle_frame(defer=True))
        self._record("boot", "BOOT", note=codec.RESET_CAUSES[cause])
        self._event("BOOT", reset_cause=cause, fw_major=self.config.fw_version[0],
                    fw_minor=self.config.fw_version[1], proto_major=self.config.proto_version[0],
                    proto_minor=self.config.proto_version[1])

    def reboot(self, cause: int = codec.RESET_CAUSE["EXTERNAL"]) -> list[tuple[str, bytes]]:
        """Reboot now (a reset pin, a brown-out): motors stop where they are, the valve closes."""
        self._boot(cause)
        return self._take_output()

    # ---- the protocol ---------------------------------------------------------------------------
    def handle_frame(self, frame: codec.Frame, defer: bool = False) -> list[tuple[str, bytes]]:
        """Process one CRC-valid host frame; return [(kind, wire bytes)] to send (kind: reply/event/heartbeat).

        defer: an accepted HOME or MOVE_TO is answered first and started after, by `start_deferred()`, which the
        caller runs as soon as the reply is on its way (the emulator: right after writing it), as firmware
        queues a motion and acknowledges it before planning it. Nothing may reach the Mcu in between: every
        other call runs the deferred start first. Its events come out of the next call (tick).
        """
        self.start_deferred()
        self._advance()
        self.last_host_rx = self.clock.wall()
        if self.host_lost:
            self.host_lost = False
            log.info("host heartbeat back")
        spec = codec.BY_ID.get(frame.msg_id)
        if spec is not None and spec.kind == "heartbeat":
            return self._take_output()
        if spec is None or spec.direction != "host>mcu":
            self._reply_raw(frame, self._nack_msg(frame.seq, frame.msg_id, "UNKNOWN_COMMAND", frame.msg_id))
        elif len(frame.payload) != spec.payload_size:
            self._reply_raw(frame, self._nack_msg(frame.seq, frame.msg_id, "BAD_LENGTH", len(frame.payload)))
        elif frame.seq == codec.SEQ_UNSEQUENCED:
            self._reply_raw(frame, self._nack_msg(0, frame.msg_id, "BAD_ARGUMENT", 0xFFFF))
        else:
            key = (frame.seq, frame.msg_id, frame.payload)
            if spec.name not in IDEMPOTENT and key == self._dedupe_key:
                self._record("dup", spec.name, frame.seq, note="retransmit: stored reply sent again")
                self._out.append(("reply", self._dedupe_reply))
            else:
                before, self._out = self._out, []
                reply = self._execute(codec.decode(frame))
                wire = codec.encode(reply)
                if spec.name not in IDEMPOTENT:
                    self._dedupe_key, self._dedupe_reply = key, wire
                self._out = before + [("reply", wire)] + self._out  # the reply precedes events it caused
                if not defer:
                    self.start_deferred()
        return self._take_output()

    def start_deferred(self) -> None:
        """Start the motion an accepted HOME or MOVE_TO deferred (handle_frame(defer=True)); nothing if none."""
        start, self._deferred = self._deferred, None
        if start is not None:
            start()

    def tick(self) -> list[tuple[str, bytes]]:
        """Advance mechanics and timers to now; return what the firmware sends meanwhile."""
        self.start_deferred()
        self._advance()
        return self._take_output()

    def next_deadline_wall(self) -> float:
        """The wall time by which tick() must run next (heartbeat, motion end, reboot, watchdog)."""
        wall = self.clock.wall()
        deadline = self._next_heartbeat
        if self._reboot_at is not None:
            deadline = min(deadline, self._reboot_at)
        if self.session and not self.host_lost:
            deadline = min(deadline, self.last_host_rx + self.config.watchdog_s)
        if self.motion is not None:
            scale = getattr(self.clock, "time_scale", 1.0)
            deadline = min(deadline, wall + max(self.motion.t_end_s - self.clock.mech(), 0.0) / scale)
        return deadline

    @property
    def busy(self) -> bool:
        """True while something physical is changing (axes moving, vacuum not settled)."""
        return self.motion is not None or self.valve_on or self.plant.vacuum_pa > 1.0

    # ---- command execution ----------------------------------------------------------------------
    def _execute(self, msg: codec.Message) -> codec.Message:
        name = msg.name
        if name == "HELLO":
            return self._hello(msg)
        if name == "GET_STATUS":
            return self._status(msg.seq)
        if name == "ESTOP":
            self._estop()
            return self._ack(msg)
        if not self.session:
            return self._nack(msg, "NO_SESSION")
        if name == "STOP":
            if self.motion is not None and self.motion_kind != "brake":
                self._brake(RESULT["STOPPED"])
            return self._ack(msg)
        if name == "SUCTION":
            self.valve_on = bool(msg.on)
            return self._ack(msg)
        if name == "RESET":
            return self._reset(msg)
        refusal = self._motion_refusal(msg)
        if refusal is not None:
            return self._nack(msg, *refusal)
        t_mech, t_wall = self.clock.mech(), self.clock.wall()  # the motion starts when it was accepted
        self._deferred = lambda: self._start_accepted(msg, t_mech, t_wall)
        return self._ack_msg(msg)  # logged as executed when it starts

    def _start_accepted(self, msg: codec.Message, t_mech: float, t_wall: float) -> None:
        """An accepted HOME or MOVE_TO: logged and started as of its acceptance (t_mech, t_wall)."""
        self._record("exec", msg.name, msg.seq, dict(msg.values), t_wall=t_wall)
        if msg.name == "HOME":
            self._start_homing(msg.seq, t_mech)
        else:
            target = (msg.x_um, msg.y_um, msg.z_um)
            start = self._reported_um()
            self._start_motion("move", msg.seq, line_move(t_mech, self.plant_um(start), self.plant_um(target),
                                                         msg.speed_um_s, self.config.axes))
            self.state = STATE["MOVING"]

    def _motion_refusal(self, msg: codec.Message) -> tuple[str, int] | None:
        if self.state == STATE["ESTOP"]:
            return "ESTOP_LATCHED", 0
        if self.state == STATE["FAULT"] or self.faults:
            return "FAULT_ACTIVE", self.faults
        if self.motion is not None:
            return "BUSY", self.motion_seq
        if msg.name == "HOME":
            return None
        if not self.homed:
            return "NOT_HOMED", 0
        if not 1 <= msg.speed_um_s <= self.config.speed_max_um_s:
            return "BAD_ARGUMENT", 3
        for i, (value, axis) in enumerate(zip((msg.x_um, msg.y_um, msg.z_um), self.config.axes)):
            if not axis.min_um <= value <= axis.max_um:
                return "ENVELOPE", i
        return None

    def _hello(self, msg: codec.Message) -> codec.Message:
        major, minor = self.config.proto_version
        if msg.proto_major != major:
            self._record("nack", "HELLO", msg.seq, dict(msg.values), f"VERSION host {msg.proto_major} mcu {major}")
            return self._nack_msg(msg.seq, codec.BY_NAME["HELLO"].msg_id, "VERSION", major)
        self.session = msg.host_nonce
        self._dedupe_key = None
        self._record("exec", "HELLO", msg.seq, dict(msg.values))
        x, y, z = self.config.axes
        return codec.build(
            "HELLO_REPLY", msg.seq, proto_major=major, proto_minor=minor, fw_major=self.config.fw_version[0],
            fw_minor=self.config.fw_version[1], reset_cause=self.reset_cause, session=self.session,
            uptime_ms=self._uptime_ms(), x_min_um=x.min_um, x_max_um=x.max_um, y_min_um=y.min_um,
            y_max_um=y.max_um, z_min_um=z.min_um, z_max_um=z.max_um, speed_max_um_s=self.config.speed_max_um_s)

    def _reset(self, msg: codec.Message) -> codec.Message:
        if msg.mode == 1:
            self._reboot_at = self.clock.wall() + self.config.reboot_delay_s
            return self._ack(msg)
        persisting = self._persisting_faults() & self.faults
        if persisting:
            return self._nack(msg, "CANNOT_CLEAR", persisting)
        self.faults = 0
        if self.state in (STATE["FAULT"], STATE["ESTOP"]):
            self.state = STATE["STOPPING"] if self.motion is not None else STATE["IDLE"]
        return self._ack(msg)

    def _persisting_faults(self) -> int:
        bits = 0
        for axis in self.plant.stalled:
            bits |= FAULT[f"STALL_{AXES[axis].upper()}"]
        for axis in self.plant.limit_pressed:
            bits |= FAULT[f"LIMIT_{AXES[axis].upper()}"]
        if self.host_lost:
            bits |= FAULT["WATCHDOG"]
        if self.plant.estop_pressed:
            bits |= FAULT["ESTOP"]
        return bits

    def _estop(self) -> None:
        if self.motion is not None:
            self._finish_motion(RESULT["ESTOP"])
        self._homing_axes.clear()
        self.homed = False
        self.state = STATE["ESTOP"]
        if not self.faults & FAULT["ESTOP"]:
            self._raise_fault(FAULT["ESTOP"], hard=False)
        self.state = STATE["ESTOP"]

    # ---- motion ---------------------------------------------------------------------------------
    def plant_um(self, reported_um) -> tuple[float, float, float]:
        """Firmware coordinates (what the MCU believes) -> true plant coordinates."""
        return tuple(r + o for r, o in zip(reported_um, self.offset_um))

    def _reported_um(self) -> tuple[float, float, float]:
        return tuple(m - o for m, o in zip(self.plant.mech_um, self.offset_um))

    def _start_motion(self, kind: str, seq: int, motion: PathMotion) -> None:
        self.motion, self.motion_kind = motion, kind
        if kind != "brake":
            self.motion_seq = seq
            self.motion_result = RESULT["RUNNING"]

    def _start_homing(self, seq: int, t_mech: float | None = None) -> None:
        self.homed = False
        self.state = STATE["HOMING"]
        self._homing_axes = [2, 1, 0]  # Z up first, so the tool clears the stack, then Y back, then X
        self.motion_seq = seq
        self.motion_result = RESULT["RUNNING"]
        self._next_homing_leg(t_mech)

    def _next_homing_leg(self, t_mech: float | None = None) -> None:
        """Drive the next axis to its home switch (from t_mech, default now), or finish homing."""
        home = self.config.home_um
        while self._homing_axes:
            axis = self._homing_axes.pop(0)
            target = list(self.plant.mech_um)
            target[axis] = home[axis]
            if abs(target[axis] - self.plant.mech_um[axis]) > 0.5:
                leg = line_move(self.clock.mech() if t_mech is None else t_mech, tuple(self.plant.mech_um), tuple(target),
                                self.config.homing_speed_um_s, self.config.axes)
                self.motion, self.motion_kind = leg, "home"
                return
        self.motion = None
        self.offset_um = [m - h for m, h in zip(self.plant.mech_um, home)]  # the switches define zero
        self.homed = True
        self._finish_motion(RESULT["REACHED"])

    def _brake(self, result: int) -> None:
        accel = min(a.amax_um_s2 for a in self.config.axes)
        self._homing_axes.clear()
        self._brake_result = result
        self._start_motion("brake", self.motion_seq, self.motion.decelerate_from(self.clock.mech(), accel))
        if self.state != STATE["FAULT"]:
            self.state = STATE["STOPPING"]

    def _finish_motion(self, result: int) -> None:
        self.motion = None
        self.motion_kind = ""
        self.motion_result = result
        if self.state in (STATE["MOVING"], STATE["HOMING"], STATE["STOPPING"]):
            self.state = STATE["IDLE"]
        x, y, z = (round(v) for v in self._reported_um())
        self._event("MOTION_DONE", motion_seq=self.motion_seq, result=result, x_um=x, y_um=y, z_um=z)

    def _advance_motion(self, t_mech: float) -> None:
        motion = self.motion
        commanded = motion.position_um(min(t_mech, motion.t_end_s))
        for i, c in enumerate(commanded):
            if i not in self.plant.stalled:
                self.plant.mech_um[i] = c
        for i, c in enumerate(commanded):
            if abs(c - self.plant.mech_um[i]) > self.config.stall_threshold_um:
                self._raise_fault(FAULT[f"STALL_{AXES[i].upper()}"], hard=True)
                return
        for i, axis in enumerate(self.config.axes):
            m = self.plant.mech_um[i]
            if not axis.min_um - self.config.limit_margin_um <= m <= axis.max_um + self.config.limit_margin_um:
                self._raise_fault(FAULT[f"LIMIT_{AXES[i].upper()}"], hard=True)
                return
        if (self.reset_at_fraction is not None and self.motion_kind == "move"
                and t_mech - motion.t0_s >= self.reset_at_fraction * motion.duration_s):
            self.reset_at_fraction = None
            log.warning("fault injection: reset in the middle of move seq %d", self.motion_seq)
            self._boot(codec.RESET_CAUSE["EXTERNAL"])
            return
        if t_mech >= motion.t_end_s:
            if self.motion_kind == "home":
                self._next_homing_leg()
            elif self.motion_kind == "brake":
                self._finish_motion(self._brake_result)
            else:
                self._finish_motion(RESULT["REACHED"])

    def _raise_fault(self, bits: int, hard: bool) -> None:
        """Latch fault bits, tell the host; `hard` stops every axis at once (stall, limit, lost carton)."""
        raised = bits & ~self.faults
        self.faults |= bits
        if hard and self.motion is not None:
            self._homing_axes.clear()
            self.state = STATE["FAULT"]
            self._finish_motion(RESULT["FAULT"])
        if self.state != STATE["ESTOP"]:
            self.state = STATE["FAULT"]
        if not raised:
            return  # already latched and already reported
        names = "|".join(codec.bit_names(raised, codec.FAULTS))
        self._record("fault", "FAULT", note=names)
        log.warning("fault raised: %s", names)
        self._event("FAULT", faults=self.faults, raised=raised, state=self.state)

    # ---- suction --------------------------------------------------------------------------------
    def _cup_world_m(self) -> tuple[float, float, float]:
        return tuple(m / 1e6 for m in self.plant.mech_um)

    def _advance_vacuum(self, dt_s: float) -> None:
        plant, cfg = self.plant, self.config
        sealed_on = plant.gripped
        if sealed_on is None and self.valve_on:
            key = tuple(round(m) for m in plant.mech_um)
            if self._probe_cache is None or self._probe_cache[0] != key:
                if self.surface_probe is no_surface and self._probe_cache is None:  # once: why vacuum stays low
                    log.info("emulator: suction on with no surface probe: the cup seals on nothing and vacuum "
                             "never builds (give the emulator a surface_probe, as `coldpick run` does on sim)")
                self._probe_cache = (key, self.surface_probe(self._cup_world_m()))
            sealed_on = self._probe_cache[1]
        if not self.valve_on:
            target = 0.0
        elif plant.vacuum_leak or sealed_on is None:
            target = cfg.vacuum_leak_pa
        else:
            target = cfg.vacuum_target_pa
        tau = cfg.vacuum_build_tau_s if target > plant.vacuum_pa else cfg.vacuum_vent_tau_s
        plant.vacuum_pa = target + (plant.vacuum_pa - target) * math.exp(-dt_s / tau)
        if plant.gripped is None and self.valve_on and sealed_on is not None and plant.vacuum_pa >= cfg.vacuum_ok_pa:
            plant.gripped = sealed_on
            self._record("grip", "GRIP", note=repr(sealed_on))
            if self.on_grip is not None:
                self.on_grip(sealed_on, self._cup_world_m())
        elif plant.gripped is not None and plant.vacuum_pa < cfg.vacuum_lost_pa:
            carton, plant.gripped = plant.gripped, None
            self._record("release", "RELEASE", note=repr(carton) + ("" if not self.valve_on else " (slipped)"))
            if self.on_release is not None:
                self.on_release(carton, self._cup_world_m())
            if self.valve_on:
                self._raise_fault(FAULT["VACUUM_LOST"], hard=True)

    # ---- time -----------------------------------------------------------------------------------
    def _advance(self) -> None:
        wall, t_mech = self.clock.wall(), self.clock.mech()
        if self._reboot_at is not None and wall >= self._reboot_at:
            self._boot(codec.RESET_CAUSE["COMMAND"])
        if self.plant.estop_pressed and self.state != STATE["ESTOP"]:
            self._record("input", "ESTOP_BUTTON", note="e-stop button pressed")
            log.warning("e-stop button pressed")
            self._estop()
        if self.motion is not None:
            self._advance_motion(t_mech)
        for axis in self.plant.limit_pressed:
            bit = FAULT[f"LIMIT_{AXES[axis].upper()}"]
            if not self.faults & bit:
                self._raise_fault(bit, hard=True)
        self._advance_vacuum(max(t_mech - self._last_mech_s, 0.0))
        self._last_mech_s = t_mech
        if self.session and not self.host_lost and wall - self.last_host_rx > self.config.watchdog_s:
            self._watchdog_trip()
        if wall >= self._next_heartbeat:
            self._next_heartbeat = max(self._next_heartbeat + self.config.heartbeat_period_s, wall)
            self._out.append(("heartbeat", codec.pack(
                "MCU_HEARTBEAT", 0, uptime_ms=self._uptime_ms(), session=self.session, state=self.state,
                flags=self._flags(), faults=self.faults, motion_seq=self.motion_seq,
                motion_result=self.motion_result)))

    def _watchdog_trip(self) -> None:
        self.host_lost = True
        log.warning("watchdog: no host frame for %.0f ms; stopping motors, suction kept %s",
                    self.config.watchdog_s * 1000, "ON" if self.valve_on else "off")
        if self.motion is not None and self.motion_kind != "brake":
            self._brake(RESULT["WATCHDOG"])
        elif self.motion is not None:
            self._brake_result = RESULT["WATCHDOG"]
        self._raise_fault(FAULT["WATCHDOG"], hard=False)

    # ---- replies and events ---------------------------------------------------------------------
    def _uptime_ms(self) -> int:
        return int((self.clock.wall() - self.t_boot_wall) * 1000) & 0xFFFFFFFF

    def _flags(self) -> int:
        bits = 0
        for on, name in ((self.homed, "HOMED"), (self.motion is not None, "MOVING"), (self.valve_on, "SUCTION_ON"),
                         (self.plant.vacuum_pa >= self.config.vacuum_ok_pa, "VACUUM_OK"),
                         (self.session != 0, "SESSION"), (self.host_lost, "HOST_LOST")):
            bits |= FLAG[name] if on else 0
        return bits

    def temperature_cdeg(self) -> int:
        """Board temperature: the cold-store ambient plus a slow warm-up of 3 degC after boot."""
        uptime_s = self.clock.wall() - self.t_boot_wall
        return int(self.config.ambient_cdeg + 300 * (1.0 - math.exp(-uptime_s / 300.0)))

    def _status(self, seq: int) -> codec.Message:
        x, y, z = (round(v) for v in self._reported_um())
        return codec.build("STATUS", seq, x_um=x, y_um=y, z_um=z, state=self.state, flags=self._flags(),
                           faults=self.faults, vacuum_pa=round(self.plant.vacuum_pa),
                           temp_cdeg=self.temperature_cdeg(), motion_seq=self.motion_seq,
                           motion_result=self.motion_result, uptime_ms=self._uptime_ms())

    def _ack(self, msg: codec.Message) -> codec.Message:
        self._record("exec", msg.name, msg.seq, dict(msg.values))
        return self._ack_msg(msg)

    def _ack_msg(self, msg: codec.Message) -> codec.Message:
        return codec.build("ACK", msg.seq, cmd_id=msg.spec.msg_id)

    def _nack(self, msg: codec.Message, code: str, detail: int = 0) -> codec.Message:
        self._record("nack", msg.name, msg.seq, dict(msg.values), f"{code} detail={detail}")
        return self._nack_msg(msg.seq, msg.spec.msg_id, code, detail)

    def _nack_msg(self, seq: int, cmd_id: int, code: str, detail: int) -> codec.Message:
        return codec.build("NACK", seq, cmd_id=cmd_id, code=NACK[code], detail=detail & 0xFFFF)

    def _reply_raw(self, frame: codec.Frame, reply: codec.Message) -> None:
        self._record("nack", f"0x{frame.msg_id:02X}", frame.seq, note=codec.describe(reply))
        self._out.append(("reply", codec.encode(reply)))

    def _event(self, name: str, **values: int) -> None:
        self._event_seq = self._event_seq % 255 + 1
        msg = codec.build(name, self._event_seq, **values)
        self._record("event", name, self._event_seq, dict(values))
        self._out.append(("event", codec.encode(msg)))

    def _record(self, kind: str, name: str, seq: int = 0, values: dict | None = None, note: str = "",
                t_wall: float | None = None) -> None:
        self.log.append(LogEntry(self.clock.wall() if t_wall is None else t_wall, kind, name, seq, values or {}, note))

    def _take_output(self) -> list[tuple[str, bytes]]:
        out, self._out = self._out, []
        return out

    def set_surface_probe(self, probe: SurfaceProbe) -> None:
        """Replace the surface probe and forget what the old one said."""
        self.surface_probe = probe
        self._probe_cache = None

    # ---- introspection for tests and the sim ----------------------------------------------------
    def executed(self, name: str | None = None) -> list[LogEntry]:
        """Log entries of commands that ran (not duplicates, not NACKs), optionally of one name."""
        return [e for e in self.log if e.kind == "exec" and (name is None or e.name == name)]

    def position_world_m(self) -> tuple[float, float, float]:
        """Where the cup truly is, metres."""
        return self._cup_world_m()
