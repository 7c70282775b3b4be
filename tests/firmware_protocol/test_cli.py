"""`coldpick emulator` and `coldpick protocol` end to end: a real process, a real pty, real files."""

import json
import logging
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from edge_runtime.cli import main as coldpick
from firmware_protocol import codec
from firmware_protocol.bench import codec_throughput, link_latency
from firmware_protocol.emulator import EmulatorOptions
from firmware_protocol.golden import VECTORS_PATH
from firmware_protocol.link import open_link
from firmware_protocol.protocol_cli import decode_dump, read_dump

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def restore_logging():
    """coldpick(...) installs a handler on the test's captured stderr; later threads must not log to it."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:], root.level = handlers, level


def test_emulator_command_serves_a_pty_until_interrupted(tmp_path):
    alias = tmp_path / "mcu"
    proc = subprocess.Popen([sys.executable, "-m", "edge_runtime.cli", "emulator", "--time-scale", "50",
                             "--link", str(alias)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        tty_path = proc.stdout.readline().strip()
        assert tty_path.startswith("/dev/pts/") and alias.resolve() == Path(tty_path)
        with open_link(f"serial://{alias}?baud=921600") as link:
            link.home()
            assert link.wait_motion_done(timeout_s=5).position_um == (0, 0, 2_200_000)
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "emulator counters" in err and not alias.exists()


def test_bad_envelope_is_one_line_error(capsys):
    assert coldpick(["emulator", "--envelope", "0:2.4,0:3.2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("coldpick emulator: error: --envelope '0:2.4,0:3.2': expected X0:X1,Y0:Y1,Z0:Z1 in metres, "
                   "e.g. 0:2.4,0:3.2,0:2.2")


def test_custom_envelope_is_enforced_and_reported():
    from argparse import Namespace

    from firmware_protocol.cli import build_options

    args = Namespace(time_scale=50.0, envelope="0:1,0:1,0:1", surface="none", noise=0.0, drop=0.0, flip=0.0,
                     dup=0.0, reply_delay_ms=0.0, seed=0)
    with open_link("emu", emulator_options=build_options(args)) as link:
        assert link.mcu_info.envelope_um == ((0, 1_000_000), (0, 1_000_000), (0, 1_000_000))


def test_decode_golden_stream_with_noise(tmp_path, capsys):
    doc = json.loads(VECTORS_PATH.read_text())
    stream = next(s for s in doc["streams"] if s["label"] == "bit_flip_rejected_then_resync")
    dump = tmp_path / "rx.hex"
    dump.write_text(" ".join(stream["wire_hex"][i:i + 2] for i in range(0, len(stream["wire_hex"]), 2)))
    assert coldpick(["protocol", "decode", str(dump)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "@00000000 <dropped 25 bytes: crc_errors>"
    assert out[1] == "@00000025 ACK seq=3 cmd_id=MOVE_TO"
    assert out[-1] == "# frames=1 crc_errors=1 cobs_errors=0 oversize=0 dropped_bytes=25"


def test_decode_raw_binary_and_malformed():
    data = codec.pack("HOME", 2) + codec.encode_frame(3, 0x7F, b"") + b"\x01\x02"
    lines, counters = decode_dump(data)
    assert lines[0].endswith("HOME seq=2")
    assert "malformed: unknown message id 0x7F" in lines[1]
    assert lines[2].endswith("<incomplete frame at end of dump>") and counters["frames"] == 2


def test_decode_missing_file_is_a_clean_error(capsys, tmp_path):
    assert coldpick(["protocol", "decode", str(tmp_path / "nope.bin")]) == 2
    assert "cannot read dump" in capsys.readouterr().err


def test_bench_functions_report_sane_figures():
    c = codec_throughput(2000)
    assert c["encode_frames_per_s"] > 1000 and c["parse_frames_per_s"] > 1000
    lk = link_latency("emu", 50, EmulatorOptions(time_scale=10))
    # Sanity only (the figures themselves are the bench's report): a loaded box may stall a round trip.
    assert lk["failed"] == 0 and lk["first_try"] > 0 and 0 < lk["rtt_p50_ms"] <= lk["rtt_p99_ms"] < 1000


def test_a_hex_dump_with_a_typo_names_the_character_rather_than_reading_it_as_raw(tmp_path, capsys):
    bad = tmp_path / "ack.hex"
    bad.write_text("09 01 03 81 04 33\n6b 4b be 0g\n")
    assert coldpick(["protocol", "decode", str(bad)]) == 2
    assert f"{bad}:2:11: 'g' is not a hex digit" in capsys.readouterr().err
    raw = tmp_path / "raw.bin"  # a raw capture still reads as raw, whatever bytes it holds
    raw.write_bytes(codec.pack("HOME", 2) + b"ab")
    assert read_dump(raw) == raw.read_bytes()
