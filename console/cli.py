"""Operator console tools: the operators' credentials file, the console's bench, and its screenshot.

The console itself runs inside `coldpick run` when the config says `[console] enabled = true`;
it needs a users file of `user:scrypt$...` lines, which `hash-password` writes (mode 0600):

    coldpick console hash-password --user alice --file /etc/coldpick/console-users
    echo 'correct horse' | coldpick console hash-password --user bob --password-stdin

Without --file the line is printed, to paste into a file yourself. An existing user's line is replaced.
The password is never stored, only its salted scrypt hash; see docs/console.md for TLS deployment.

`bench` measures what the console costs the real loop while an operator watches, from another machine
(a viewer process making the page's requests) and from a headless Chromium on the box (needs Debian's
chromium and chromium-driver); the video's delay from capture to the viewer; click-to-verdict times:

    coldpick console bench                                   shipped model, sim camera, emulator
    coldpick console bench --model /tmp/m.onnx --rounds 6 --json --out docs/console_bench.json

`screenshot` renders the page from a real session (a few automatic picks, then Manual and a jog):

    coldpick console screenshot --out docs/console.png
"""

from __future__ import annotations

import argparse
import getpass
import json
import os
import sys
from pathlib import Path

from console.auth import load_users, user_line
from console.errors import ConsoleConfigError, ConsoleError
from edge_runtime.argtypes import int_in
from edge_runtime.errors import read_text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`coldpick console hash-password | bench | screenshot ...`."""
    sub = parser.add_subparsers(dest="console_command", metavar="<action>", required=True)
    hp = sub.add_parser("hash-password", help="hash an operator's password into a users-file line",
                        description="Hash an operator's password (salted scrypt) into a `user:hash` line.")
    hp.add_argument("--user", required=True, help="operator name (letters, digits, _ . -)")
    hp.add_argument("--file", type=Path, help="users file to add the line to (created 0600; a same-named user is replaced)")
    hp.add_argument("--password-stdin", action="store_true", help="read the password from the first line of stdin")
    b = sub.add_parser("bench", help="the console's cost to the loop, the video delay, command round trips",
                       description="Run the real loop in manual mode in alternating blocks: console off, console on "
                                   "with a remote viewer's traffic (another process), console on with a headless "
                                   "Chromium drawing the page; report the loop's e2e latency in each (budget: +5 % at "
                                   "p50), the video delay capture -> viewer and click-to-verdict command times.")
    b.add_argument("--config", metavar="FILE", help="TOML config overriding the embedded defaults (model, source, link)")
    b.add_argument("--model", metavar="ONNX", help="the model to run (default: [model] path, else the shipped one)")
    b.add_argument("--rounds", type=int, default=4, help="rounds of one block per arm each (default 4)")
    b.add_argument("--frames", type=int, default=40, help="frames per block (default 40)")
    b.add_argument("--commands", type=int, default=20, help="timed commands of each kind (default 20)")
    b.add_argument("--json", action="store_true", help="print the report as one JSON object on the last line")
    b.add_argument("--out", type=Path, metavar="FILE", help="also write the JSON report to FILE")
    sh = sub.add_parser("screenshot", help="a PNG of the whole console page from a real session",
                        description="Run the real loop with the console on: a few automatic picks, then Manual and "
                                    "a 10 mm jog; save the whole page as seen by a headless Chromium.")
    sh.add_argument("--out", type=Path, required=True, metavar="PNG", help="where to write the picture")
    sh.add_argument("--config", metavar="FILE", help="TOML config overriding the embedded defaults")
    sh.add_argument("--model", metavar="ONNX", help="the model to run (default: [model] path, else the shipped one)")
    sh.add_argument("--picks", type=int_in(0), default=2, help="automatic pick attempts before taking over (default 2)")
    sh.add_argument("--seed", type=int_in(0, 2**31 - 1), help="the synthetic scene (default: [source] seed)")


def main(args: argparse.Namespace) -> int:
    """Run the chosen console action."""
    if args.console_command == "hash-password":
        return _hash_password(args)
    if args.console_command == "bench":
        return _bench(args)
    if args.console_command == "screenshot":
        from console.screenshot import take_screenshot

        out = take_screenshot(args.config, args.out, model=args.model, picks=args.picks, seed=args.seed,
                              log=lambda line: print(line, file=sys.stderr))
        print(f"wrote {out}")
        return 0
    raise ConsoleError(f"unknown console action {args.console_command!r}")


def _hash_password(args: argparse.Namespace) -> int:
    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\r\n")
    else:
        try:
            password = getpass.getpass(f"password for {args.user}: ")
            again = getpass.getpass("again: ")
        except EOFError:
            raise ConsoleError("no password read: no terminal to ask on; pipe it in with --password-stdin") from None
        if again != password:
            raise ConsoleError("the two passwords differ; nothing written")
    if len(password) < 8:
        raise ConsoleError("password too short: use at least 8 characters")
    line = user_line(args.user, password)
    if args.file is None:
        print(line)
        return 0
    kept = []
    if args.file.exists():
        text = read_text(args.file, "users file", ConsoleError)
        if any(ln.strip() and not ln.strip().startswith("#") for ln in text.splitlines()):
            try:
                load_users(args.file)  # only ever add to a users file, never to a config or anything else
            except ConsoleConfigError as exc:
                raise ConsoleError(f"--file {args.file} is not a console users file ({exc}); nothing written") from None
        kept = [ln for ln in text.splitlines() if ln.partition(":")[0].strip() != args.user]
    args.file.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.file.with_name(args.file.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write("\n".join(kept + [line]) + "\n")
    os.replace(tmp, args.file)
    print(f"wrote {args.user} to {args.file}", file=sys.stderr)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from console.bench import format_report, run_bench

    if args.rounds < 1 or args.frames < 5 or args.commands < 1:
        raise ConsoleError("bench: need --rounds >= 1, --frames >= 5 and --commands >= 1")
    result = run_bench(args.config, model=args.model, rounds=args.rounds, frames=args.frames,
                       commands=args.commands, log=lambda line: print(line, file=sys.stderr))
    print(format_report(result))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result))
    return 0
