"""Operator console tools: create the credentials file the console logs operators in with.

The console itself runs inside `coldpick run` when the config says `[console] enabled = true`;
it needs a users file of `user:scrypt$...` lines, which this command writes (mode 0600):

    coldpick console hash-password --user alice --file /etc/coldpick/console-users
    echo 'correct horse' | coldpick console hash-password --user bob --password-stdin

Without --file the line is printed, to paste into a file yourself. An existing user's line is replaced.
The password is never stored, only its salted scrypt hash; see docs/console.md for TLS deployment.
"""

from __future__ import annotations

import argparse
import getpass
import os
import sys
from pathlib import Path

from console.auth import user_line
from console.errors import ConsoleError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """`coldpick console hash-password ...`."""
    sub = parser.add_subparsers(dest="console_command", metavar="<action>", required=True)
    hp = sub.add_parser("hash-password", help="hash an operator's password into a users-file line",
                        description="Hash an operator's password (salted scrypt) into a `user:hash` line.")
    hp.add_argument("--user", required=True, help="operator name (letters, digits, _ . -)")
    hp.add_argument("--file", type=Path, help="users file to add the line to (created 0600; a same-named user is replaced)")
    hp.add_argument("--password-stdin", action="store_true", help="read the password from the first line of stdin")


def main(args: argparse.Namespace) -> int:
    """Run the chosen console action."""
    if args.console_command == "hash-password":
        return _hash_password(args)
    raise ConsoleError(f"unknown console action {args.console_command!r}")


def _hash_password(args: argparse.Namespace) -> int:
    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\r\n")
    else:
        password = getpass.getpass(f"password for {args.user}: ")
        if getpass.getpass("again: ") != password:
            raise ConsoleError("the two passwords differ; nothing written")
    if len(password) < 8:
        raise ConsoleError("password too short: use at least 8 characters")
    line = user_line(args.user, password)
    if args.file is None:
        print(line)
        return 0
    kept = []
    if args.file.exists():
        kept = [ln for ln in args.file.read_text(encoding="utf-8").splitlines()
                if ln.partition(":")[0].strip() != args.user]
    args.file.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.file.with_name(args.file.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write("\n".join(kept + [line]) + "\n")
    os.replace(tmp, args.file)
    print(f"wrote {args.user} to {args.file}", file=sys.stderr)
    return 0
