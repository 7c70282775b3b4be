"""The `coldpick` command: one entry point, one subcommand per capability.

Each subcommand lives in the package that owns it, as a module with
`add_arguments(parser)` and `main(args) -> int`. Those modules must import
without torch; a subcommand that needs torch calls `errors.require("torch", ...)`
inside `main`, so `coldpick --help` and the runtime commands work on the edge box.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from edge_runtime import __version__
from edge_runtime.errors import ColdpickError

# (name, module, one-line help). Order is the order shown by --help.
COMMANDS: list[tuple[str, str, str]] = [
    ("run", "edge_runtime.run_cli", "the closed picking loop: camera -> detect -> locate -> pick over the serial link"),
    ("bench", "bench.cli", "latency per stage, against peer runtimes and per model variant on this box's cores"),
    ("calib", "calib.cli", "stereo and camera-to-gantry calibration: make, check and import calibration files"),
    ("console", "console.cli", "operator console: passwords for its users file, its cost to the loop, a screenshot"),
    ("deploy", "deploy.cli", "install the edge box's service, venv, config and udev rule under a root (or remove them)"),
    ("emulator", "firmware_protocol.cli", "the gantry MCU firmware emulator on a pty, with fault injection"),
    ("eval", "train.eval_cli", "measure a .pt or .onnx detector on a dataset: mAP, FN/FP rates, latency, PR curve"),
    ("export", "export.cli", "turn weights into a checked, self-describing ONNX model (FP32 or INT8)"),
    ("models", "models.cli", "list the model variants with parameter counts and GFLOPs (needs the export extra)"),
    ("protocol", "firmware_protocol.protocol_cli", "MCU wire protocol tools: decode a byte dump, benchmark codec and link"),
    ("sim", "sim.cli", "the synthetic cold-store warehouse: YOLO datasets, preview sheets, scenes, speed bench"),
    ("train", "train.cli", "train a carton detector on the synthetic warehouse or a YOLO dataset (yolov5 recipe)"),
]

EPILOG = """\
start here:
  coldpick run                 closed loop on the shipped model, the synthetic camera and the emulator
  coldpick <command> --help    what a command does, with examples
"""


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="coldpick",
        description="Vision-guided carton picking for cold-storage gantry robots.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"coldpick {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for name, module_name, help_text in COMMANDS:
        module = importlib.import_module(module_name)
        p = sub.add_parser(
            name,
            help=help_text,
            description=(module.__doc__ or help_text).strip(),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def _protocol_error_types() -> tuple[type[BaseException], ...]:
    try:
        from firmware_protocol.errors import ProtocolError
    except ModuleNotFoundError:
        return ()
    return (ProtocolError,)


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, run one subcommand, and turn user errors into one-line messages."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from edge_runtime.logsetup import setup_logging

    setup_logging(args.verbose)
    user_errors = (ColdpickError, *_protocol_error_types())
    try:
        return int(args._module.main(args) or 0)
    except user_errors as exc:
        print(f"coldpick {args.command}: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)
    except OSError as exc:
        # A path the user gave that cannot be written or read (an --out under a regular file, a folder where a
        # file goes, no permission): one line naming it, as the shell's tools do, not a traceback.
        if exc.filename is None:
            raise
        names = f"{exc.filename}" + (f" -> {exc.filename2}" if exc.filename2 is not None else "")
        print(f"coldpick {args.command}: error: {names}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        logging.getLogger("coldpick").warning("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
