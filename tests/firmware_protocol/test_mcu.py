"""The firmware model on a ManualClock: timing, state machine, dedupe, watchdog, vacuum, faults (no pty)."""

import pytest

from firmware_protocol import codec
from firmware_protocol.kinematics import line_move, move_duration_s
from firmware_protocol.mcu import ManualClock, Mcu, McuConfig


class Bench:
    """Drive an Mcu frame by frame and collect what it sends, decoded."""

    def __init__(self, time_scale=1.0, **mcu_kwargs):
        self.clock = ManualClock(time_scale)
        self.mcu = Mcu(McuConfig(), self.clock, **mcu_kwargs)
        self.seq = 0
        self.sent = []  # every message the MCU sent, in order
        self._collect(self.mcu.tick())

    def _collect(self, out):
        parser = codec.MessageParser()
        msgs = [m for _, wire in out for m in parser.feed(wire)]
        self.sent += msgs
        return msgs

    def command(self, name, seq=None, **fields):
        if seq is None:
            self.seq = self.seq % 255 + 1
            seq = self.seq
        frame = codec.parse_body(codec.cobs_decode(codec.pack(name, seq, **fields)[:-1]))
        msgs = self._collect(self.mcu.handle_frame(frame))
        replies = [m for m in msgs if m.spec.kind == "reply"]
        assert len(replies) == 1, msgs
        return replies[0]

    def run(self, seconds, step=0.001, heartbeat=True):
        """Let time pass in steps, feeding the watchdog with host heartbeats unless told not to."""
        last_beat = self.clock.wall()
        for _ in range(int(round(seconds / step))):
            self.clock.advance(step)
            if heartbeat and self.clock.wall() - last_beat >= 0.1 - 1e-9:
                last_beat = self.clock.wall()
                frame = codec.parse_body(codec.cobs_decode(codec.pack("HEARTBEAT", 0, host_uptime_ms=0)[:-1]))
                self._collect(self.mcu.handle_frame(frame))
            self._collect(self.mcu.tick())

    def events(self, name):
        return [m for m in self.sent if m.name == name]

    def hello_and_home(self):
        assert self.command("HELLO", proto_major=1, proto_minor=0, host_nonce=77).name == "HELLO_REPLY"
        assert self.command("HOME").name == "ACK"
        self.run(30, step=0.01)
        assert self.mcu.homed


def test_boot_sends_boot_event_and_heartbeats_without_session():
    b = Bench()
    b.run(0.35, heartbeat=False)
    assert [m.name for m in b.sent[:1]] == ["BOOT"] and b.sent[0].seq == 1
    beats = b.events("MCU_HEARTBEAT")
    assert len(beats) >= 3 and all(m.session == 0 for m in beats)


def test_commands_need_a_session_but_estop_and_status_do_not():
    b = Bench()
    reply = b.command("HOME")
    assert reply.name == "NACK" and codec.NACK_CODES[reply.code] == "NO_SESSION"
    assert b.command("GET_STATUS").name == "STATUS"
    assert b.command("ESTOP").name == "ACK" and b.mcu.state == codec.STATE["ESTOP"]


def test_version_mismatch_is_refused_with_the_mcu_major():
    b = Bench()
    reply = b.command("HELLO", proto_major=2, proto_minor=0, host_nonce=5)
    assert reply.name == "NACK" and codec.NACK_CODES[reply.code] == "VERSION" and reply.detail == 1
    assert b.mcu.session == 0


def test_home_runs_z_then_y_then_x_and_ends_at_home():
    b = Bench()
    b.command("HELLO", proto_major=1, proto_minor=0, host_nonce=1)
    assert b.command("HOME").name == "ACK"
    b.run(0.5, step=0.01)
    assert b.mcu.plant.mech_um[0] == pytest.approx(1_000_000)  # X waits for Z and Y
    b.run(30, step=0.01)
    done = b.events("MOTION_DONE")
    assert [codec.MOTION_RESULTS[d.result] for d in done] == ["REACHED"]
    assert (done[0].x_um, done[0].y_um, done[0].z_um) == (0, 0, 2_200_000)


def test_move_done_exactly_when_the_trapezoid_ends():
    b = Bench()
    b.hello_and_home()
    t0 = b.clock.mech()
    b.command("MOVE_TO", x_um=1_000_000, y_um=0, z_um=2_200_000, speed_um_s=500_000)
    b.run(3.0)
    expected = move_duration_s(1_000_000, 500_000, 2_000_000)  # X: 2 m/s^2
    assert expected == pytest.approx(2.25)
    done = [e for e in b.mcu.log if e.kind == "event" and e.name == "MOTION_DONE"][-1]
    assert done.t_wall_s - t0 == pytest.approx(expected, abs=0.0015)
    assert done.values["x_um"] == 1_000_000


def test_diagonal_move_respects_each_axis_limits():
    cfg = McuConfig()
    motion = line_move(0.0, (0, 0, 0), (0, 1_000_000, 1_000_000), 1_000_000, cfg.axes)
    # Z (0.5 m/s) binds: path speed = 0.5 / cos 45 deg; no axis may exceed its own top speed.
    for t in [i * 0.01 for i in range(int(motion.duration_s * 100))]:
        _, v = motion.distance_and_speed(t)
        assert v * abs(motion.direction[2]) <= cfg.axes[2].vmax_um_s + 1e-6
    assert motion.position_um(motion.t_end_s) == pytest.approx((0, 1_000_000, 1_000_000))


def test_envelope_speed_and_homing_checks_nack_in_order():
    b = Bench()
    b.command("HELLO", proto_major=1, proto_minor=0, host_nonce=1)
    r = b.command("MOVE_TO", x_um=0, y_um=0, z_um=0, speed_um_s=1000)
    assert codec.NACK_CODES[r.code] == "NOT_HOMED"
    b.run(0.01)
    b.command("HOME")
    b.run(30, step=0.01)
    r = b.command("MOVE_TO", x_um=100, y_um=3_200_001, z_um=0, speed_um_s=1000)
    assert r.name == "NACK" and codec.NACK_CODES[r.code] == "ENVELOPE" and r.detail == 1
    r = b.command("MOVE_TO", x_um=100, y_um=0, z_um=0, speed_um_s=1_000_001)
    assert codec.NACK_CODES[r.code] == "BAD_ARGUMENT" and r.detail == 3
    assert b.command("MOVE_TO", x_um=2_000_000, y_um=0, z_um=0, speed_um_s=100_000).name == "ACK"
    r = b.command("MOVE_TO", x_um=0, y_um=0, z_um=0, speed_um_s=100_000)
    assert codec.NACK_CODES[r.code] == "BUSY"
    assert not [e for e in b.mcu.executed("MOVE_TO") if e.values["y_um"] == 3_200_001]


def test_retransmitted_move_is_answered_but_not_executed_again():
    b = Bench()
    b.hello_and_home()
    first = b.command("MOVE_TO", seq=40, x_um=500_000, y_um=0, z_um=2_200_000, speed_um_s=200_000)
    again = b.command("MOVE_TO", seq=40, x_um=500_000, y_um=0, z_um=2_200_000, speed_um_s=200_000)
    assert first == again and first.name == "ACK"
    assert len(b.mcu.executed("MOVE_TO")) == 1
    assert [e.kind for e in b.mcu.log if e.seq == 40 and e.name == "MOVE_TO"] == ["exec", "dup"]
    b.run(5)
    assert len(b.events("MOTION_DONE")) == 2  # HOME and this move, once


def test_same_seq_different_payload_is_a_new_command():
    b = Bench()
    b.hello_and_home()
    b.command("SUCTION", seq=9, on=1)
    b.command("SUCTION", seq=9, on=0)
    assert [e.values["on"] for e in b.mcu.executed("SUCTION")] == [1, 0]


def test_watchdog_stops_motion_and_keeps_suction():
    b = Bench()
    b.hello_and_home()
    b.command("SUCTION", on=1)
    b.command("MOVE_TO", x_um=2_000_000, y_um=0, z_um=2_200_000, speed_um_s=1_000_000)
    b.run(0.4, heartbeat=True)
    b.run(0.6, heartbeat=False)  # host goes quiet
    assert b.mcu.faults & codec.FAULT["WATCHDOG"] and b.mcu.host_lost
    assert b.mcu.valve_on, "the watchdog must never drop a carton"
    b.run(1.5, heartbeat=False)
    done = b.events("MOTION_DONE")[-1]
    assert codec.MOTION_RESULTS[done.result] == "WATCHDOG" and 0 < done.x_um < 2_000_000
    faults = b.events("FAULT")
    assert faults and faults[-1].raised == codec.FAULT["WATCHDOG"]
    r = b.command("MOVE_TO", x_um=0, y_um=0, z_um=0, speed_um_s=1000)
    assert codec.NACK_CODES[r.code] == "FAULT_ACTIVE"
    assert b.command("RESET", mode=0).name == "ACK" and b.mcu.state == codec.STATE["IDLE"]


def test_estop_latches_until_reset_and_clears_homing():
    b = Bench()
    b.hello_and_home()
    b.command("SUCTION", on=1)
    b.command("MOVE_TO", x_um=2_000_000, y_um=0, z_um=2_200_000, speed_um_s=1_000_000)
    b.run(0.5)
    x_at_estop = b.mcu.plant.mech_um[0]
    assert b.command("ESTOP").name == "ACK"
    b.run(0.5)
    assert b.mcu.plant.mech_um[0] == x_at_estop, "e-stop stops at once, no ramp"
    assert codec.MOTION_RESULTS[b.events("MOTION_DONE")[-1].result] == "ESTOP"
    assert b.mcu.valve_on and not b.mcu.homed
    for name, fields in (("HOME", {}), ("MOVE_TO", dict(x_um=0, y_um=0, z_um=0, speed_um_s=1000))):
        assert codec.NACK_CODES[b.command(name, **fields).code] == "ESTOP_LATCHED"
    assert b.command("RESET", mode=0).name == "ACK"
    assert b.mcu.state == codec.STATE["IDLE"] and b.mcu.faults == 0
    assert codec.NACK_CODES[b.command("MOVE_TO", x_um=0, y_um=0, z_um=0, speed_um_s=1000).code] == "NOT_HOMED"


def test_stall_latches_and_reset_refuses_while_jammed():
    b = Bench()
    b.hello_and_home()
    b.mcu.plant.stalled.add(2)
    b.command("MOVE_TO", x_um=0, y_um=0, z_um=1_000_000, speed_um_s=200_000)
    b.run(0.5)
    assert b.mcu.faults & codec.FAULT["STALL_Z"] and b.mcu.state == codec.STATE["FAULT"]
    assert codec.MOTION_RESULTS[b.events("MOTION_DONE")[-1].result] == "FAULT"
    r = b.command("RESET", mode=0)
    assert codec.NACK_CODES[r.code] == "CANNOT_CLEAR" and r.detail == codec.FAULT["STALL_Z"]
    b.mcu.plant.stalled.clear()
    assert b.command("RESET", mode=0).name == "ACK"


def test_vacuum_builds_only_on_a_surface_and_hooks_fire():
    grips, releases = [], []
    face_y_um = 1_000_000

    def probe(xyz_world_m):
        return "carton-7" if abs(xyz_world_m[1] * 1e6 - face_y_um) < 5_000 else None

    b = Bench(surface_probe=probe, on_grip=lambda c, p: grips.append((c, p)),
              on_release=lambda c, p: releases.append((c, p)))
    b.hello_and_home()
    b.command("SUCTION", on=1)
    b.run(0.5)
    assert b.mcu.plant.vacuum_pa < 2_000 and not grips  # open air
    b.command("SUCTION", on=0)
    b.command("MOVE_TO", x_um=500_000, y_um=face_y_um, z_um=1_000_000, speed_um_s=1_000_000)
    b.run(3)
    b.command("SUCTION", on=1)
    b.run(0.5)
    status = b.command("GET_STATUS")
    assert status.vacuum_pa > 60_000 and status.flags & codec.FLAG["VACUUM_OK"]
    assert grips and grips[0][0] == "carton-7"
    b.command("MOVE_TO", x_um=200_000, y_um=300_000, z_um=600_000, speed_um_s=1_000_000)
    b.run(3)
    assert b.mcu.plant.gripped == "carton-7", "a gripped carton travels with the cup"
    b.command("SUCTION", on=0)
    b.run(0.5)
    assert releases and releases[0][0] == "carton-7"
    assert releases[0][1] == pytest.approx((0.2, 0.3, 0.6))


def test_without_a_probe_vacuum_never_builds():
    b = Bench()
    b.hello_and_home()
    b.command("SUCTION", on=1)
    b.run(1.0)
    assert not b.command("GET_STATUS").flags & codec.FLAG["VACUUM_OK"]


def test_torn_cup_drops_the_carton_with_a_fault():
    b = Bench(surface_probe=lambda xyz: "carton")
    b.hello_and_home()
    b.command("SUCTION", on=1)
    b.run(0.5)
    assert b.mcu.plant.gripped == "carton"
    b.mcu.plant.vacuum_leak = True
    b.run(0.5)
    assert b.mcu.faults & codec.FAULT["VACUUM_LOST"] and b.mcu.plant.gripped is None


def test_reset_mid_move_reboots_with_a_boot_event_and_keeps_the_plant():
    b = Bench()
    b.hello_and_home()
    b.mcu.reset_at_fraction = 0.5
    b.command("MOVE_TO", x_um=2_000_000, y_um=0, z_um=2_200_000, speed_um_s=1_000_000)
    b.run(3)
    assert b.mcu.boots == 2 and b.mcu.session == 0 and not b.mcu.homed
    boot = b.events("BOOT")[-1]
    assert codec.RESET_CAUSES[boot.reset_cause] == "EXTERNAL" and boot.seq == 1
    assert 400_000 < b.mcu.plant.mech_um[0] < 1_600_000, "the axes stop where the reset caught them"


def test_reset_mode_1_acks_then_reboots():
    b = Bench()
    b.hello_and_home()
    assert b.command("RESET", mode=1).name == "ACK"
    b.run(0.05)
    assert b.mcu.boots == 2 and codec.RESET_CAUSES[b.events("BOOT")[-1].reset_cause] == "COMMAND"


def test_malformed_commands_get_specific_nacks():
    b = Bench()
    out = b.mcu.handle_frame(codec.Frame(3, 0x7E, b""))
    reply = codec.MessageParser().feed(out[0][1])[0]
    assert codec.NACK_CODES[reply.code] == "UNKNOWN_COMMAND" and reply.detail == 0x7E and reply.seq == 3
    out = b.mcu.handle_frame(codec.Frame(4, 0x04, b"\x00" * 3))
    reply = codec.MessageParser().feed(out[0][1])[0]
    assert codec.NACK_CODES[reply.code] == "BAD_LENGTH" and reply.detail == 3
    assert codec.NACK_CODES[b.command("GET_STATUS", seq=0).code] == "BAD_ARGUMENT"


def test_status_reports_cold_store_temperature():
    b = Bench()
    status = b.command("GET_STATUS")
    assert -1850 <= status.temp_cdeg <= -1500


def test_estop_button_acts_like_estop_and_holds_reset_off_while_pressed():
    b = Bench()
    b.hello_and_home()
    b.command("SUCTION", on=1)
    b.mcu.plant.estop_pressed = True
    b.run(0.01)
    assert b.mcu.state == codec.STATE["ESTOP"] and b.mcu.valve_on and not b.mcu.homed
    assert b.events("FAULT")[-1].raised == codec.FAULT["ESTOP"]
    r = b.command("RESET", mode=0)
    assert codec.NACK_CODES[r.code] == "CANNOT_CLEAR" and r.detail == codec.FAULT["ESTOP"]
    b.mcu.plant.estop_pressed = False
    assert b.command("RESET", mode=0).name == "ACK" and b.mcu.state == codec.STATE["IDLE"]


def test_limit_switch_stops_every_axis_and_holds_reset_off_while_pressed():
    b = Bench()
    b.hello_and_home()
    b.command("MOVE_TO", x_um=2_000_000, y_um=1_000_000, z_um=2_200_000, speed_um_s=1_000_000)
    b.run(0.5)
    b.mcu.plant.limit_pressed.add(1)  # something pushed the Y switch: a carton, a hand
    b.run(0.01)
    stopped_at = list(b.mcu.plant.mech_um)
    b.run(0.5)
    assert b.mcu.plant.mech_um == stopped_at, "a limit switch stops all axes at once"
    assert b.mcu.faults & codec.FAULT["LIMIT_Y"] and b.mcu.state == codec.STATE["FAULT"]
    assert codec.MOTION_RESULTS[b.events("MOTION_DONE")[-1].result] == "FAULT"
    assert b.events("FAULT")[-1].raised == codec.FAULT["LIMIT_Y"]
    r = b.command("RESET", mode=0)
    assert codec.NACK_CODES[r.code] == "CANNOT_CLEAR" and r.detail == codec.FAULT["LIMIT_Y"]
    b.mcu.plant.limit_pressed.clear()
    assert b.command("RESET", mode=0).name == "ACK" and b.mcu.faults == 0


def test_deferred_motion_is_answered_first_and_starts_as_of_its_acceptance():
    """handle_frame(defer=True), as the emulator calls it: the ACK comes back before the move is planned; the
    move starts at the moment it was accepted, whenever start_deferred runs, and any other call starts it first."""
    b = Bench()
    b.hello_and_home()
    b.seq += 1
    frame = codec.parse_body(codec.cobs_decode(codec.pack("MOVE_TO", b.seq, x_um=1_000_000, y_um=0, z_um=2_200_000,
                                                          speed_um_s=500_000)[:-1]))
    t_accept = b.clock.mech()
    msgs = b._collect(b.mcu.handle_frame(frame, defer=True))
    assert [m.name for m in msgs] == ["ACK"]
    assert b.mcu.motion is None and not [e for e in b.mcu.log if e.kind == "exec" and e.name == "MOVE_TO"]
    b.clock.advance(0.2)
    status = b.command("GET_STATUS")  # another frame: the move is started before it is answered
    assert codec.STATES[status.state] == "MOVING"
    assert b.mcu.motion.t0_s == t_accept
    exec_entry = [e for e in b.mcu.log if e.kind == "exec" and e.name == "MOVE_TO"][-1]
    assert exec_entry.t_wall_s == pytest.approx(t_accept)
    b.run(3.0)
    done = [e for e in b.mcu.log if e.kind == "event" and e.name == "MOTION_DONE"][-1]
    assert done.t_wall_s - t_accept == pytest.approx(move_duration_s(1_000_000, 500_000, 2_000_000), abs=0.0015)


def test_deferred_home_and_a_reboot_before_the_start():
    b = Bench()
    assert b.command("HELLO", proto_major=1, proto_minor=0, host_nonce=77).name == "HELLO_REPLY"
    b.seq += 1
    frame = codec.parse_body(codec.cobs_decode(codec.pack("HOME", b.seq)[:-1]))
    assert [m.name for m in b._collect(b.mcu.handle_frame(frame, defer=True))] == ["ACK"]
    b.mcu.reboot()  # a reset before the start: the motion it was going to start is gone with the session
    b.mcu.start_deferred()
    assert b.mcu.motion is None and codec.STATES[b.mcu.state] == "IDLE" and not b.mcu.homed
