"""The codec: table integrity, encode/decode round trips, API misuse errors, parser resync and counters."""

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_protocol import codec
from firmware_protocol.errors import DecodeError, EncodeError
from firmware_protocol.golden import VECTORS_PATH

PROTOCOL_MD = VECTORS_PATH.with_name("PROTOCOL.md").read_text()


def test_ids_split_by_direction():
    for spec in codec.MESSAGES:
        assert (spec.msg_id >= 0x80) == (spec.direction == "mcu>host"), spec.name


def test_protocol_md_embeds_the_message_table():
    assert codec.markdown_table() in PROTOCOL_MD


def test_protocol_md_states_the_constants():
    assert "0xCBF43926" in PROTOCOL_MD and "CRC-32/ISO-HDLC" in PROTOCOL_MD
    assert f"0..{codec.MAX_PAYLOAD} (`MAX_PAYLOAD`)" in PROTOCOL_MD
    for name, value in [("ACK_TIMEOUT", codec.ACK_TIMEOUT_S), ("MCU_WATCHDOG", codec.MCU_WATCHDOG_S),
                        ("HOST_HEARTBEAT_PERIOD", codec.HOST_HEARTBEAT_PERIOD_S),
                        ("MCU_HEARTBEAT_PERIOD", codec.MCU_HEARTBEAT_PERIOD_S),
                        ("HOST_LINK_LOST", codec.HOST_LINK_LOST_S),
                        ("MCU_REPLY_DEADLINE", codec.MCU_REPLY_DEADLINE_S)]:
        assert f"| `{name}` | {round(value * 1000)} ms |" in PROTOCOL_MD, name
    assert f"| `MAX_TRIES` | {codec.MAX_TRIES} |" in PROTOCOL_MD
    for table in (codec.NACK_CODES, codec.STATES):
        for value, name in table.items():
            assert f"| {value} | {name} |" in PROTOCOL_MD, name


@given(st.binary(max_size=600))
def test_cobs_round_trip(data):
    encoded = codec.cobs_encode(data)
    assert b"\x00" not in encoded and codec.cobs_decode(encoded) == data


def _cobs_bytewise(data: bytes) -> bytes:
    """The byte-at-a-time COBS the codec first had (and the golden vectors were made with)."""
    out, block = bytearray(), bytearray()
    for byte in data:
        if byte == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
    return bytes(out + bytes([len(block) + 1]) + block)


@given(st.lists(st.one_of(st.binary(max_size=8), st.integers(250, 520).map(lambda n: b"\x07" * n),
                          st.just(b"\x00")), max_size=6).map(b"".join))
def test_cobs_encode_by_runs_gives_the_bytewise_encoding(data):
    # runs of 253, 254, 255 and 508 non-zero bytes, at the end or before a zero, are where the two could part
    assert codec.cobs_encode(data) == _cobs_bytewise(data)


@pytest.mark.parametrize("n", [253, 254, 255, 508, 509])
def test_cobs_encode_cuts_long_runs_as_the_bytewise_encoding(n):
    for data in (b"\x05" * n, b"\x05" * n + b"\x00", b"\x00" + b"\x05" * n + b"\x00\x01"):
        assert codec.cobs_encode(data) == _cobs_bytewise(data) and codec.cobs_decode(codec.cobs_encode(data)) == data


def test_build_rejects_misuse_with_the_field_named():
    with pytest.raises(EncodeError, match="unknown message 'MOVE'"):
        codec.build("MOVE", 1)
    with pytest.raises(EncodeError, match=r"missing \['speed_um_s'\]"):
        codec.build("MOVE_TO", 1, x_um=0, y_um=0, z_um=0)
    with pytest.raises(EncodeError, match=r"MOVE_TO.speed_um_s = 0: expected an int in 1..2147483647"):
        codec.build("MOVE_TO", 1, x_um=0, y_um=0, z_um=0, speed_um_s=0)
    with pytest.raises(EncodeError, match=r"x_um = 2147483648"):
        codec.build("MOVE_TO", 1, x_um=2**31, y_um=0, z_um=0, speed_um_s=1)
    with pytest.raises(EncodeError, match="SUCTION.on = True"):
        codec.build("SUCTION", 1, on=True)
    with pytest.raises(EncodeError, match="seq 256"):
        codec.build("HOME", 256)


def test_decode_names_unknown_id_and_bad_length():
    with pytest.raises(DecodeError, match="unknown message id 0x7F"):
        codec.decode(codec.Frame(1, 0x7F, b""))
    with pytest.raises(DecodeError, match="MOVE_TO: payload is 2 bytes, expected 16"):
        codec.decode(codec.Frame(1, 0x04, b"\x01\x02"))


def test_crc_valid_frame_outside_the_table_is_counted_not_raised():
    parser = codec.MessageParser()
    forged = codec.encode_frame(5, 0x7F, b"\x01") + codec.encode_frame(6, 0x04, b"\x00")
    assert parser.feed(forged) == []
    assert parser.malformed == 2 and parser.frames.frames == 2


def test_len_disagreeing_with_frame_is_a_crc_error():
    head = bytes((2, 1, 0x81, 0x04))  # LEN says 2, one payload byte follows
    body = head + codec.crc32(head).to_bytes(4, "little")
    parser = codec.FrameParser()
    assert parser.feed(codec.cobs_encode(body) + b"\x00") == []
    assert parser.crc_errors == 1


def test_oversize_run_is_dropped_and_parser_resyncs():
    ack = codec.pack("ACK", 9, cmd_id=3)
    parser = codec.FrameParser()
    noise = bytes([0x55]) * 500
    assert parser.feed(noise) == []
    assert parser.feed(b"\x00" + ack) == [codec.Frame(9, 0x81, b"\x03")]
    assert parser.oversize == 1 and parser.dropped_bytes == 501


def test_byte_by_byte_equals_bulk():
    wire = b"".join(codec.pack("MOVE_TO", s, x_um=s, y_um=-s, z_um=0, speed_um_s=1000) for s in range(1, 20))
    bulk = codec.FrameParser().feed(wire)
    parser = codec.FrameParser()
    single = [f for i in range(len(wire)) for f in parser.feed(wire[i:i + 1])]
    assert bulk == single and len(bulk) == 19


def test_describe_spells_out_enums_and_bits():
    status = codec.build("STATUS", 4, x_um=1, y_um=2, z_um=3, state=codec.STATE["FAULT"],
                         flags=codec.FLAG["HOMED"] | codec.FLAG["SUCTION_ON"], faults=codec.FAULT["STALL_Y"],
                         vacuum_pa=0, temp_cdeg=-1800, motion_seq=3, motion_result=codec.RESULT["FAULT"],
                         uptime_ms=5)
    text = codec.describe(status)
    assert "state=FAULT" in text and "flags=HOMED|SUCTION_ON" in text and "faults=STALL_Y" in text
    assert "motion_result=FAULT" in text
    nack = codec.build("NACK", 2, cmd_id=0x04, code=codec.NACK["ENVELOPE"], detail=1)
    assert codec.describe(nack) == "NACK seq=2 cmd_id=MOVE_TO code=ENVELOPE detail=1"


def test_struct_sizes_are_the_documented_lengths():
    assert codec.BY_NAME["MOVE_TO"].payload_size == 16 == struct.calcsize("<iiii")
    assert codec.BY_NAME["STATUS"].payload_size == 28
