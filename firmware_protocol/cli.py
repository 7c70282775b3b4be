"""Run the gantry MCU emulator on a fresh pty, so any serial client can drive it like the real board.

It prints the tty path on the first line of stdout and serves it until Ctrl-C, then prints its counters.
The mechanics (axes, vacuum) can run faster than real time; the protocol timers (watchdog, heartbeat)
always run in real time. Faults can be injected on the line and in the machine.

examples:
  coldpick emulator                                     # real time, default envelope
  coldpick emulator --time-scale 10 --link /tmp/mcu     # 10x mechanics; /tmp/mcu -> /dev/pts/N
  coldpick emulator --noise 0.01 --reply-delay-ms 30    # 1% of bytes dropped/flipped each way, slow replies
  coldpick emulator --stall-axis z --surface everywhere # jammed Z; the cup seals wherever it is
  coldpick protocol bench --url serial:///tmp/mcu      # then drive it from another shell
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from firmware_protocol.emulator import Emulator, EmulatorOptions, LineFaults, axis_index
from firmware_protocol.errors import ProtocolError
from firmware_protocol.kinematics import AxisLimits
from firmware_protocol.mcu import McuConfig, surface_everywhere

SURFACES = {"none": None, "everywhere": surface_everywhere}


def parse_envelope(text: str, base: McuConfig) -> tuple[AxisLimits, AxisLimits, AxisLimits]:
    """`X0:X1,Y0:Y1,Z0:Z1` in metres -> axis limits (drive speeds kept from `base`)."""
    parts = text.split(",")
    if len(parts) != 3:
        raise ProtocolError(f"--envelope {text!r}: expected X0:X1,Y0:Y1,Z0:Z1 in metres, e.g. 0:2.4,0:3.2,0:2.2")
    axes = []
    for name, part, axis in zip("XYZ", parts, base.axes):
        try:
            lo_m, hi_m = (float(v) for v in part.split(":"))
        except ValueError:
            raise ProtocolError(f"--envelope {text!r}: {name} range {part!r} is not LO:HI in metres") from None
        if not lo_m < hi_m:
            raise ProtocolError(f"--envelope {text!r}: {name} range {part!r} must have LO < HI")
        if max(abs(lo_m), abs(hi_m)) > 2000.0:
            raise ProtocolError(f"--envelope {text!r}: {name} range {part!r} does not fit int32 micrometres")
        axes.append(AxisLimits(round(lo_m * 1e6), round(hi_m * 1e6), axis.vmax_um_s, axis.amax_um_s2))
    return tuple(axes)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The emulator's options."""
    parser.add_argument("--time-scale", type=float, default=1.0, metavar="F",
                        help="mechanics run F times faster than real time (default 1)")
    parser.add_argument("--envelope", metavar="X0:X1,Y0:Y1,Z0:Z1",
                        help="workspace limits in metres (default 0:2.4,0:3.2,0:2.2)")
    parser.add_argument("--surface", choices=sorted(SURFACES), default="none",
                        help="where the suction cup seals: nowhere (default: vacuum never builds) or everywhere")
    parser.add_argument("--noise", type=float, default=0.0, metavar="RATE",
                        help="fraction of bytes corrupted each way, half dropped and half bit-flipped")
    parser.add_argument("--drop", type=float, default=0.0, metavar="RATE", help="byte drop rate, both ways")
    parser.add_argument("--flip", type=float, default=0.0, metavar="RATE", help="byte bit-flip rate, both ways")
    parser.add_argument("--dup", type=float, default=0.0, metavar="RATE", help="byte duplication rate, both ways")
    parser.add_argument("--reply-delay-ms", type=float, default=0.0, metavar="MS", help="hold every reply back")
    parser.add_argument("--stall-axis", choices=["x", "y", "z"], help="jam this axis from the start")
    parser.add_argument("--reset-mid-move", type=float, metavar="FRACTION",
                        help="reboot the MCU when the first MOVE_TO is this far through (0..1)")
    parser.add_argument("--seed", type=int, default=0, help="seed for the line-noise generator")
    parser.add_argument("--link", metavar="PATH", help="also make PATH a symlink to the tty")


def build_options(args: argparse.Namespace) -> EmulatorOptions:
    """EmulatorOptions from parsed arguments (ProtocolError naming the option if a value is wrong)."""
    if not args.time_scale > 0:
        raise ProtocolError(f"--time-scale {args.time_scale}: expected a factor > 0")
    if args.reply_delay_ms < 0:
        raise ProtocolError(f"--reply-delay-ms {args.reply_delay_ms}: expected >= 0")
    if not 0.0 <= args.noise <= 1.0:
        raise ProtocolError(f"--noise {args.noise}: expected a per-byte fault rate in 0..1")
    config = McuConfig()
    if args.envelope:
        config = McuConfig(axes=parse_envelope(args.envelope, config))
    faults = LineFaults(drop_rate=args.drop + args.noise / 2, flip_rate=args.flip + args.noise / 2,
                        dup_rate=args.dup)
    return EmulatorOptions(time_scale=args.time_scale, config=config, surface_probe=SURFACES[args.surface],
                           rx_faults=faults, tx_faults=faults, reply_delay_s=args.reply_delay_ms / 1000.0,
                           seed=args.seed)


def main(args: argparse.Namespace) -> int:
    """Serve the emulator until Ctrl-C (SIGINT) or SIGTERM."""
    # Install the handlers explicitly: a process started in the background by a non-interactive shell
    # (CI, a test runner under nohup) inherits SIGINT ignored, and Python then never raises KeyboardInterrupt.
    # The handlers only set a flag: a KeyboardInterrupt raised wherever the signal lands (say, between
    # printing the tty and entering the wait) escaped as exit status 130.
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
    signal.signal(signal.SIGTERM, lambda signum, frame: stop.set())
    emulator = Emulator(build_options(args))
    if args.stall_axis:
        emulator.stall_axis(axis_index(args.stall_axis))
    if args.reset_mid_move is not None:
        emulator.reset_mid_move(args.reset_mid_move)
    with emulator:
        if args.link:
            if os.path.lexists(args.link):
                if not os.path.islink(args.link):
                    raise ProtocolError(f"--link {args.link}: exists and is not a symlink; refusing to replace it")
                os.unlink(args.link)
            os.symlink(emulator.tty_path, args.link)
        print(emulator.tty_path, flush=True)
        try:
            while not stop.wait(0.5):
                pass
        finally:
            if args.link and os.path.islink(args.link):
                os.unlink(args.link)
            print(f"emulator counters: {emulator.counters()}", file=sys.stderr)
    return 0
