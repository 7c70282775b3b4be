"""Lay the edge box out under a root: the runtime venv, the config, the unit, udev, sysusers and tmpfiles.

Everything it installs, relative to the root (`/` on a live box, an image's mount point when flashing):

    opt/coldpick/venv/                         python -m venv + the coldpick wheel + runtime deps (never torch)
    opt/coldpick/install-manifest.json         what was installed, with sha256s, and which folders were made
    etc/coldpick/coldpick.toml                 edge_runtime/default.toml with the box's devices filled in
    etc/systemd/system/coldpick.service        the hardened Type=notify unit
    etc/systemd/system/multi-user.target.wants/coldpick.service -> ../coldpick.service (enabled at boot)
    etc/udev/rules.d/70-coldpick.rules         /dev/coldpick-mcu and /dev/coldpick-cam
    etc/sysusers.d/coldpick.conf               the `coldpick` system user
    etc/tmpfiles.d/coldpick.conf               state and logs folders, 30-day cleanup of the logs folder

Installing computes a plan of actions against what is already there and applies only those, so a second
run with the same inputs is an empty plan. The files the operator edits (the config and the udev rule) are
never overwritten once edited: a changed version goes beside them as `coldpick.toml.new` and
`70-coldpick.rules.new`. Uninstall removes all of it, plus the state and logs folders
that systemd made for the unit, and the folders the first install had to create. The `coldpick` system
user, once created, stays in /etc/passwd (as Debian packages leave theirs), so file ownership stays stable.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

from deploy.errors import DeployError

PREFIX = "opt/coldpick"
VENV = f"{PREFIX}/venv"
STAMP_NAME = ".coldpick-install.json"  # inside the venv: what it was built from
VENV_STAMP = f"{VENV}/{STAMP_NAME}"
VENV_NEW = f"{VENV}.new"  # an upgrade is built and checked here before it replaces VENV
VENV_PREV = f"{VENV}.prev"  # the venv an upgrade replaced: `coldpick deploy rollback` swaps it back
MANIFEST = f"{PREFIX}/install-manifest.json"
CONFIG = "etc/coldpick/coldpick.toml"
UNIT = "etc/systemd/system/coldpick.service"
ENABLE_LINK = "etc/systemd/system/multi-user.target.wants/coldpick.service"
UDEV_RULE = "etc/udev/rules.d/70-coldpick.rules"
SYSUSERS = "etc/sysusers.d/coldpick.conf"
TMPFILES = "etc/tmpfiles.d/coldpick.conf"
# Folders that are coldpick's alone: uninstall removes them whole (state and logs are made by systemd).
DATA_TREES = ["etc/coldpick", "var/lib/coldpick"]
OWNED_TREES = [PREFIX, "var/log/coldpick", *DATA_TREES]

# deploy/ file -> installed path. The config is generated (see config_template), not copied.
SHIPPED = {
    "coldpick.service": UNIT,
    "70-coldpick.rules": UDEV_RULE,
    "sysusers.conf": SYSUSERS,
    "tmpfiles.conf": TMPFILES,
}
# The files README tells the operator to edit (the USB ids, the config): once edited, an install never
# overwrites them but writes its new version beside them (NEW_SUFFIX), which neither udev nor coldpick reads.
OPERATOR_FILES = [UDEV_RULE, CONFIG]
NEW_SUFFIX = ".new"

# What the box's config changes from edge_runtime/default.toml: the real devices, and the site calibration.
BOX_CONFIG = {
    ("source", "url"): "zed:/dev/coldpick-cam",
    ("link", "url"): "serial:///dev/coldpick-mcu?baud=921600",
    ("stereo", "calibration"): "/etc/coldpick/calibration.json",
}
CONFIG_HEADER = """\
# /etc/coldpick/coldpick.toml: the edge box's coldpick config, read by coldpick.service.
#
# Written by `coldpick deploy install` from the runtime's embedded defaults (edge_runtime/default.toml),
# with the box's devices (the udev symlinks) and the site calibration filled in. Edit it in place: an
# upgrade never overwrites a locally edited file, it writes the new template beside it as coldpick.toml.new.
# Check it with `coldpick run --config /etc/coldpick/coldpick.toml --print-config`; a bad value stops the
# service with exit code 78 (EX_CONFIG), and systemd then does not restart it until you fix the file.
"""


@dataclass(frozen=True)
class Options:
    """What to install where; the CLI fills it from its flags."""

    root: Path
    dry_run: bool = False
    venv: bool = True  # False: lay out everything but the venv (config, unit and rules only)
    python: str | None = None  # base interpreter of the venv; default /usr/bin/python3 (the box's own)
    wheel: Path | None = None  # a prebuilt coldpick wheel; default: build one from this source checkout
    find_links: Path | None = None  # an offline wheelhouse for the runtime deps (implies --no-index)
    no_deps: bool = False  # tests only: the venv gets coldpick alone and cannot run the loop
    enable: bool = True  # start at boot (multi-user.target.wants symlink)
    hooks: bool = True  # on a live root: sysusers, tmpfiles, udev reload, daemon-reload, try-restart
    keep_data: bool = False  # uninstall: keep etc/coldpick and var/lib/coldpick


@dataclass
class Action:
    """One step of a plan: what it does, in words, and the function that does it."""

    verb: str
    path: str
    note: str = ""
    apply: Callable[[], None] = field(default=lambda: None, repr=False)

    def __str__(self) -> str:
        return f"{self.verb:<9} /{self.path}" + (f"  ({self.note})" if self.note else "")


def sha256(data: bytes) -> str:
    """Hex sha256 of `data`."""
    return hashlib.sha256(data).hexdigest()


def shipped_file(name: str) -> bytes:
    """A file shipped in the deploy package."""
    return resources.files("deploy").joinpath(name).read_bytes()


def runtime_default_toml(wheel: Path | None = None) -> str:
    """edge_runtime/default.toml of the wheel being installed (so the config matches it), else of this package."""
    if wheel is None:
        return resources.files("edge_runtime").joinpath("default.toml").read_text()
    try:
        with zipfile.ZipFile(wheel) as zf:
            return zf.read("edge_runtime/default.toml").decode()
    except (OSError, KeyError, zipfile.BadZipFile) as exc:
        raise DeployError(f"{wheel}: no readable edge_runtime/default.toml ({exc})") from None


def config_template(default_text: str | None = None) -> str:
    """edge_runtime/default.toml with the box's devices filled in (BOX_CONFIG), checked by re-parsing."""
    if default_text is None:
        default_text = runtime_default_toml()
    default = tomllib.loads(default_text)
    lines = default_text.splitlines()
    # default.toml's own leading comment describes the demo defaults; the box's file gets its own.
    body_start = next((i for i, line in enumerate(lines) if line.strip() and not line.startswith("#")), len(lines))
    out = [*CONFIG_HEADER.splitlines(), "", *lines[body_start:]]
    section = None
    done = set()
    for i, line in enumerate(out):
        header = re.match(r"\s*\[([A-Za-z0-9_.-]+)\]\s*(#.*)?$", line)
        if header:
            section = header.group(1)
            continue
        assign = re.match(r"(\s*)([A-Za-z0-9_-]+)(\s*=\s*)", line)
        if assign and (section, assign.group(2)) in BOX_CONFIG:
            value = BOX_CONFIG[(section, assign.group(2))]
            out[i] = f"{assign.group(1)}{assign.group(2)}{assign.group(3)}{json.dumps(value)}"
            done.add((section, assign.group(2)))
    missing = set(BOX_CONFIG) - done
    if missing:
        keys = ", ".join(f"[{s}] {k}" for s, k in sorted(missing))
        raise DeployError(f"edge_runtime/default.toml has no {keys}: the box's config template cannot be made")
    text = "\n".join(out) + "\n"
    expected = json.loads(json.dumps(default))
    for (s, k), value in BOX_CONFIG.items():
        expected[s][k] = value
    if tomllib.loads(text) != expected:
        raise DeployError("the box's config template does not parse back to the defaults plus the box's devices")
    return text


# ---- the venv -------------------------------------------------------------------------------------------


def source_checkout() -> Path:
    """The source tree this installer runs from, for building the coldpick wheel."""
    src = Path(__file__).resolve().parents[1]
    if not (src / "pyproject.toml").is_file() or not (src / "edge_runtime").is_dir():
        raise DeployError(f"{src} is not a coldpick source checkout; pass --wheel coldpick-*.whl")
    return src


# What building the wheel in this interpreter needs (pyproject's [build-system] requires): it builds without
# build isolation, so that the box needs no index to build it, and then the running Python must have them.
BUILD_CHECK = ("import setuptools, wheel; v = setuptools.__version__.split('.'); "
               "raise SystemExit(0 if int(v[0]) >= 68 else 3)")


def check_build_tools(python: str = sys.executable) -> None:
    """DeployError unless `python` has what building the wheel needs (setuptools >= 68 and wheel)."""
    proc = subprocess.run([python, "-c", BUILD_CHECK], capture_output=True, text=True)
    if proc.returncode != 0:
        raise DeployError(f"building the coldpick wheel needs setuptools >= 68 and wheel in {python}, which "
                          f"lacks them: `{python} -m pip install 'setuptools>=68' wheel`, or pass --wheel "
                          "coldpick-*.whl built elsewhere")


def check_wheel_python(target: str) -> None:
    """DeployError unless the venv's interpreter `target` is the Python version the wheel is built by.

    The wheel carries the compiled kernels for the interpreter that builds it (this one), so a venv on
    another Python version could not install it.
    """
    try:
        proc = subprocess.run([target, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                              capture_output=True, text=True)
    except OSError as exc:
        raise DeployError(f"the venv's Python {target}: {exc.strerror or exc}") from None
    ours = "%d.%d" % sys.version_info[:2]
    theirs = proc.stdout.strip()
    if proc.returncode != 0 or theirs != ours:
        raise DeployError(f"the venv's Python {target} is {theirs or 'not runnable'}, but this installer runs on "
                          f"{ours} ({sys.executable}) and builds the wheel's compiled kernels for {ours}: run "
                          "`coldpick deploy install` from a venv on the box's Python version, pass --python of "
                          f"version {ours}, or pass --wheel built for the box")


def copy_packaged_files(src: Path, stage: Path) -> None:
    """Copy what the wheel is built from (pyproject's packages, setup.py, README) from `src` to a new `stage`."""
    project = tomllib.loads((src / "pyproject.toml").read_text())
    includes = project["tool"]["setuptools"]["packages"]["find"]["include"]
    stage.mkdir()
    for name in ["pyproject.toml", "setup.py", "README.md", "LICENSE"]:
        if (src / name).is_file():
            shutil.copy2(src / name, stage / name)
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "*.so")  # the kernels are built afresh
    for pattern in includes:
        top = pattern.rstrip("*").rstrip(".")
        if (src / top / "__init__.py").is_file():
            shutil.copytree(src / top, stage / top, ignore=skip)


def build_wheel(src: Path, out_dir: Path) -> Path:
    """Build the coldpick wheel from a clean copy of the packaged files of `src` (the checkout stays untouched).

    setup.py comes along: it builds the compiled per-frame kernels (edge_runtime/_fastpath.c) into the wheel,
    for this interpreter and machine, as `pip install -e .` does in a checkout.
    """
    check_build_tools()
    stage = out_dir / "src"
    copy_packaged_files(src, stage)
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--disable-pip-version-check", "--no-deps",
          "--no-build-isolation", "--wheel-dir", str(out_dir), str(stage)], "build the coldpick wheel",
         env=reproducible_build_env(stage))
    wheels = sorted(out_dir.glob("coldpick-*.whl"))
    if len(wheels) != 1:
        raise DeployError(f"building the coldpick wheel in {out_dir} gave {len(wheels)} wheels, expected 1")
    return wheels[0]


def reproducible_build_env(stage: Path) -> dict[str, str]:
    """The environment for building the wheel in `stage` so that an unchanged checkout builds the same bytes.

    Python's CFLAGS carry -g, so the kernels' debug info would name the staging folder, a fresh temp folder
    each time: every build would differ, and every install rebuild the venv and push the real previous one
    out of venv.prev. -ffile-prefix-map writes that folder as "." instead (as Debian's reproducible builds
    do); the compiler's own CFLAGS, if any, are kept. SOURCE_DATE_EPOCH fixes the zip's timestamps too.
    """
    env = dict(os.environ)
    env["CFLAGS"] = " ".join(filter(None, [env.get("CFLAGS", ""), f"-ffile-prefix-map={stage}=."]))
    env.setdefault("SOURCE_DATE_EPOCH", "315532800")  # 1980-01-01, the earliest a zip can hold
    return env


def wheel_digest(wheel: Path) -> str:
    """sha256 over the wheel's member names and contents (zip timestamps left out, so rebuilds compare equal)."""
    h = hashlib.sha256()
    try:
        with zipfile.ZipFile(wheel) as zf:
            for name in sorted(zf.namelist()):
                h.update(name.encode() + b"\0" + hashlib.sha256(zf.read(name)).digest())
    except (OSError, zipfile.BadZipFile) as exc:
        raise DeployError(f"{wheel}: not a readable wheel: {exc}") from None
    return h.hexdigest()


def default_python() -> str:
    """The venv's base interpreter: the box's system Python, else the one running this."""
    if Path("/usr/bin/python3").exists():
        return "/usr/bin/python3"
    return getattr(sys, "_base_executable", sys.executable)


def _run(argv: list[str], what: str, env: dict[str, str] | None = None) -> str:
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, env=env)
    except OSError as exc:
        raise DeployError(f"cannot {what}: {argv[0]}: {exc.strerror or exc}") from None
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        # pip ends with "See above for output": the lines that say what failed come first, then the tail.
        errors = [ln.strip() for ln in lines[:-5] if "error" in ln.lower()][:3]
        raise DeployError(f"cannot {what}: `{' '.join(argv)}` exited {proc.returncode}: " +
                          " | ".join(errors + [ln.strip() for ln in lines[-5:]]))
    return proc.stdout


def make_venv(root: Path, opts: Options, wheel: Path, stamp: dict) -> None:
    """Build the venv beside the installed one, prove it runs without torch, then swap it in.

    A failed build leaves the installed venv (and a running service) untouched. The venv it replaces is
    kept as venv.prev, so `coldpick deploy rollback` can put it back.
    """
    staging, final = root / VENV_NEW, "/" + VENV
    if staging.exists():
        shutil.rmtree(staging)  # left behind by an interrupted install
    try:
        python = stamp["python"]
        _run([python, "-m", "venv", str(staging)], f"create the venv with {python}")
        venv_py = str(staging / "bin" / "python")
        pip = [venv_py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-input", "--no-compile"]
        if opts.find_links:
            pip += ["--no-index", "--find-links", str(opts.find_links)]
        if opts.no_deps:
            pip += ["--no-deps"]
        _run([*pip, str(wheel)], f"install {wheel.name} into the venv")
        relocate(staging, final)
        # Tracebacks on the box must name /opt/coldpick/venv/..., not the staging folder or an image's mount point.
        _run([venv_py, "-m", "compileall", "-q", "-j", "0", "-s", str(staging), "-p", final, str(staging / "lib")],
             "byte-compile the venv (the unit's /opt is read-only)")
        _check_venv(staging, f"the new venv /{VENV_NEW}", smoke_cli=not opts.no_deps)
        (staging / STAMP_NAME).write_text(json.dumps(stamp, indent=1, sort_keys=True) + "\n")
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)  # a failed build leaves nothing behind
        raise
    _swap(root / VENV, staging, root / VENV_PREV)


def _check_venv(venv: Path, where: str, smoke_cli: bool = True) -> None:
    """The venv cannot import torch, and coldpick starts from it (DeployError naming `where` if not)."""
    venv_py = str(venv / "bin" / "python")
    # -I: the venv's own packages only, never the current folder (which may be a checkout).
    found = _run([venv_py, "-I", "-c", "import importlib.util as u; print(u.find_spec('torch') is not None)"],
                 "check for torch")
    if found.strip() != "False":
        raise DeployError(f"{where} can import torch; the edge box venv must hold the runtime only")
    smoke = ["-m", "edge_runtime.cli", "--help"] if smoke_cli else ["-c", "import edge_runtime.errors, deploy.installer"]
    _run([venv_py, "-I", *smoke], f"run coldpick from {where}")


def _swap(current: Path, incoming: Path, previous: Path) -> None:
    """Put `incoming` in place of `current`, which becomes `previous` (an older `previous` is dropped)."""
    if current.exists():
        if previous.exists():
            shutil.rmtree(previous)
        os.rename(current, previous)
    os.rename(incoming, current)


def relocate(venv: Path, final: str) -> None:
    """Rewrite the venv's own absolute paths (script shebangs, activate, pyvenv.cfg) to where it will live."""
    old, new = str(venv).encode(), final.encode()
    for path in [*sorted((venv / "bin").iterdir()), venv / "pyvenv.cfg"]:
        if path.is_symlink() or not path.is_file():
            continue
        data = path.read_bytes()
        if old in data:
            mode = path.stat().st_mode
            path.write_bytes(data.replace(old, new))
            path.chmod(mode)


# ---- planning -------------------------------------------------------------------------------------------


def _write_action(root: Path, rel: str, data: bytes, mode: int, note: str) -> Action:
    def apply():
        target = root / rel
        tmp = target.with_name(f".{target.name}.tmp")
        tmp.write_bytes(data)
        tmp.chmod(mode)
        os.replace(tmp, target)

    return Action("write", rel, note, apply)


def _file_state(root: Path, rel: str) -> tuple[bytes, int] | None:
    path = root / rel
    if path.is_symlink() or not path.is_file():
        return None
    return path.read_bytes(), path.stat().st_mode & 0o7777


def _read_manifest(root: Path) -> dict:
    path = root / MANIFEST
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DeployError(f"/{MANIFEST}: unreadable install manifest ({exc}); remove it and install again") from None


def plan_install(opts: Options, workdir: Path) -> list[Action]:
    """The actions that bring `opts.root` to the installed state (empty when it is there already)."""
    root = opts.root
    if opts.wheel is not None and not opts.wheel.is_file():
        raise DeployError(f"--wheel {opts.wheel}: no such file")
    # pip would only warn that it ignores the folder, then fail on the first dependency, folders made by then.
    if opts.find_links is not None and not opts.find_links.is_dir():
        raise DeployError(f"--find-links {opts.find_links}: no such folder (the wheelhouse of the runtime deps)")
    manifest = _read_manifest(root)
    actions: list[Action] = []
    files: dict[str, tuple[bytes, int]] = {dst: (shipped_file(src), 0o644) for src, dst in SHIPPED.items()
                                           if dst not in OPERATOR_FILES}
    if opts.venv and opts.wheel is None:
        check_wheel_python(opts.python or default_python())
    wheel = (opts.wheel or build_wheel(source_checkout(), workdir)) if opts.venv else opts.wheel
    template = config_template(runtime_default_toml(wheel)).encode()
    kept = {UDEV_RULE: shipped_file("70-coldpick.rules"), CONFIG: template}

    wanted_dirs = sorted({str(Path(rel).parent) for rel in [*files, *kept, MANIFEST]} | {PREFIX}
                         | ({str(Path(ENABLE_LINK).parent)} if opts.enable else set()))
    created = set(manifest.get("created_dirs", []))
    planned: set[str] = set()
    for rel in wanted_dirs:
        for part in map(str, [*reversed(Path(rel).parents[:-1]), Path(rel)]):
            if not (root / part).is_dir() and part not in planned:
                planned.add(part)
                created.add(part)
                actions.append(Action("mkdir", part, "", lambda p=root / part: p.mkdir(mode=0o755, exist_ok=True)))

    # The venv first: if the new one does not build or run, nothing else has changed yet.
    if opts.venv:
        actions += _plan_venv(opts, wheel)

    for rel, (data, mode) in files.items():
        state = _file_state(root, rel)
        if state != (data, mode):
            actions.append(_write_action(root, rel, data, mode, "new" if state is None else "changed"))

    installed_shas: dict[str, str] = {}
    offered_shas: dict[str, str] = {}
    for rel, data in kept.items():
        plan, installed_shas[rel], offered = _plan_operator_file(root, rel, data, manifest)
        actions += plan
        if offered:
            offered_shas[rel] = offered

    link = root / ENABLE_LINK
    if opts.enable:
        target = "/" + UNIT
        if not link.is_symlink() or os.readlink(link) != target:
            def make_link(link=link, target=target):
                if link.is_symlink() or link.exists():
                    link.unlink()
                link.symlink_to(target)
            actions.append(Action("symlink", ENABLE_LINK, f"-> {target}, starts at boot", make_link))
    elif link.is_symlink():
        actions.append(Action("remove", ENABLE_LINK, "--no-enable: not started at boot", link.unlink))

    new_manifest = {
        "created_dirs": sorted(created),
        "files": {**{rel: sha256(data) for rel, (data, _) in files.items()}, **installed_shas},
        "enabled": opts.enable,
        "venv": opts.venv,
    }
    if offered_shas:  # only then, so that a manifest from before this key compares equal
        new_manifest["offered"] = offered_shas
    if manifest != new_manifest:
        text = (json.dumps(new_manifest, indent=1, sort_keys=True) + "\n").encode()
        actions.append(_write_action(root, MANIFEST, text, 0o644, "what uninstall removes"))

    if actions and opts.hooks:
        actions += _hooks_after_install(root, touched={a.path for a in actions})
    return actions


def _plan_operator_file(root: Path, rel: str, data: bytes, manifest: dict) -> tuple[list[Action], str, str | None]:
    """(actions, sha256 installed in place, sha256 offered beside) for a file the operator may have edited.

    Written when absent, upgraded when untouched since the last install, and never overwritten once edited:
    the manifest's sha256 of what was last written tells an edit from an older version. A changed version
    goes beside the edited file as <name>.new, once (the manifest's "offered" remembers it, so a .new the
    operator has merged and removed does not come back).
    """
    want = sha256(data)
    installed = manifest.get("files", {}).get(rel)
    offered = manifest.get("offered", {}).get(rel)
    current = _file_state(root, rel)
    if current is None:
        return [_write_action(root, rel, data, 0o644, "new")], want, None
    if current[0] == data:
        return [], want, None
    if installed == sha256(current[0]):
        return [_write_action(root, rel, data, 0o644, "new version; the file had no local edits")], want, None
    # Edited since the last install (or found without a manifest): the operator's file stays.
    if want == installed and want != offered:
        return [], installed, None  # an edit alone is the operator's business
    beside = _file_state(root, rel + NEW_SUFFIX)
    if want == offered or (beside is not None and beside[0] == data):
        return [], installed or want, want
    note = f"/{rel} has local edits and is kept; merge this new version by hand, then remove it"
    return [_write_action(root, rel + NEW_SUFFIX, data, 0o644, note)], installed or want, want


def _plan_venv(opts: Options, wheel: Path) -> list[Action]:
    stamp = {
        "wheel": wheel.name,
        "wheel_content_sha256": wheel_digest(wheel),
        "python": opts.python or default_python(),
        "deps": "none (--no-deps)" if opts.no_deps else (f"wheelhouse {opts.find_links}" if opts.find_links else "index"),
    }
    existing = _stamp(opts.root / VENV) or None
    if existing == stamp:
        return []
    note = f"python {stamp['python']}, {wheel.name}, runtime deps from {stamp['deps']}; never torch"
    if existing is not None:
        note += f"; built beside, then swapped in, the old one kept as /{VENV_PREV}"
    return [Action("venv", VENV, note, lambda: make_venv(opts.root, opts, wheel, stamp))]


def _hooks_after_install(root: Path, touched: set[str]) -> list[Action]:
    def run(argv: list[str], what: str) -> Action:
        return Action("run", argv[0].lstrip("/"), " ".join(argv), lambda: _run(argv, what))

    if root != Path("/"):
        # An image: create the user in its /etc/passwd now, so the first boot needs nothing else.
        if (root / "etc/passwd").is_file() and SYSUSERS in touched:
            return [run(["systemd-sysusers", f"--root={root}", str(root / SYSUSERS)], "create the coldpick user")]
        return []
    hooks = [
        run(["systemd-sysusers", "/" + SYSUSERS], "create the coldpick user"),
        run(["systemd-tmpfiles", "--create", "/" + TMPFILES], "create the state and logs folders"),
        run(["udevadm", "control", "--reload-rules"], "reload the udev rules"),
        run(["udevadm", "trigger", "--action=add", "--subsystem-match=tty", "--subsystem-match=video4linux"],
            "apply the udev rules to plugged-in devices"),
        run(["systemctl", "daemon-reload"], "reload systemd"),
        run(["systemctl", "try-restart", "coldpick.service"], "restart a running coldpick"),
    ]
    return hooks


def plan_uninstall(opts: Options) -> list[Action]:
    """The actions that remove everything install put under `opts.root` (empty when nothing is there)."""
    root = opts.root
    manifest = _read_manifest(root)
    actions: list[Action] = []
    if root == Path("/") and opts.hooks and (root / UNIT).exists():
        actions.append(Action("run", "usr/bin/systemctl", "systemctl stop coldpick.service",
                              lambda: _run(["systemctl", "stop", "coldpick.service"], "stop coldpick")))
    for rel in [ENABLE_LINK, UNIT, UDEV_RULE, UDEV_RULE + NEW_SUFFIX, SYSUSERS, TMPFILES]:
        path = root / rel
        if path.is_symlink() or path.exists():
            actions.append(Action("remove", rel, "", path.unlink))
    trees = [t for t in OWNED_TREES if not (opts.keep_data and t in DATA_TREES)]
    for rel in trees:
        path = root / rel
        if path.is_symlink():
            actions.append(Action("remove", rel, "", path.unlink))
        elif path.exists():
            actions.append(Action("remove", rel, "the whole folder", lambda p=path: shutil.rmtree(p)))
    # Folders the first install had to make, deepest first, only if nothing else has moved in since.
    for rel in sorted(manifest.get("created_dirs", []), key=lambda r: (-r.count("/"), r)):
        if any(rel == t or rel.startswith(t + "/") for t in OWNED_TREES):
            continue
        if (root / rel).is_dir():
            actions.append(Action("rmdir", rel, "if empty", lambda p=root / rel: _rmdir_if_empty(p)))
    if actions and root == Path("/") and opts.hooks:
        actions.append(Action("run", "usr/bin/systemctl", "systemctl daemon-reload",
                              lambda: _run(["systemctl", "daemon-reload"], "reload systemd")))
        actions.append(Action("run", "usr/bin/udevadm", "udevadm control --reload-rules",
                              lambda: _run(["udevadm", "control", "--reload-rules"], "reload the udev rules")))
    return actions


def plan_rollback(opts: Options) -> list[Action]:
    """Swap the venv the last upgrade replaced back in (and the upgrade out, so a second rollback redoes it)."""
    root = opts.root
    current, previous = root / VENV, root / VENV_PREV
    if not (previous / "bin" / "python").exists():
        raise DeployError(f"/{VENV_PREV}: no previous venv to roll back to (an upgrade keeps the one it replaces)")
    if not current.is_dir():
        raise DeployError(f"/{VENV}: no installed venv; run `coldpick deploy install` instead")

    def swap_back() -> None:
        _check_venv(previous, f"the previous venv /{VENV_PREV}", smoke_cli=_stamp(previous).get("deps") != "none (--no-deps)")
        staging = root / VENV_NEW
        if staging.exists():
            shutil.rmtree(staging)
        os.rename(current, staging)
        os.rename(previous, current)
        os.rename(staging, previous)

    note = f"{_stamp(previous).get('wheel', '?')} back in, {_stamp(current).get('wheel', '?')} kept as /{VENV_PREV}"
    actions = [Action("swap", VENV, note, swap_back)]
    if root == Path("/") and opts.hooks:
        actions.append(Action("run", "usr/bin/systemctl", "systemctl try-restart coldpick.service",
                              lambda: _run(["systemctl", "try-restart", "coldpick.service"], "restart coldpick")))
    return actions


def _stamp(venv: Path) -> dict:
    try:
        return json.loads((venv / STAMP_NAME).read_text())
    except (OSError, ValueError):
        return {}


REINSTALL = "`coldpick deploy install` puts it back"


def verify(opts: Options, echo: Callable[[str], None] = print) -> list[str]:
    """Check an installed root: files against the manifest's sha256s, the boot symlink, the config (parsed
    and range-checked), and the venv (no torch, coldpick starts, every file as pip's RECORD hashed it).
    Prints what it checks; returns the problems found, each saying what mends it (empty: as installed).
    An edited config or udev rule is reported, not a problem: the operator is meant to edit those."""
    opts = _checked(opts)
    root = opts.root
    manifest = _read_manifest(root)
    if not manifest:
        raise DeployError(f"nothing installed under {root}: no /{MANIFEST}")
    problems: list[str] = []
    for rel, digest in sorted(manifest.get("files", {}).items()):
        path = root / rel
        if not path.is_file():
            problems.append(f"missing /{rel}: {REINSTALL}")
        elif sha256(path.read_bytes()) == digest:
            echo(f"ok        /{rel}")
        elif rel in OPERATOR_FILES:
            echo(f"edited    /{rel}  (local edits, which install keeps)")
        else:
            problems.append(f"changed /{rel}: sha256 differs from the installed file; {REINSTALL}")
        if rel in OPERATOR_FILES and (root / (rel + NEW_SUFFIX)).is_file():
            echo(f"new       /{rel}{NEW_SUFFIX}  (a newer version from an install: merge it into /{rel} by hand, "
                 "then remove it)")
    problems += _config_problems(root / CONFIG)
    if manifest.get("enabled"):
        link = root / ENABLE_LINK
        if not link.is_symlink() or os.readlink(link) != "/" + UNIT:
            problems.append(f"/{ENABLE_LINK} is not a symlink to /{UNIT}: the service will not start at boot; "
                            f"{REINSTALL}")
    venv = root / VENV
    if not venv.exists():
        # Also after `install --no-venv`: the unit runs /opt/coldpick/venv/bin/coldpick, so it cannot start.
        problems.append(f"missing /{VENV}, which the unit runs coldpick from: `coldpick deploy install` "
                        "(without --no-venv) builds it")
    else:
        problems += _venv_problems(root, venv, echo)
    for problem in problems:
        echo(f"PROBLEM   {problem}")
    return problems


def _venv_problems(root: Path, venv: Path, echo: Callable[[str], None]) -> list[str]:
    """What is wrong with the installed venv, the last problem saying how to mend it.

    install rebuilds the venv only when what it is built from changes, not when its files do, so a
    damaged venv has to go first.
    """
    mend = f"; the venv is damaged: remove /{VENV}, then `coldpick deploy install` builds it afresh (/{VENV_PREV} stays)"
    if not (venv / "bin" / "python").exists():
        return [f"missing /{VENV}/bin/python" + mend]
    damaged = []
    try:
        _check_venv(venv, f"/{VENV}", smoke_cli=_stamp(venv).get("deps") != "none (--no-deps)")
    except DeployError as exc:
        damaged.append(str(exc))
    files, bad = _record_problems(root, venv)
    echo(f"ok        /{VENV}  ({files} files checked against pip's RECORDs, {len(bad)} wrong)")
    damaged += bad
    return [*damaged[:-1], damaged[-1] + mend] if damaged else []


def _config_problems(path: Path) -> list[str]:
    """The config as the service would load it: a bad value is the operator's to fix (install keeps the file)."""
    from edge_runtime.config import load_config
    from edge_runtime.errors import ConfigError

    if not path.is_file():
        return []  # reported as missing above
    try:
        load_config(path)
    except ConfigError as exc:
        detail = str(exc).removeprefix(f"config {path}: ")
        key = re.search(r"\[[A-Za-z0-9_.-]+\] [A-Za-z0-9_-]+", detail)
        what = f"{key.group(0)} in /{CONFIG}" if key else f"/{CONFIG}"
        return [f"/{CONFIG}: {detail}: the service would stop with exit 78 (EX_CONFIG), and install never "
                f"overwrites this file: fix {what}"]
    return []


def _record_problems(root: Path, venv: Path) -> tuple[int, list[str]]:
    """(files checked, problems): every file pip recorded in site-packages, hashed again."""
    checked, problems = 0, []
    for record in sorted(venv.glob("lib/python*/site-packages/*.dist-info/RECORD")):
        site = record.parent.parent
        for row in csv.reader(record.read_text().splitlines()):
            if len(row) < 2 or not row[1] or row[0].startswith(".."):
                continue  # RECORD itself, or a script in bin/ (its shebang is rewritten for the box)
            algo, _, want = row[1].partition("=")
            path = site / row[0]
            checked += 1
            if not path.is_file():
                problems.append(f"missing /{path.relative_to(root)}")
                continue
            got = base64.urlsafe_b64encode(hashlib.new(algo, path.read_bytes()).digest()).rstrip(b"=").decode()
            if got != want:
                problems.append(f"changed /{path.relative_to(root)}: {algo} differs from pip's RECORD")
    return checked, problems


def _rmdir_if_empty(path: Path) -> None:
    try:
        path.rmdir()
    except OSError as exc:
        if exc.errno not in (39, 17):  # ENOTEMPTY, EEXIST: someone else's files live there; keep it
            raise


def run_plan(actions: list[Action], dry_run: bool, echo: Callable[[str], None]) -> None:
    """Print each action and, unless dry_run, apply it; a failing step raises DeployError naming it."""
    for action in actions:
        echo(("would " if dry_run else "") + str(action))
        if dry_run:
            continue
        try:
            action.apply()
        except OSError as exc:
            raise DeployError(f"{action.verb} /{action.path}: {exc.strerror or exc}") from None


def install(opts: Options, echo: Callable[[str], None] = print) -> list[Action]:
    """Plan and (unless dry_run) apply an install; returns the plan."""
    opts = _checked(opts)
    with tempfile.TemporaryDirectory(prefix="coldpick-deploy-") as workdir:
        actions = plan_install(opts, Path(workdir))
        run_plan(actions, opts.dry_run, echo)
    return actions


def rollback(opts: Options, echo: Callable[[str], None] = print) -> list[Action]:
    """Plan and (unless dry_run) apply a rollback to the previous venv; returns the plan."""
    opts = _checked(opts)
    actions = plan_rollback(opts)
    run_plan(actions, opts.dry_run, echo)
    return actions


def uninstall(opts: Options, echo: Callable[[str], None] = print) -> list[Action]:
    """Plan and (unless dry_run) apply an uninstall; returns the plan."""
    opts = _checked(opts)
    actions = plan_uninstall(opts)
    run_plan(actions, opts.dry_run, echo)
    return actions


def _checked(opts: Options) -> Options:
    """`opts` with its root resolved, or DeployError if it is relative or not a folder.

    Resolved because the plan tells the live box from an image by `root == Path("/")`: `/tmp/..` or a
    symlink to / would otherwise pass for an image while its etc/ is the live /etc.
    """
    if not opts.root.is_absolute():
        raise DeployError(f"--root {opts.root}: must be an absolute path")
    if not opts.root.is_dir():
        raise DeployError(f"--root {opts.root}: no such folder")
    return replace(opts, root=opts.root.resolve())
