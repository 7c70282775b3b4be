"""Host link against the emulator over a real pty (os.openpty + pyserial), on the accelerated clock."""

import os
import threading
import time
from collections import Counter

import pytest

from firmware_protocol import codec
from firmware_protocol.emulator import Emulator, EmulatorOptions, LineFaults
from firmware_protocol.errors import (
    CommandFailed, HandshakeError, LinkError, LinkTimeout, McuResetDetected, MotionFailed,
)
from firmware_protocol.kinematics import move_duration_s
from firmware_protocol.link import FAULT_LOG_INTERVAL_S, LinkStats, open_link
from firmware_protocol.mcu import McuConfig

SCALE = 20.0  # mechanics 20x faster than real time; protocol timers stay real


def _open_fds():
    return len(os.listdir("/proc/self/fd"))


@pytest.fixture
def no_leaks():
    threads, fds = threading.active_count(), _open_fds()
    yield
    deadline = time.monotonic() + 2
    while (threading.active_count() > threads or _open_fds() > fds) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert threading.active_count() == threads, [t.name for t in threading.enumerate()]
    assert _open_fds() == fds


@pytest.fixture
def link(no_leaks):
    with open_link("emu", emulator_options=EmulatorOptions(time_scale=SCALE)) as lk:
        yield lk


def homed(lk):
    lk.home()
    lk.wait_motion_done(timeout_s=5)
    return lk


def drain(lk):
    out = []
    while (event := lk.next_event(0.0)) is not None:
        out.append(event)
    return out


def wait_event(lk, kind, timeout_s=2.0):
    """The first event of `kind` within timeout_s (others are dropped), or None. The MCU reports the
    motion's end before the fault that ended it, so a FAULT may still be on the wire when the wait returns."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        event = lk.next_event(left)
        if event is not None and event.kind == kind:
            return event
    return None


def test_handshake_over_a_real_pty(link):
    assert link.emulator.tty_path.startswith("/dev/pts/")
    info = link.mcu_info
    assert info.proto_version == (codec.PROTO_MAJOR, codec.PROTO_MINOR)
    assert info.envelope_um == ((0, 2_400_000), (0, 3_200_000), (0, 2_200_000))
    status = link.get_status()
    assert status.state == "IDLE" and not status.homed and status.faults == ()
    assert link.emulator.log_entries("exec")[0].name == "HELLO"


def test_version_mismatch_refused(no_leaks):
    opts = EmulatorOptions(config=McuConfig(proto_version=(2, 0)))
    with pytest.raises(HandshakeError, match="MCU speaks protocol major version 2, this host speaks 1"):
        open_link("emu", emulator_options=opts)


def test_home_over_pty(link):
    homed(link)
    status = link.get_status()
    assert status.homed and status.position_um == (0, 0, 2_200_000) and status.motion_result == "REACHED"


def test_last_write_is_stamped_between_the_send_and_its_reply(link):
    t0 = time.monotonic()
    link.get_status()
    t1 = time.monotonic()
    assert t0 < link.last_write_s < t1
    assert link.stats.rtt_s[-1] > 0  # the reply came after the write, inside the same send


def test_move_done_arrives_at_the_right_time(link):
    homed(link)
    drain(link)
    t_start = time.monotonic()
    seq = link.move_to(1_000_000, 0, 2_200_000, speed_um_s=500_000)
    result = link.wait_motion_done(timeout_s=5)
    t_host = time.monotonic() - t_start
    expected_s = move_duration_s(1_000_000, 500_000, 2_000_000)  # 2.25 s of machine time
    assert result.ok and result.seq == seq and result.position_um == (1_000_000, 0, 2_200_000)
    log = link.emulator.log_entries()
    t_exec = next(e.t_wall_s for e in log if e.kind == "exec" and e.seq == seq)
    t_done = next(e.t_wall_s for e in log if e.kind == "event" and e.name == "MOTION_DONE"
                  and e.values["motion_seq"] == seq)
    # Never early, and late only by the emulator thread's wake-up: at most 50 ms of wall time on a loaded
    # box (the profile's own timing is pinned to the millisecond on a ManualClock in test_mcu).
    assert expected_s - 0.1 <= (t_done - t_exec) * SCALE <= expected_s + 0.05 * SCALE
    assert expected_s / SCALE * 0.95 <= t_host <= expected_s / SCALE + 0.1
    assert [e.kind for e in drain(link)] == ["MOTION_DONE"]


def test_known_status_follows_motion_and_faults_without_a_round_trip(link):
    homed(link)
    assert link.known_status() is None  # nothing read yet: the position is unknown
    first = link.get_status()
    assert link.known_status() == first
    link.move_to(500_000, 0, 2_200_000, speed_um_s=1_000_000)
    assert link.known_status() is None  # moving: where the tool is now is not known here
    link.wait_motion_done(timeout_s=5)
    sent = link.stats.frames_tx
    known = link.known_status()
    assert known is not None and known.position_um == (500_000, 0, 2_200_000) and known.state == first.state
    assert known.motion_result == "REACHED" and not known.moving
    assert link.stats.frames_tx == sent  # no command went out for it
    read = link.get_status()
    assert (read.position_um, read.state, read.homed, read.motion_seq) == \
        (known.position_um, known.state, known.homed, known.motion_seq)
    link.estop()  # the FAULT event (state, faults) and the next heartbeat (flags) bring it up to date
    deadline = time.monotonic() + 1.0
    while (k := link.known_status()) is not None and k.homed and time.monotonic() < deadline:
        time.sleep(0.01)
    assert k is not None and k.state == "ESTOP" and "ESTOP" in k.faults and not k.homed


def test_known_status_goes_stale_when_the_mcu_falls_silent(link):
    homed(link)
    link.get_status()
    assert link.known_status() is not None
    link.emulator.mute(True)
    time.sleep(0.4)  # past KNOWN_STATUS_MAX_AGE_S without a heartbeat
    assert link.known_status() is None
    link.emulator.mute(False)
    time.sleep(0.25)
    assert link.known_status() is not None  # heartbeats confirm it again


def test_known_status_is_dropped_at_a_reset(link):
    homed(link)
    link.get_status()
    link.reboot()
    assert link.known_status() is None


def test_move_outside_envelope_is_nacked(link):
    homed(link)
    with pytest.raises(CommandFailed) as failed:
        link.move_to(1_000_000, 3_300_000, 1_000_000, speed_um_s=100_000)
    assert failed.value.code == "ENVELOPE" and failed.value.detail == 1
    assert link.stats.nacks == 1
    assert not link.emulator.log_entries("exec")[-1].name == "MOVE_TO"


def test_estop_latches_then_reset_and_rehome(link):
    homed(link)
    link.suction(True)
    link.move_to(2_000_000, 1_000_000, 1_000_000, speed_um_s=200_000)  # ~0.55 s wall: still moving at the e-stop
    time.sleep(0.03)
    link.estop()
    with pytest.raises(MotionFailed, match="ESTOP"):
        link.wait_motion_done(timeout_s=2)
    status = link.get_status()
    assert status.state == "ESTOP" and "ESTOP" in status.faults and status.suction_on and not status.homed
    with pytest.raises(CommandFailed, match="ESTOP_LATCHED"):
        link.move_to(0, 0, 0, speed_um_s=100_000)
    link.reset()
    assert link.get_status().state == "IDLE"
    homed(link)
    link.move_to(100_000, 100_000, 1_000_000, speed_um_s=500_000)
    assert link.wait_motion_done(timeout_s=5).ok


def test_estop_button_latches_until_pulled_out(link):
    homed(link)
    link.suction(True)
    drain(link)
    link.move_to(2_000_000, 1_000_000, 1_000_000, speed_um_s=200_000)  # ~0.55 s wall: still moving at the e-stop
    time.sleep(0.03)
    link.emulator.press_estop()
    with pytest.raises(MotionFailed, match="ESTOP"):
        link.wait_motion_done(timeout_s=2)
    fault = wait_event(link, "FAULT")
    assert fault is not None, "no FAULT event within 2 s of the e-stop"
    assert fault.message.raised == codec.FAULT["ESTOP"] and codec.STATES[fault.message.state] == "ESTOP"
    status = link.get_status()
    assert status.state == "ESTOP" and status.suction_on and not status.homed
    with pytest.raises(CommandFailed) as refused:
        link.reset()  # the button is still pressed
    assert refused.value.code == "CANNOT_CLEAR" and refused.value.detail == codec.FAULT["ESTOP"]
    link.emulator.press_estop(False)
    link.reset()
    homed(link)
    link.move_to(100_000, 100_000, 1_000_000, speed_um_s=500_000)
    assert link.wait_motion_done(timeout_s=5).ok
    assert [e.name for e in link.emulator.log_entries("input")] == ["ESTOP_BUTTON"]


def test_watchdog_trips_when_the_heartbeat_stops(link):
    homed(link)
    link.suction(True)
    drain(link)
    link.move_to(2_000_000, 2_000_000, 500_000, speed_um_s=100_000)  # ~29 s machine time, 1.5 s wall
    link.set_heartbeat(False)
    with pytest.raises(MotionFailed, match="WATCHDOG"):
        link.wait_motion_done(timeout_s=3)
    kinds = [e.kind for e in drain(link)]
    assert "FAULT" in kinds and "MOTION_DONE" in kinds
    link.set_heartbeat(True)
    status = link.get_status()
    assert "WATCHDOG" in status.faults and status.state == "FAULT"
    assert status.suction_on, "the watchdog keeps suction: a held carton is not dropped"
    assert status.position_um != (2_000_000, 2_000_000, 500_000)
    link.reset()
    assert link.get_status().faults == ()


def test_retransmit_is_deduplicated_by_the_mcu(link):
    homed(link)
    link.emulator.set_reply_delay(0.15)  # longer than the 100 ms ACK timeout: the host must retransmit
    link.move_to(300_000, 0, 2_200_000, speed_um_s=500_000)
    link.emulator.set_reply_delay(0.0)
    assert link.wait_motion_done(timeout_s=5).ok
    moves = [e for e in link.emulator.log_entries() if e.name == "MOVE_TO"]
    assert [e.kind for e in moves][:2] == ["exec", "dup"] and sum(e.kind == "exec" for e in moves) == 1
    assert link.stats.retransmits >= 1
    time.sleep(0.3)
    assert link.stats.stale_replies >= 1  # the late answer to the retransmit, recognised and ignored


def test_reset_mid_move_is_detected_and_reported(link):
    homed(link)
    drain(link)
    link.emulator.reset_mid_move(0.5)
    link.move_to(2_000_000, 0, 2_200_000, speed_um_s=1_000_000)
    with pytest.raises(McuResetDetected):
        link.wait_motion_done(timeout_s=3)
    assert link.reset_count == 1
    kinds = [e.kind for e in drain(link)]
    assert "BOOT" in kinds and "RESET" in kinds
    with pytest.raises(CommandFailed, match="NOT_HOMED"):  # the link re-handshakes by itself, homing is gone
        link.move_to(0, 0, 2_000_000, speed_um_s=100_000)
    assert link.mcu_info.reset_cause == "EXTERNAL"
    homed(link)
    assert link.reset_count == 1


def test_stalled_axis_faults_the_motion(link):
    homed(link)
    link.emulator.stall_axis("z")
    link.move_to(0, 0, 1_000_000, speed_um_s=500_000)
    with pytest.raises(MotionFailed, match="FAULT"):
        link.wait_motion_done(timeout_s=3)
    assert "STALL_Z" in link.get_status().faults
    with pytest.raises(CommandFailed, match="CANNOT_CLEAR"):
        link.reset()
    link.emulator.stall_axis("z", stalled=False)
    link.reset()


def test_reboot_command_and_link_lost(link):
    info = link.reboot()
    assert info.reset_cause == "COMMAND" and link.reset_count == 1
    link.emulator.mute(True)
    time.sleep(codec.HOST_LINK_LOST_S + 0.3)
    link.emulator.mute(False)
    time.sleep(0.3)
    kinds = [e.kind for e in drain(link)]
    assert "LINK_LOST" in kinds and "LINK_RESTORED" in kinds and link.stats.link_lost == 1


def test_failing_callback_is_counted_not_fatal(no_leaks):
    def explode(event):
        raise RuntimeError("callback bug")

    with open_link("emu", emulator_options=EmulatorOptions(time_scale=SCALE), on_event=explode) as lk:
        homed(lk)
        assert lk.stats.callback_errors >= 1
        assert lk.get_status().homed


def test_open_by_tty_path_and_bad_urls(no_leaks):
    with Emulator(EmulatorOptions(time_scale=SCALE)) as emu:
        with open_link(emu.tty_path) as lk:
            assert lk.get_status().state == "IDLE"
        with open_link(f"serial://{emu.tty_path}?baud=115200") as lk:
            assert lk.port.baudrate == 115200
    with pytest.raises(LinkError, match="baud must be an integer"):
        open_link("serial:///dev/ttyACM0?baud=fast")
    with pytest.raises(LinkError, match="cannot open serial link '/dev/does-not-exist'"):
        open_link("/dev/does-not-exist")
    with pytest.raises(LinkError, match="unknown emu URL option"):
        open_link("emu?speed=3")
    with pytest.raises(LinkError, match=r"noise=2: expected a per-byte fault rate in 0\.\.1"):
        open_link("emu?noise=2")  # every byte lost: it would end in a HELLO timeout, not in what is wrong
    with pytest.raises(LinkError, match=r"unknown link URL 'nope:'; use emu, serial://"):
        open_link("nope:")


def test_noisy_line_200_commands_none_twice_none_lost(no_leaks, caplog):
    """1% of bytes dropped or flipped each way: every command ends ACKed or raised, none runs twice."""
    noise = LineFaults(drop_rate=0.005, flip_rate=0.005)
    opts = EmulatorOptions(time_scale=200.0, rx_faults=noise, tx_faults=noise, seed=11)
    with open_link("emu", emulator_options=opts, ack_timeout_s=0.03, max_tries=8) as lk:
        t_start = time.monotonic()
        lk.home()
        lk.wait_motion_done(timeout_s=10)
        outcomes = []  # (seq or None, name, fields, outcome)
        for i in range(200):
            name, fields = [("MOVE_TO", dict(x_um=10_000 + 1_000 * i, y_um=5_000 * (i % 7), z_um=1_500_000,
                                              speed_um_s=1_000_000)),
                            ("SUCTION", dict(on=i % 2)), ("GET_STATUS", {}), ("STOP", {})][i % 4]
            try:
                reply = lk.send(name, **fields)
                outcomes.append((reply.seq, name, fields, "ok"))
                if name == "MOVE_TO":
                    lk.wait_motion_done(timeout_s=5)
            except (LinkTimeout, CommandFailed) as exc:
                outcomes.append((None, name, fields, type(exc).__name__))
        stats = lk.stats
        log = lk.emulator.log_entries()
        counters = lk.emulator.counters()
    assert len(outcomes) == 200  # every command ended one way or the other; nothing vanished
    executed = [e for e in log if e.kind == "exec" and e.name != "HELLO"]
    per_seq = Counter(e.seq for e in executed)
    assert max(per_seq.values()) == 1, "a command ran twice"
    by_seq = {e.seq: e for e in executed}
    for seq, name, fields, outcome in outcomes:
        if outcome == "ok" and name != "GET_STATUS":
            assert by_seq[seq].name == name and by_seq[seq].values == fields
    moves = [e.values["x_um"] for e in executed if e.name == "MOVE_TO"]
    assert len(moves) == len(set(moves))
    assert counters["rx_noise"]["dropped"] + counters["rx_noise"]["flipped"] > 0
    assert stats.retransmits > 0 and stats.crc_errors + stats.cobs_errors > 0 and stats.dropped_bytes > 0
    assert counters["duplicates"] > 0, "no retransmit reached the MCU twice: the dedupe path was not exercised"
    ok = sum(1 for o in outcomes if o[3] == "ok")
    assert ok >= 190 and all(o[3] in ("ok", "LinkTimeout") for o in outcomes), Counter(o[3] for o in outcomes)
    summaries = [r.getMessage() for r in caplog.records if r.getMessage().startswith("link faults in the last")]
    assert summaries and "retransmits" in summaries[-1] and "crc_errors" in summaries[-1], "faults not logged"
    assert len(summaries) <= 2 + (time.monotonic() - t_start) / FAULT_LOG_INTERVAL_S, "fault logging not rate-limited"


def test_duplicated_bytes_cost_retransmits_never_a_second_execution(no_leaks):
    noise = LineFaults(dup_rate=0.02)
    opts = EmulatorOptions(time_scale=200.0, rx_faults=noise, tx_faults=noise, seed=5)
    with open_link("emu", emulator_options=opts, ack_timeout_s=0.03, max_tries=8) as lk:
        lk.home()
        lk.wait_motion_done(timeout_s=10)
        for i in range(40):
            lk.send("SUCTION", on=i % 2)
        stats, log, counters = lk.stats, lk.emulator.log_entries(), lk.emulator.counters()
    executed = [e for e in log if e.kind == "exec" and e.name == "SUCTION"]
    assert [e.values["on"] for e in executed] == [i % 2 for i in range(40)]  # each once, in order
    assert counters["rx_noise"]["duplicated"] > 0 and counters["tx_noise"]["duplicated"] > 0
    assert stats.crc_errors + stats.cobs_errors > 0 and stats.retransmits > 0


def test_the_closing_log_line_names_every_fault_counter_that_moved():
    stats = LinkStats(commands=5, frames_tx=6, frames_rx=7, crc_errors=2, timeouts=1)
    stats.rtt_s.extend([0.001, 0.003])
    line = stats.line()
    assert line.startswith("5 commands, 6 frames tx, 7 frames rx; ")
    assert "crc_errors 2" in line and "timeouts 1" in line and "retransmits" not in line
    assert line.endswith("RTT p50/p99 1.00/3.00 ms over 2 replies")
    assert "no faults" in LinkStats(commands=1).line()


def test_a_write_to_a_port_nobody_reads_fails_with_a_timeout_not_a_hang(no_leaks):
    """The host writes a posix serial device with os.write itself: with the other end never reading, the pty's
    buffer fills, and the write gives up after its 1 s (a LinkError naming the port), as pyserial's would."""
    import tty

    import serial

    from firmware_protocol.link import HostLink

    master, slave = os.openpty()
    tty.setraw(slave)
    port = serial.Serial(os.ttyname(slave), timeout=0.02, write_timeout=1.0)
    link = HostLink(port, heartbeat_period_s=3600)
    try:
        wire = codec.pack("GET_STATUS", 1)
        t0 = time.monotonic()
        with pytest.raises(LinkError, match=r"write to '/dev/pts/\d+' failed: write timeout \(1 s\)"):
            for _ in range(100_000):  # a pty holds some kilobytes
                link._write(wire, None)
        assert 0.9 < time.monotonic() - t0 < 5 and link.stats.io_errors == 1
        # what went out before is what the other end reads, byte for byte
        got = b""
        while chunk := _read_nonblocking(master):
            got += chunk
        assert got and got == wire * (len(got) // len(wire)) + wire[:len(got) % len(wire)]
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def _read_nonblocking(fd):
    import select

    return os.read(fd, 65536) if select.select([fd], [], [], 0.05)[0] else b""
