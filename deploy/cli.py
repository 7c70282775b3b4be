"""Install coldpick on an edge box as a systemd service, or remove it again.

`install` lays out, under --root (default /):
  /opt/coldpick/venv                  a venv with the runtime only (numpy, onnxruntime, opencv, pyserial; never torch)
  /etc/coldpick/coldpick.toml         the config: the runtime defaults with the box's devices filled in
  /etc/systemd/system/coldpick.service, enabled at boot (Type=notify, watchdog, hardened)
  /etc/udev/rules.d/70-coldpick.rules /dev/coldpick-mcu and /dev/coldpick-cam (edit the VID/PID placeholders)
  /etc/sysusers.d/coldpick.conf, /etc/tmpfiles.d/coldpick.conf
It only does what is missing or changed: a second run prints "nothing to do". A locally edited config
or udev rule is kept (a newer version goes beside it as coldpick.toml.new, 70-coldpick.rules.new). On a live root (/) it then creates
the user, reloads udev and systemd, and restarts a running service; on an image it creates the user in
the image's /etc/passwd. An upgrade builds the new venv beside the old one and swaps it in only once it
runs; the old one stays as /opt/coldpick/venv.prev. `rollback` swaps the two back (a second rollback
redoes the upgrade). `verify` checks an installed root: every file against the sha256 the install
recorded (an edited config or udev rule is shown, not a problem), the venv's files against pip's RECORDs,
the config through the runtime's own loader, no torch; each problem it finds says what mends it.
`uninstall` removes all of it, including the state and logs folders.

examples:
  coldpick deploy install --root /mnt/box --dry-run              show the plan for a mounted image
  coldpick deploy install --root /mnt/box                        flash it (builds the wheel from this checkout)
  coldpick deploy install --root /mnt/box --find-links wheels/   offline: runtime wheels from a folder
  sudo coldpick deploy install                                   on the box itself (also: upgrade)
  sudo coldpick deploy rollback                                  the last upgrade broke something: go back
  coldpick deploy verify --root /mnt/box                         before shipping an image, or after months
  sudo coldpick deploy uninstall --keep-data                     remove, but keep config, calibration, state
"""

from __future__ import annotations

import argparse
from pathlib import Path

from deploy.errors import DeployError
from deploy.installer import Options, install, rollback, uninstall, verify


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The deploy subcommand's flags."""
    parser.add_argument("action", choices=["install", "uninstall", "rollback", "verify"])
    parser.add_argument("--root", type=Path, default=Path("/"), help="filesystem root to install into (default: /)")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and change nothing")
    venv = parser.add_argument_group("the venv (install)")
    venv.add_argument("--no-venv", action="store_true", help="lay out config, unit and rules only; leave the venv alone")
    venv.add_argument("--python", help="base interpreter for the venv (default: /usr/bin/python3, the box's own)")
    venv.add_argument("--wheel", type=Path, help="install this coldpick wheel instead of building one from the checkout")
    venv.add_argument("--find-links", type=Path, metavar="DIR",
                      help="take the runtime deps from this wheelhouse only (no index: offline)")
    venv.add_argument("--no-deps", action="store_true",
                      help="for tests: install coldpick alone; the venv cannot run the loop")
    parser.add_argument("--no-enable", action="store_true", help="install, but do not start at boot")
    parser.add_argument("--no-hooks", action="store_true",
                        help="do not run systemd-sysusers/tmpfiles, udevadm or systemctl afterwards")
    parser.add_argument("--keep-data", action="store_true",
                        help="uninstall: keep /etc/coldpick (config, calibration) and /var/lib/coldpick (state)")


def main(args: argparse.Namespace) -> int:
    """Run install or uninstall and print each action taken (or, with --dry-run, planned)."""
    opts = Options(
        root=args.root,
        dry_run=args.dry_run,
        venv=not args.no_venv,
        python=args.python,
        wheel=args.wheel.resolve() if args.wheel else None,
        find_links=args.find_links.resolve() if args.find_links else None,
        no_deps=args.no_deps,
        enable=not args.no_enable,
        hooks=not args.no_hooks,
        keep_data=args.keep_data,
    )
    if args.action == "verify":
        problems = verify(opts, echo=print)
        if problems:
            raise DeployError(f"verify: {len(problems)} problem(s) under {args.root}; "
                              "each PROBLEM line says what mends it")
        print(f"verify: {args.root} is as installed")
        return 0
    run = {"install": install, "uninstall": uninstall, "rollback": rollback}[args.action]
    actions = run(opts, echo=print)
    if not actions:
        print(f"{args.action}: nothing to do under {args.root}")
    else:
        done = "planned" if args.dry_run else "done"
        print(f"{args.action}: {len(actions)} action(s) {done} under {args.root}")
    return 0
