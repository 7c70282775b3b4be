"""Benchmarks: codec throughput (frames/s) and command round-trip latency over a link (p50/p99).

Numbers, not assertions: `coldpick protocol bench` prints them, and the tests only check that they are sane.
"""

from __future__ import annotations

import time

from firmware_protocol import codec
from firmware_protocol.emulator import EmulatorOptions
from firmware_protocol.errors import LinkTimeout
from firmware_protocol.link import open_link


def _sample_messages() -> list[codec.Message]:
    """A representative mix: the traffic of one pick (moves, suction, status, heartbeats, acks)."""
    return [
        codec.build("MOVE_TO", 7, x_um=1_200_000, y_um=2_350_000, z_um=600_000, speed_um_s=250_000),
        codec.build("ACK", 7, cmd_id=0x04),
        codec.build("HEARTBEAT", 0, host_uptime_ms=123_456),
        codec.build("STATUS", 8, x_um=1_200_000, y_um=2_350_000, z_um=600_000, state=0, flags=0x1F, faults=0,
                    vacuum_pa=62_500, temp_cdeg=-1850, motion_seq=7, motion_result=2, uptime_ms=987_654),
        codec.build("MCU_HEARTBEAT", 0, uptime_ms=1000, session=0x1234, state=2, flags=0x13, faults=0,
                    motion_seq=7, motion_result=1),
    ]


def codec_throughput(n_frames: int = 200_000) -> dict:
    """Encode and parse n_frames of the sample mix; frames per second each way and mean frame size.

    Rates are given per wall second and per CPU second of this process: on a shared machine the
    second one is what the codec itself costs.
    """
    sample = _sample_messages()
    msgs = [sample[i % len(sample)] for i in range(n_frames)]
    t0, c0 = time.perf_counter(), time.process_time()
    wires = [codec.encode(m) for m in msgs]
    t_encode, c_encode = time.perf_counter() - t0, time.process_time() - c0
    stream = b"".join(wires)
    parser = codec.MessageParser()
    t0, c0 = time.perf_counter(), time.process_time()
    got = 0
    for i in range(0, len(stream), 4096):  # serial-sized reads
        got += len(parser.feed(stream[i:i + 4096]))
    t_parse, c_parse = time.perf_counter() - t0, time.process_time() - c0
    if got != n_frames:
        raise AssertionError(f"parser returned {got} of {n_frames} frames: {parser.counters()}")
    return dict(frames=n_frames, mean_frame_bytes=len(stream) / n_frames,
                encode_frames_per_s=n_frames / t_encode, parse_frames_per_s=n_frames / t_parse,
                parse_mbyte_per_s=len(stream) / t_parse / 1e6,
                encode_frames_per_cpu_s=n_frames / max(c_encode, 1e-9),
                parse_frames_per_cpu_s=n_frames / max(c_parse, 1e-9))


def link_latency(url: str = "emu", n_commands: int = 2000, emulator_options: EmulatorOptions | None = None,
                 command: str = "GET_STATUS") -> dict:
    """Send n_commands over the link and report round-trip percentiles and the link counters.

    The percentiles cover commands answered on their first try; a command that failed after its last try
    is counted in `failed` (on a clean line there are none).
    """
    failed = 0
    with open_link(url, emulator_options=emulator_options) as link:
        t0 = time.perf_counter()
        for _ in range(n_commands):
            try:
                link.send(command)
            except LinkTimeout:
                failed += 1
        elapsed = time.perf_counter() - t0
        stats = link.stats
        samples_ms = sorted(s * 1000 for s in stats.rtt_s)
        return dict(url=url, command=command, commands=n_commands, failed=failed, commands_per_s=n_commands / elapsed,
                    rtt_p50_ms=stats.rtt_p50_ms, rtt_p99_ms=stats.rtt_p99_ms,
                    rtt_max_ms=samples_ms[-1] if samples_ms else float("nan"), first_try=len(samples_ms),
                    retransmits=stats.retransmits, timeouts=stats.timeouts, crc_errors=stats.crc_errors,
                    cobs_errors=stats.cobs_errors, dropped_bytes=stats.dropped_bytes)
