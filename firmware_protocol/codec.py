"""The coldpick host<->MCU wire format: frame layout and message table as data, pure and stdlib-only.

Everything that speaks the protocol (the host link, the emulator, the dump decoder, the benchmark)
imports this module; nothing re-implements it. PROTOCOL.md is the same layout in prose, and
golden_vectors.json pins the bytes.

Wire:   COBS(body) 0x00
Body:   LEN u8 | SEQ u8 | ID u8 | PAYLOAD[LEN] | CRC u32 LE
CRC:    CRC-32/ISO-HDLC (zlib.crc32) over LEN..PAYLOAD; check value 0xCBF43926 for b"123456789".
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import Mapping

from firmware_protocol.errors import DecodeError, EncodeError

# ---- framing constants (PROTOCOL.md section 2) -----------------------------------------------
PROTO_MAJOR = 1
PROTO_MINOR = 0
DELIMITER = 0x00
HEADER_SIZE = 3  # LEN, SEQ, ID
CRC_SIZE = 4
MAX_PAYLOAD = 64
MAX_BODY = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE
# COBS adds one code byte per 254 data bytes, plus one; the delimiter is not counted.
MAX_ENCODED = MAX_BODY + MAX_BODY // 254 + 1
CRC_CHECK_VALUE = 0xCBF43926
SEQ_UNSEQUENCED = 0  # heartbeats; commands use 1..255

# ---- timing (PROTOCOL.md section 6), seconds on the monotonic clock ---------------------------
BAUD = 921600
ACK_TIMEOUT_S = 0.100  # host waits this long for a reply before retransmitting
MAX_TRIES = 5  # first send plus retransmits
HOST_HEARTBEAT_PERIOD_S = 0.100
MCU_HEARTBEAT_PERIOD_S = 0.100
MCU_WATCHDOG_S = 0.500  # no valid host frame for this long: stop motors, keep suction
HOST_LINK_LOST_S = 1.000  # no valid MCU frame for this long: the host reports the link lost
MCU_REPLY_DEADLINE_S = 0.010  # the MCU answers a command within this time

# ---- field formats: name -> (struct code, min, max) -------------------------------------------
FORMATS: dict[str, tuple[str, int, int]] = {
    "u8": ("B", 0, 0xFF),
    "u16": ("H", 0, 0xFFFF),
    "i16": ("h", -0x8000, 0x7FFF),
    "u32": ("I", 0, 0xFFFFFFFF),
    "i32": ("i", -0x80000000, 0x7FFFFFFF),
}


@dataclass(frozen=True)
class Field:
    """One fixed-width little-endian payload field; `unit` and `doc` feed PROTOCOL.md."""

    name: str
    fmt: str
    unit: str = ""
    doc: str = ""
    lo: int | None = None  # tighter range than the format allows, checked at encode time
    hi: int | None = None

    @property
    def bounds(self) -> tuple[int, int]:
        """The (min, max) a value of this field may take."""
        _, fmt_lo, fmt_hi = FORMATS[self.fmt]
        return (fmt_lo if self.lo is None else self.lo, fmt_hi if self.hi is None else self.hi)


@dataclass(frozen=True)
class MessageSpec:
    """One row of the message table."""

    msg_id: int
    name: str
    direction: str  # "host>mcu" or "mcu>host"
    kind: str  # "command", "reply", "event" or "heartbeat"
    fields: tuple[Field, ...]
    doc: str
    struct: struct.Struct = field(init=False, repr=False, compare=False)
    # The field names in payload order and each one's (min, max): what build() checks a message against.
    names: tuple[str, ...] = field(init=False, repr=False, compare=False)
    bounds: tuple[tuple[int, int], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        layout = "<" + "".join(FORMATS[f.fmt][0] for f in self.fields)
        object.__setattr__(self, "struct", struct.Struct(layout))
        object.__setattr__(self, "names", tuple(f.name for f in self.fields))
        object.__setattr__(self, "bounds", tuple(f.bounds for f in self.fields))

    @property
    def payload_size(self) -> int:
        """Payload length in bytes (every message has a fixed size)."""
        return self.struct.size


def _f(name: str, fmt: str, unit: str = "", doc: str = "", lo: int | None = None, hi: int | None = None) -> Field:
    return Field(name, fmt, unit, doc, lo, hi)


_POS = dict(unit="um")
MESSAGES: tuple[MessageSpec, ...] = (
    # -- host -> MCU ------------------------------------------------------------------------------
    MessageSpec(0x01, "HELLO", "host>mcu", "command", (
        _f("proto_major", "u8", doc="host's protocol major version"),
        _f("proto_minor", "u8", doc="host's protocol minor version"),
        _f("host_nonce", "u32", doc="random, nonzero; the MCU echoes it as its session id", lo=1),
    ), "Version handshake; opens a session and clears the dedupe memory. Reply: HELLO_REPLY or NACK VERSION."),
    MessageSpec(0x02, "HEARTBEAT", "host>mcu", "heartbeat", (
        _f("host_uptime_ms", "u32", "ms", "host monotonic clock, wraps"),
    ), "Host is alive; sent every HOST_HEARTBEAT_PERIOD_S with SEQ 0. No reply."),
    MessageSpec(0x03, "HOME", "host>mcu", "command", (),
                "Home Z (to its top switch), then Y, then X. Reply: ACK; MOTION_DONE when finished."),
    MessageSpec(0x04, "MOVE_TO", "host>mcu", "command", (
        _f("x_um", "i32", **_POS), _f("y_um", "i32", **_POS), _f("z_um", "i32", **_POS),
        _f("speed_um_s", "i32", "um/s", "path speed limit", lo=1),
    ), "Coordinated straight-line move, trapezoidal profile. Reply: ACK or NACK; MOTION_DONE when finished."),
    MessageSpec(0x05, "STOP", "host>mcu", "command", (),
                "Decelerate to rest at the configured acceleration. Reply: ACK (also when idle)."),
    MessageSpec(0x06, "ESTOP", "host>mcu", "command", (),
                "Stop at once and latch ESTOP; suction is kept. Reply: ACK. Only RESET clears it."),
    MessageSpec(0x07, "RESET", "host>mcu", "command", (
        _f("mode", "u8", doc="0 = clear faults and e-stop latch, 1 = reboot the MCU", hi=1),
    ), "Mode 0: clear latched faults (NACK CANNOT_CLEAR if a cause persists). Mode 1: ACK, then reboot."),
    MessageSpec(0x08, "SUCTION", "host>mcu", "command", (
        _f("on", "u8", doc="1 = open the vacuum valve, 0 = vent", hi=1),
    ), "Switch the suction valve. Reply: ACK. Allowed in every state (a held carton stays held)."),
    MessageSpec(0x09, "GET_STATUS", "host>mcu", "command", (), "Reply: STATUS with the same SEQ."),
    # -- MCU -> host ------------------------------------------------------------------------------
    MessageSpec(0x81, "ACK", "mcu>host", "reply", (
        _f("cmd_id", "u8", doc="ID of the command acknowledged"),
    ), "Command accepted (SEQ = the command's SEQ)."),
    MessageSpec(0x82, "NACK", "mcu>host", "reply", (
        _f("cmd_id", "u8", doc="ID of the command refused"),
        _f("code", "u8", doc="NACK code, section 7"),
        _f("detail", "u16", doc="code-specific: axis 0..2, fault bits, MCU proto major"),
    ), "Command refused and not executed (SEQ = the command's SEQ)."),
    MessageSpec(0x83, "HELLO_REPLY", "mcu>host", "reply", (
        _f("proto_major", "u8"), _f("proto_minor", "u8"),
        _f("fw_major", "u8"), _f("fw_minor", "u8"),
        _f("reset_cause", "u8", doc="why the MCU last booted, section 8"),
        _f("session", "u32", doc="the host_nonce now in force"),
        _f("uptime_ms", "u32", "ms", "MCU clock since boot"),
        _f("x_min_um", "i32", **_POS), _f("x_max_um", "i32", **_POS),
        _f("y_min_um", "i32", **_POS), _f("y_max_um", "i32", **_POS),
        _f("z_min_um", "i32", **_POS), _f("z_max_um", "i32", **_POS),
        _f("speed_max_um_s", "i32", "um/s", "fastest path speed MOVE_TO accepts"),
    ), "Answer to HELLO: versions, session and the envelope the MCU enforces."),
    MessageSpec(0x84, "STATUS", "mcu>host", "reply", (
        _f("x_um", "i32", **_POS), _f("y_um", "i32", **_POS), _f("z_um", "i32", **_POS),
        _f("state", "u8", doc="section 5"),
        _f("flags", "u8", doc="FLAG_* bits, section 5"),
        _f("faults", "u16", doc="FAULT_* bits, section 5"),
        _f("vacuum_pa", "i32", "Pa", "gauge vacuum below ambient (60 kPa = 60000)"),
        _f("temp_cdeg", "i16", "0.01 degC", "controller board temperature"),
        _f("motion_seq", "u8", doc="SEQ of the last accepted HOME/MOVE_TO (0: none)"),
        _f("motion_result", "u8", doc="result of that motion, section 5 (RUNNING while moving)"),
        _f("uptime_ms", "u32", "ms"),
    ), "Answer to GET_STATUS (SEQ = the request's SEQ)."),
    MessageSpec(0x85, "MCU_HEARTBEAT", "mcu>host", "heartbeat", (
        _f("uptime_ms", "u32", "ms"),
        _f("session", "u32", doc="0 until HELLO; a change means the MCU rebooted"),
        _f("state", "u8"), _f("flags", "u8"), _f("faults", "u16"),
        _f("motion_seq", "u8"), _f("motion_result", "u8"),
    ), "MCU is alive; every MCU_HEARTBEAT_PERIOD_S with SEQ 0. Repeats what events said, so a lost event is recovered."),
    MessageSpec(0x86, "MOTION_DONE", "mcu>host", "event", (
        _f("motion_seq", "u8", doc="SEQ of the HOME/MOVE_TO that finished"),
        _f("result", "u8", doc="section 5"),
        _f("x_um", "i32", **_POS), _f("y_um", "i32", **_POS), _f("z_um", "i32", **_POS),
    ), "A motion ended (reached, stopped, e-stopped, faulted). SEQ = MCU event counter."),
    MessageSpec(0x87, "FAULT", "mcu>host", "event", (
        _f("faults", "u16", doc="all fault bits now set"),
        _f("raised", "u16", doc="the bits that just became set"),
        _f("state", "u8"),
    ), "A fault was raised. SEQ = MCU event counter."),
    MessageSpec(0x88, "BOOT", "mcu>host", "event", (
        _f("reset_cause", "u8"), _f("fw_major", "u8"), _f("fw_minor", "u8"),
        _f("proto_major", "u8"), _f("proto_minor", "u8"),
    ), "Sent once after every boot; the host must HELLO again and re-home. SEQ = MCU event counter."),
)

BY_ID: dict[int, MessageSpec] = {m.msg_id: m for m in MESSAGES}
BY_NAME: dict[str, MessageSpec] = {m.name: m for m in MESSAGES}
assert len(BY_ID) == len(MESSAGES) == len(BY_NAME), "duplicate id or name in the message table"
assert all(m.payload_size <= MAX_PAYLOAD for m in MESSAGES)

# ---- enumerations (PROTOCOL.md sections 5, 7, 8) ------------------------------------------------
STATES = {0: "IDLE", 1: "HOMING", 2: "MOVING", 3: "STOPPING", 4: "FAULT", 5: "ESTOP"}
FLAGS = {0: "HOMED", 1: "MOVING", 2: "SUCTION_ON", 3: "VACUUM_OK", 4: "SESSION", 5: "HOST_LOST"}
FAULTS = {
    0: "ESTOP", 1: "WATCHDOG", 2: "STALL_X", 3: "STALL_Y", 4: "STALL_Z",
    5: "LIMIT_X", 6: "LIMIT_Y", 7: "LIMIT_Z", 8: "VACUUM_LOST", 9: "OVERTEMP",
}
MOTION_RESULTS = {0: "NONE", 1: "RUNNING", 2: "REACHED", 3: "STOPPED", 4: "ESTOP", 5: "FAULT", 6: "WATCHDOG"}
NACK_CODES = {
    1: "UNKNOWN_COMMAND", 2: "BAD_LENGTH", 3: "BAD_ARGUMENT", 4: "NO_SESSION", 5: "VERSION",
    6: "NOT_HOMED", 7: "ENVELOPE", 8: "BUSY", 9: "ESTOP_LATCHED", 10: "FAULT_ACTIVE", 11: "CANNOT_CLEAR",
}
RESET_CAUSES = {0: "POWER_ON", 1: "COMMAND", 2: "HW_WATCHDOG", 3: "EXTERNAL"}


def _inverse(table: Mapping[int, str]) -> dict[str, int]:
    return {v: k for k, v in table.items()}


STATE = _inverse(STATES)
FLAG = {name: 1 << bit for bit, name in FLAGS.items()}
FAULT = {name: 1 << bit for bit, name in FAULTS.items()}
RESULT = _inverse(MOTION_RESULTS)
NACK = _inverse(NACK_CODES)
RESET_CAUSE = _inverse(RESET_CAUSES)


def bit_names(value: int, table: Mapping[int, str]) -> list[str]:
    """Names of the set bits of `value` (unknown bits as `bitN`)."""
    return [table.get(b, f"bit{b}") for b in range(16) if value >> b & 1]


# ---- CRC and COBS -------------------------------------------------------------------------------
def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC: poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF."""
    return zlib.crc32(data) & 0xFFFFFFFF


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result holds no 0x00.

    Each run of non-zero bytes becomes (its length + 1, the run); a run of 254 is sent whole as (0xFF, run)
    with no zero after it, so a longer run is cut into 254-byte blocks and what is left. (By runs, not
    byte by byte: the host encodes every command right after inference, where a per-byte loop is slow.)
    """
    out = bytearray()
    for run in bytes(data).split(b"\x00"):
        while len(run) >= 254:
            out.append(255)
            out += run[:254]
            run = run[254:]
        out.append(len(run) + 1)
        out += run
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Invert cobs_encode; None if `data` is not a valid COBS block (never raises)."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            return None
        block = data[i + 1:end]
        if 0 in block:
            return None
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ---- messages -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Message:
    """A decoded message: its name, the frame SEQ and the field values (ints)."""

    name: str
    seq: int
    values: Mapping[str, int]

    def __getattr__(self, key: str) -> int:
        values = object.__getattribute__(self, "values")
        if key in values:
            return values[key]
        raise AttributeError(f"{object.__getattribute__(self, 'name')} has no field {key!r}")

    @property
    def spec(self) -> MessageSpec:
        """The table row for this message."""
        return BY_NAME[self.name]

    def __str__(self) -> str:
        return describe(self)


@dataclass(frozen=True)
class Frame:
    """A CRC-valid frame before it is checked against the table (the MCU NACKs unknown ids)."""

    seq: int
    msg_id: int
    payload: bytes


def build(name: str, seq: int = 0, **values: int) -> Message:
    """Make a Message, checking the name, the field set and every range (EncodeError if wrong)."""
    spec = BY_NAME.get(name)
    if spec is None:
        raise EncodeError(f"unknown message {name!r}; known: {', '.join(BY_NAME)}")
    if not 0 <= seq <= 0xFF:
        raise EncodeError(f"{name}: seq {seq} outside 0..255")
    expected = spec.names
    if len(values) != len(expected) or not all(k in values for k in expected):
        missing = [k for k in expected if k not in values]
        extra = [k for k in values if k not in expected]
        raise EncodeError(f"{name}: fields wrong (missing {missing}, unexpected {extra}); expected {list(expected)}")
    for key, (lo, hi) in zip(expected, spec.bounds):
        v = values[key]
        if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
            raise EncodeError(f"{name}.{key} = {v!r}: expected an int in {lo}..{hi}")
    return Message(name, seq, {k: values[k] for k in expected})


def encode_frame(seq: int, msg_id: int, payload: bytes) -> bytes:
    """Frame raw parts: COBS(LEN SEQ ID PAYLOAD CRC32) 0x00. Used by tests to forge frames."""
    if len(payload) > MAX_PAYLOAD:
        raise EncodeError(f"payload of {len(payload)} bytes exceeds MAX_PAYLOAD {MAX_PAYLOAD}")
    head = bytes((len(payload), seq & 0xFF, msg_id & 0xFF)) + payload
    return cobs_encode(head + crc32(head).to_bytes(4, "little")) + b"\x00"


def encode(msg: Message) -> bytes:
    """The wire bytes of a message, delimiter included."""
    spec = msg.spec
    values = msg.values
    payload = spec.struct.pack(*[values[k] for k in spec.names])
    return encode_frame(msg.seq, spec.msg_id, payload)


def pack(name: str, seq: int = 0, **values: int) -> bytes:
    """build() then encode(): the wire bytes for one message."""
    return encode(build(name, seq, **values))


def decode(frame: Frame) -> Message:
    """Check a CRC-valid frame against the table (DecodeError if the id or the length is wrong)."""
    spec = BY_ID.get(frame.msg_id)
    if spec is None:
        raise DecodeError(f"unknown message id 0x{frame.msg_id:02X} (seq {frame.seq})")
    if len(frame.payload) != spec.payload_size:
        raise DecodeError(f"{spec.name}: payload is {len(frame.payload)} bytes, expected {spec.payload_size}")
    return Message(spec.name, frame.seq, dict(zip(spec.names, spec.struct.unpack(frame.payload))))


def parse_body(body: bytes) -> Frame | None:
    """A COBS-decoded body -> Frame, or None if its length or CRC is wrong."""
    if len(body) < HEADER_SIZE + CRC_SIZE or body[0] > MAX_PAYLOAD:
        return None
    if len(body) != HEADER_SIZE + body[0] + CRC_SIZE:
        return None
    if crc32(body[:-CRC_SIZE]) != int.from_bytes(body[-CRC_SIZE:], "little"):
        return None
    return Frame(body[1], body[2], bytes(body[HEADER_SIZE:-CRC_SIZE]))


class FrameParser:
    """Streaming parser: feed any bytes, get CRC-valid frames back. It never raises on input.

    Counters: `frames` accepted, `crc_errors` (chunks that COBS-decoded to a frame-sized body whose
    CRC or LEN is wrong), `cobs_errors`, `oversize` (runs longer than MAX_ENCODED with no
    delimiter) and `dropped_bytes` (every byte of every rejected chunk, delimiter included).
    """

    def __init__(self):
        self._buf = bytearray()
        self._overflowing = False
        self.frames = 0
        self.crc_errors = 0
        self.cobs_errors = 0
        self.oversize = 0
        self.dropped_bytes = 0

    def feed(self, data: bytes) -> list[Frame]:
        """Consume bytes; return the frames they completed (possibly none)."""
        frames: list[Frame] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                if start < len(data):
                    self._append(data[start:])
                return frames
            frame = self._close_chunk(data[start:end])
            if frame is not None:
                frames.append(frame)
            start = end + 1

    def _append(self, piece: bytes) -> None:
        if self._overflowing:
            self.dropped_bytes += len(piece)
            return
        self._buf += piece
        if len(self._buf) > MAX_ENCODED:
            self.dropped_bytes += len(self._buf)
            self.oversize += 1
            self._buf.clear()
            self._overflowing = True

    def _close_chunk(self, piece: bytes) -> Frame | None:
        if self._overflowing:
            self.dropped_bytes += len(piece) + 1
            self._overflowing = False
            return None
        if not self._buf and not piece:
            return None  # idle delimiters between frames are legal filler
        chunk = bytes(self._buf) + piece
        self._buf.clear()
        if len(chunk) > MAX_ENCODED:
            self.oversize += 1
            self.dropped_bytes += len(chunk) + 1
            return None
        body = cobs_decode(chunk)
        frame = None if body is None else parse_body(body)
        if frame is None:
            if body is None:
                self.cobs_errors += 1
            else:
                self.crc_errors += 1
            self.dropped_bytes += len(chunk) + 1
            return None
        self.frames += 1
        return frame

    def counters(self) -> dict[str, int]:
        """All counters as a dict (for stats and logs)."""
        return dict(frames=self.frames, crc_errors=self.crc_errors, cobs_errors=self.cobs_errors,
                    oversize=self.oversize, dropped_bytes=self.dropped_bytes)


class MessageParser:
    """FrameParser plus table decoding; frames that fail decode() are counted in `malformed`."""

    def __init__(self):
        self.frames = FrameParser()
        self.malformed = 0

    def feed(self, data: bytes) -> list[Message]:
        """Consume bytes; return the messages they completed. Never raises on input."""
        out = []
        for frame in self.frames.feed(data):
            try:
                out.append(decode(frame))
            except DecodeError:
                self.malformed += 1
        return out

    def counters(self) -> dict[str, int]:
        """Frame counters plus `malformed`."""
        return {**self.frames.counters(), "malformed": self.malformed}


# ---- human-readable form (logs, dumps, the decoder) ----------------------------------------------
_ENUM_FIELDS = {"state": STATES, "code": NACK_CODES, "result": MOTION_RESULTS,
                "motion_result": MOTION_RESULTS, "reset_cause": RESET_CAUSES}
_BIT_FIELDS = {"flags": FLAGS, "faults": FAULTS, "raised": FAULTS}


def describe(msg: Message) -> str:
    """One line: `NAME seq=N field=value ...` with enums and bit sets spelled out."""
    parts = [f"{msg.name} seq={msg.seq}"]
    for key, value in msg.values.items():
        if key in _ENUM_FIELDS:
            parts.append(f"{key}={_ENUM_FIELDS[key].get(value, value)}")
        elif key in _BIT_FIELDS:
            parts.append(f"{key}={'|'.join(bit_names(value, _BIT_FIELDS[key])) or '0'}")
        elif key == "cmd_id":
            parts.append(f"{key}={BY_ID[value].name if value in BY_ID else hex(value)}")
        else:
            parts.append(f"{key}={value}")
    return " ".join(parts)


def markdown_table() -> str:
    """The message table as Markdown; PROTOCOL.md embeds exactly this text (a test checks it)."""
    lines = ["| ID | Name | Dir | Kind | LEN | Fields (offset: name type unit) |", "|---|---|---|---|---|---|"]
    for m in MESSAGES:
        offset, cells = 0, []
        for f in m.fields:
            unit = f" {f.unit}" if f.unit else ""
            limits = f" [{f.bounds[0]}..{f.bounds[1]}]" if (f.lo, f.hi) != (None, None) else ""
            cells.append(f"{offset}: `{f.name}` {f.fmt}{unit}{limits}")
            offset += struct.calcsize("<" + FORMATS[f.fmt][0])
        fields = "<br>".join(cells) or "(none)"
        lines.append(f"| 0x{m.msg_id:02X} | {m.name} | {m.direction} | {m.kind} | {m.payload_size} | {fields} |")
    return "\n".join(lines)
