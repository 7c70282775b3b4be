"""The firmware_protocol exception tree (stdlib only; the CLI prints these as one line).

ProtocolError
 +-- EncodeError       a caller built a message the wire cannot carry (bad field, range)
 +-- DecodeError       a CRC-valid frame whose id or payload length is not in the table
 +-- LinkError         the serial link itself: cannot open, closed, handshake refused
 |    +-- LinkTimeout      no reply after the last try (the command may or may not have run)
 |    +-- HandshakeError   HELLO failed or the protocol major versions differ
 |    +-- McuResetDetected the MCU rebooted under us (it lost its session and its homing)
 +-- CommandFailed     the MCU answered NACK; `.code` is the NACK code name, `.detail` its detail
 +-- MotionFailed      a HOME/MOVE_TO ended other than REACHED (stopped, e-stop, stall, watchdog)
"""

from __future__ import annotations


class ProtocolError(Exception):
    """Base of every error this package raises."""

    exit_code = 2


class EncodeError(ProtocolError):
    """A message cannot be encoded: unknown name, missing or extra field, value out of range."""


class DecodeError(ProtocolError):
    """A frame passed its CRC but does not match the message table."""


class LinkError(ProtocolError):
    """The host link cannot do its job (open failed, closed, lost)."""


class LinkTimeout(LinkError):
    """A command got no ACK/NACK/reply within its last try."""


class HandshakeError(LinkError):
    """The HELLO handshake failed, or the MCU speaks another protocol major version."""


class McuResetDetected(LinkError):
    """The MCU rebooted (BOOT event, lost session or uptime went backwards); re-home before moving."""


class CommandFailed(ProtocolError):
    """The MCU refused a command with a NACK."""

    def __init__(self, command: str, code: str, detail: int, message: str = ""):
        self.command = command
        self.code = code
        self.detail = detail
        super().__init__(message or f"{command} refused by the MCU: NACK {code} (detail {detail})")


class MotionFailed(ProtocolError):
    """A motion the host waited for did not reach its target; `.result` names how it ended."""

    def __init__(self, seq: int, result: str, position_um: tuple[int, int, int] | None):
        self.seq = seq
        self.result = result
        self.position_um = position_um
        where = f" at {position_um} um" if position_um is not None else ""
        super().__init__(f"motion seq {seq} ended {result}{where}, not at its target")
