"""Golden bytes pin the wire format: the JSON a C port tests against, and literals kept here too."""

import json

import pytest

from firmware_protocol import codec, golden

DOC = json.loads(golden.VECTORS_PATH.read_text())

# The same bytes as golden_vectors.json, written out so a change to the JSON alone cannot hide a change.
PINNED = {
    "ack_move": "0901038104336b4bbe00",
    "hello": "0506010101097856341265edbbba00",
    "home": "010702032aea7e5400",
    "move_to": "07100304804f1204b0db2304c027090490d003056fbd3ba500",
}


def crc32_bitwise(data: bytes) -> int:
    """CRC-32/ISO-HDLC exactly as PROTOCOL.md writes it in C, independent of zlib."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def test_crc_parameters_and_check_value():
    assert codec.crc32(b"123456789") == crc32_bitwise(b"123456789") == codec.CRC_CHECK_VALUE == 0xCBF43926
    assert DOC["crc"]["check"] == "0xCBF43926" and DOC["crc"]["name"] == "CRC-32/ISO-HDLC"


def test_every_message_has_a_vector():
    assert {v["name"] for v in DOC["vectors"]} == set(codec.BY_NAME)


@pytest.mark.parametrize("vector", DOC["vectors"], ids=lambda v: v["label"])
def test_vector_encodes_to_its_bytes(vector):
    wire = codec.pack(vector["name"], vector["seq"], **vector["fields"])
    assert wire.hex() == vector["wire_hex"]
    assert codec.cobs_decode(wire[:-1]).hex() == vector["body_hex"]


@pytest.mark.parametrize("vector", DOC["vectors"], ids=lambda v: v["label"])
def test_vector_decodes_to_its_fields(vector):
    body = bytes.fromhex(vector["body_hex"])
    assert body[0] == len(body) - 7 and body[1] == vector["seq"] and body[2] == vector["msg_id"]
    assert int.from_bytes(body[-4:], "little") == crc32_bitwise(body[:-4])
    messages = codec.MessageParser().feed(bytes.fromhex(vector["wire_hex"]))
    assert [(m.name, m.seq, dict(m.values)) for m in messages] == [(vector["name"], vector["seq"], vector["fields"])]


@pytest.mark.parametrize("label,wire_hex", sorted(PINNED.items()))
def test_literal_pins_match_the_json(label, wire_hex):
    assert {v["label"]: v["wire_hex"] for v in DOC["vectors"]}[label] == wire_hex


@pytest.mark.parametrize("stream", DOC["streams"], ids=lambda s: s["label"])
def test_stream_vectors(stream):
    parser = codec.FrameParser()
    wire = bytes.fromhex(stream["wire_hex"])
    frames = []
    for i in range(0, len(wire), 3):  # odd-sized reads: frames must survive being split anywhere
        frames += parser.feed(wire[i:i + 3])
    expected = [codec.parse_body(codec.cobs_decode(bytes.fromhex(h)[:-1])) for h in stream["frames_hex"]]
    assert frames == expected
    assert parser.crc_errors == stream["crc_errors"]
    assert parser.dropped_bytes == stream["dropped_bytes"]


def test_json_is_what_the_generator_writes():
    assert DOC == json.loads(json.dumps(golden.build_document()))
