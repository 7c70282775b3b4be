"""The C framing layer (firmware_protocol/c) built with the system compiler: golden vectors, and the same
answers as the host's parser on noise (differential fuzzing). Skipped when there is no C compiler."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_protocol import codec, golden

HERE = Path(__file__).resolve().parent
C_DIR = HERE.parents[1] / "firmware_protocol" / "c"
CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler")
DOC = json.loads(golden.VECTORS_PATH.read_text())


class Driver:
    """cp_frame_driver.c as a long-lived process: one command line in, its answer lines out."""

    def __init__(self, exe: Path):
        self.proc = subprocess.Popen([str(exe)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def ask(self, line: str, until: str = "") -> list[str]:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        out = [self.proc.stdout.readline().strip()]
        while until and not out[-1].startswith(until):
            out.append(self.proc.stdout.readline().strip())
        return out

    def encode(self, seq: int, msg_id: int, payload: bytes) -> bytes:
        return bytes.fromhex(self.ask(f"E {seq} {msg_id} {payload.hex() or '-'}")[0])

    def receive(self, data: bytes) -> tuple[list[codec.Frame], dict[str, int]]:
        lines = self.ask(f"S {data.hex() or '-'}", until="C ")
        frames = []
        for line in lines[:-1]:
            _, seq, msg_id, payload = line.split()
            frames.append(codec.Frame(int(seq), int(msg_id), b"" if payload == "-" else bytes.fromhex(payload)))
        names = ("frames", "crc_errors", "cobs_errors", "oversize", "dropped_bytes")
        return frames, dict(zip(names, map(int, lines[-1].split()[1:])))

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(10)


@pytest.fixture(scope="module")
def c_frame(tmp_path_factory):
    exe = tmp_path_factory.mktemp("c") / "cp_frame_driver"
    subprocess.run([CC, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", f"-I{C_DIR}", str(C_DIR / "cp_frame.c"),
                    str(HERE / "cp_frame_driver.c"), "-o", str(exe)], check=True, capture_output=True)
    driver = Driver(exe)
    yield driver
    driver.close()


def test_crc_check_value(c_frame):
    assert c_frame.ask("K") == [f"{codec.CRC_CHECK_VALUE:08x}"]


@pytest.mark.parametrize("vector", DOC["vectors"], ids=lambda v: v["label"])
def test_golden_vectors_encode_and_decode(c_frame, vector):
    body = bytes.fromhex(vector["body_hex"])
    length, seq, msg_id, payload = body[0], body[1], body[2], body[3:-4]
    assert len(payload) == length
    assert c_frame.encode(seq, msg_id, payload).hex() == vector["wire_hex"]
    frames, counters = c_frame.receive(bytes.fromhex(vector["wire_hex"]))
    assert frames == [codec.Frame(seq, msg_id, payload)] and counters["dropped_bytes"] == 0


@pytest.mark.parametrize("stream", DOC["streams"], ids=lambda s: s["label"])
def test_golden_streams(c_frame, stream):
    frames, counters = c_frame.receive(bytes.fromhex(stream["wire_hex"]))
    want = [f for wire in stream["frames_hex"] for f in codec.FrameParser().feed(bytes.fromhex(wire))]
    assert frames == want
    assert (counters["crc_errors"], counters["dropped_bytes"]) == (stream["crc_errors"], stream["dropped_bytes"])


# A line: valid frames (some damaged), raw noise and runs too long to be frames, in any order.
FRAME = st.builds(lambda seq, msg_id, payload: codec.encode_frame(seq, msg_id, payload),
                  st.integers(0, 255), st.integers(0, 255), st.binary(max_size=codec.MAX_PAYLOAD))
DAMAGED = st.builds(lambda wire, i, bit: wire[: i % len(wire)] + bytes([wire[i % len(wire)] ^ 1 << bit])
                    + wire[i % len(wire) + 1:], FRAME, st.integers(0, 200), st.integers(0, 7))
PIECES = st.lists(st.one_of(FRAME, DAMAGED, st.binary(max_size=40), st.binary(min_size=70, max_size=200)
                            .map(lambda b: b.replace(b"\x00", b"\x01"))), max_size=12)


def check_same_as_host(c_frame, pieces) -> None:
    data = b"".join(pieces)
    host = codec.FrameParser()
    assert c_frame.receive(data) == (host.feed(data), host.counters())


@settings(max_examples=300, deadline=None)
@given(PIECES)
def test_same_frames_and_counts_as_the_host_parser(c_frame, pieces):
    check_same_as_host(c_frame, pieces)


@pytest.mark.slow
@settings(max_examples=100_000, deadline=None)
@given(PIECES)
def test_same_frames_and_counts_as_the_host_parser_long(c_frame, pieces):
    check_same_as_host(c_frame, pieces)


def test_c_encoder_round_trips_every_payload_size(c_frame):
    for size in range(codec.MAX_PAYLOAD + 1):
        payload = bytes((i * 37) % 256 for i in range(size))  # zeros included, so COBS has work to do
        assert c_frame.encode(size, 0x84, payload) == codec.encode_frame(size, 0x84, payload)
