"""Tools for the host<->MCU wire protocol: decode captured bytes, benchmark the codec and the link.

decode  reads a byte dump of ONE direction of the line (raw binary, or hex text with any spacing) and
        prints every frame it finds, decoded, with its byte offset, and every stretch it had to throw away
        (CRC or COBS error). It uses the same codec as the link and the emulator.
bench   measures codec throughput (frames/s, encode and parse) and command round-trip latency over a
        link (p50/p99), by default the built-in emulator on a real pty.

examples:
  coldpick protocol decode capture.bin
  echo "09 01 03 81 04 33 6b 4b be 00" > ack.hex && coldpick protocol decode ack.hex
  coldpick protocol bench                                   # codec + 2000 GET_STATUS over the emulator pty
  coldpick protocol bench --url 'emu?noise=0.01'            # the same on a line that spoils 1% of bytes each way
  coldpick protocol bench --url serial:///dev/ttyACM0?baud=921600 --commands 500
"""

from __future__ import annotations

import argparse
import json
import string
from pathlib import Path

from edge_runtime.argtypes import int_in
from firmware_protocol import codec
from firmware_protocol.bench import codec_throughput, link_latency
from firmware_protocol.errors import DecodeError, ProtocolError

HEX_TEXT = set(string.hexdigits + string.whitespace + ":,")


def read_dump(path: Path) -> bytes:
    """The bytes of a dump file: hex text if it is only hex digits and separators, else raw."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ProtocolError(f"cannot read dump {path}: {exc.strerror}") from None
    text = data.decode("ascii", errors="replace")
    if data and set(text) <= HEX_TEXT:
        digits = "".join(c for c in text if c in string.hexdigits)
        if len(digits) % 2:
            raise ProtocolError(f"{path}: hex dump has an odd number of digits ({len(digits)})")
        return bytes.fromhex(digits)
    # Hex text with a typo, not a raw capture: printable text, no 0x00 (a raw dump has one after every frame),
    # and nearly all of it hex digits. Read as raw bytes it would only say "incomplete frame".
    significant = [c for c in text if c not in string.whitespace + ":,"]
    if significant and b"\0" not in data and all(c.isprintable() for c in significant):
        if sum(c in string.hexdigits for c in significant) >= 0.9 * len(significant):
            i = next(i for i, c in enumerate(text) if c not in HEX_TEXT)
            line = text.count("\n", 0, i) + 1
            col = i - (text.rfind("\n", 0, i) + 1) + 1
            raise ProtocolError(f"{path}:{line}:{col}: {text[i]!r} is not a hex digit (the rest reads as a hex dump)")
    return data


def decode_dump(data: bytes) -> tuple[list[str], dict]:
    """One line per frame or rejected stretch, and the parser's counters at the end."""
    parser = codec.FrameParser()
    lines = []
    start = 0
    while start < len(data):
        end = data.find(b"\x00", start)
        end = len(data) if end < 0 else end + 1
        before = parser.counters()
        frames = parser.feed(data[start:end])
        after = parser.counters()
        for frame in frames:
            try:
                text = codec.describe(codec.decode(frame))
            except DecodeError as exc:
                text = f"<malformed: {exc}>"
            lines.append(f"@{start:08d} {text}")
        dropped = after["dropped_bytes"] - before["dropped_bytes"]
        if dropped:
            why = [k for k in ("crc_errors", "cobs_errors", "oversize") if after[k] > before[k]]
            lines.append(f"@{start:08d} <dropped {dropped} bytes: {', '.join(why) or 'partial'}>")
        start = end
    counters = parser.counters()
    if data and not data.endswith(b"\x00"):
        tail = data.rfind(b"\x00") + 1
        lines.append(f"@{tail:08d} <incomplete frame at end of dump>")
    return lines, counters


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Subcommands decode and bench."""
    sub = parser.add_subparsers(dest="action", metavar="<action>", required=True)
    dec = sub.add_parser("decode", help="decode a captured byte dump (raw or hex)")
    dec.add_argument("dump", type=Path, help="file with the bytes of one direction of the line")
    bench = sub.add_parser("bench", help="codec frames/s and link round-trip p50/p99")
    bench.add_argument("--frames", type=int_in(1), default=200_000, help="frames to encode and parse (default 200000)")
    bench.add_argument("--commands", type=int_in(1), default=2000, help="GET_STATUS round trips (default 2000)")
    bench.add_argument("--url", default="emu",
                       help="link URL (default: emu, the emulator on a pty; emu?noise=0.01 spoils 1%% of bytes each way)")
    bench.add_argument("--json", type=Path, metavar="FILE", help="also write the figures as JSON")


def main(args: argparse.Namespace) -> int:
    """Run the chosen action."""
    if args.action == "decode":
        lines, counters = decode_dump(read_dump(args.dump))
        print("\n".join(lines))
        print(f"# frames={counters['frames']} crc_errors={counters['crc_errors']} "
              f"cobs_errors={counters['cobs_errors']} oversize={counters['oversize']} "
              f"dropped_bytes={counters['dropped_bytes']}")
        return 0
    report = dict(codec=codec_throughput(args.frames), link=link_latency(args.url, args.commands))
    c, lk = report["codec"], report["link"]
    print(f"codec: encode {c['encode_frames_per_s']:,.0f} frames/s, parse {c['parse_frames_per_s']:,.0f} frames/s "
          f"({c['parse_mbyte_per_s']:.1f} MB/s, mean frame {c['mean_frame_bytes']:.1f} B, {c['frames']} frames); "
          f"per CPU second: encode {c['encode_frames_per_cpu_s']:,.0f}, parse {c['parse_frames_per_cpu_s']:,.0f}")
    print(f"link {lk['url']}: {lk['commands']} x {lk['command']}: round trip p50 {lk['rtt_p50_ms']:.3f} ms, "
          f"p99 {lk['rtt_p99_ms']:.3f} ms, max {lk['rtt_max_ms']:.3f} ms, {lk['commands_per_s']:,.0f} commands/s, "
          f"retransmits {lk['retransmits']}, failed {lk['failed']}, CRC errors {lk['crc_errors']}, "
          f"COBS errors {lk['cobs_errors']}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0
