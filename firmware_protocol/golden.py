"""Golden-byte vectors: the cases pinned in golden_vectors.json, for this codec and any C port.

`python -m firmware_protocol.golden --write` regenerates the JSON; do that only for a deliberate
format change (and bump PROTO_MAJOR), since the tests compare the JSON against the codec.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from firmware_protocol import codec

VECTORS_PATH = Path(__file__).with_name("golden_vectors.json")

# (label, name, seq, fields): one per message, plus edge cases for COBS, signs and extremes.
CASES: list[tuple[str, str, int, dict[str, int]]] = [
    ("hello", "HELLO", 1, dict(proto_major=1, proto_minor=0, host_nonce=0x12345678)),
    ("heartbeat", "HEARTBEAT", 0, dict(host_uptime_ms=123456)),
    ("home", "HOME", 2, {}),
    ("move_to", "MOVE_TO", 3, dict(x_um=1200000, y_um=2350000, z_um=600000, speed_um_s=250000)),
    ("move_to_negative_and_zero", "MOVE_TO", 4, dict(x_um=-1, y_um=0, z_um=-2147483648, speed_um_s=1)),
    ("move_to_extremes", "MOVE_TO", 255, dict(x_um=2147483647, y_um=-2147483648, z_um=0, speed_um_s=2147483647)),
    ("stop", "STOP", 5, {}),
    ("estop", "ESTOP", 6, {}),
    ("reset_clear", "RESET", 7, dict(mode=0)),
    ("reset_reboot", "RESET", 8, dict(mode=1)),
    ("suction_on", "SUCTION", 9, dict(on=1)),
    ("suction_off", "SUCTION", 10, dict(on=0)),
    ("get_status", "GET_STATUS", 11, {}),
    ("ack_move", "ACK", 3, dict(cmd_id=0x04)),
    ("nack_envelope_y", "NACK", 12, dict(cmd_id=0x04, code=codec.NACK["ENVELOPE"], detail=1)),
    ("hello_reply", "HELLO_REPLY", 1, dict(
        proto_major=1, proto_minor=0, fw_major=1, fw_minor=2, reset_cause=0, session=0x12345678,
        uptime_ms=1500, x_min_um=0, x_max_um=2400000, y_min_um=0, y_max_um=3200000, z_min_um=0,
        z_max_um=2200000, speed_max_um_s=1000000)),
    ("status", "STATUS", 11, dict(
        x_um=200000, y_um=300000, z_um=600000, state=codec.STATE["IDLE"],
        flags=codec.FLAG["HOMED"] | codec.FLAG["SUCTION_ON"] | codec.FLAG["VACUUM_OK"] | codec.FLAG["SESSION"],
        faults=0, vacuum_pa=62500, temp_cdeg=-1850, motion_seq=3, motion_result=codec.RESULT["REACHED"],
        uptime_ms=987654)),
    ("mcu_heartbeat", "MCU_HEARTBEAT", 0, dict(
        uptime_ms=1000, session=0x12345678, state=codec.STATE["MOVING"],
        flags=codec.FLAG["HOMED"] | codec.FLAG["MOVING"] | codec.FLAG["SESSION"], faults=0,
        motion_seq=3, motion_result=codec.RESULT["RUNNING"])),
    ("motion_done", "MOTION_DONE", 17, dict(
        motion_seq=3, result=codec.RESULT["REACHED"], x_um=1200000, y_um=2350000, z_um=600000)),
    ("fault_stall_z", "FAULT", 18, dict(
        faults=codec.FAULT["STALL_Z"], raised=codec.FAULT["STALL_Z"], state=codec.STATE["FAULT"])),
    ("boot", "BOOT", 1, dict(reset_cause=codec.RESET_CAUSE["EXTERNAL"], fw_major=1, fw_minor=2,
                             proto_major=1, proto_minor=0)),
]

# Byte streams for the parser: what it must return and count (see PROTOCOL.md section 3).
def _streams() -> list[dict]:
    move = codec.pack("MOVE_TO", 3, **CASES[3][3])
    ack = codec.pack("ACK", 3, cmd_id=0x04)
    flipped = bytearray(move)
    flipped[5] ^= 0x01
    return [
        dict(label="idle_delimiters_then_frame", wire=b"\x00\x00\x00" + ack,
             frames=[ack], crc_errors=0, dropped_bytes=0),
        dict(label="garbage_before_frame", wire=b"\x13\x37\xff\x00" + ack,
             frames=[ack], crc_errors=0, dropped_bytes=4),
        dict(label="bit_flip_rejected_then_resync", wire=bytes(flipped) + ack,
             frames=[ack], crc_errors=1, dropped_bytes=len(move)),
        dict(label="frame_split_across_reads", wire=move + ack, frames=[move, ack], crc_errors=0, dropped_bytes=0),
    ]


def build_document() -> dict:
    """The JSON document: framing parameters, per-message vectors and parser streams."""
    vectors = []
    for label, name, seq, fields in CASES:
        msg = codec.build(name, seq, **fields)
        wire = codec.encode(msg)
        body = codec.cobs_decode(wire[:-1])
        vectors.append(dict(label=label, name=name, msg_id=codec.BY_NAME[name].msg_id, seq=seq, fields=fields,
                            body_hex=body.hex(), wire_hex=wire.hex()))
    streams = [dict(label=s["label"], wire_hex=s["wire"].hex(), frames_hex=[f.hex() for f in s["frames"]],
                    crc_errors=s["crc_errors"], dropped_bytes=s["dropped_bytes"]) for s in _streams()]
    return dict(
        protocol=f"coldpick-mcu {codec.PROTO_MAJOR}.{codec.PROTO_MINOR}",
        framing="wire = COBS(body) 00; body = LEN u8, SEQ u8, ID u8, PAYLOAD[LEN], CRC32 u32 LE over LEN..PAYLOAD",
        crc=dict(name="CRC-32/ISO-HDLC", width=32, poly="0x04C11DB7", init="0xFFFFFFFF", refin=True, refout=True,
                 xorout="0xFFFFFFFF", check_input="123456789", check=f"0x{codec.CRC_CHECK_VALUE:08X}"),
        vectors=vectors,
        streams=streams,
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--write", action="store_true", help=f"write {VECTORS_PATH.name}")
    args = parser.parse_args()
    text = json.dumps(build_document(), indent=1) + "\n"
    if args.write:
        VECTORS_PATH.write_text(text)
        print(f"wrote {VECTORS_PATH}")
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
