"""The installer against real temporary roots: layout, idempotency, dry-run, config edits, uninstall."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from deploy import installer
from deploy.errors import DeployError
from deploy.installer import CONFIG, ENABLE_LINK, MANIFEST, UNIT, VENV, Options, install, uninstall

ROOT = Path(__file__).resolve().parents[2]


def snapshot(root: Path) -> dict[str, tuple]:
    """Every path under root with its type, mode, mtime and content hash (or link target)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            st = path.lstat()
            rel = str(path.relative_to(root))
            if path.is_symlink():
                out[rel] = ("link", os.readlink(path))
            elif path.is_dir():
                out[rel] = ("dir", st.st_mode, st.st_mtime_ns)
            else:
                out[rel] = ("file", st.st_mode, st.st_mtime_ns, hashlib.sha256(path.read_bytes()).hexdigest())
    return out


def quiet(_line: str) -> None:
    pass


def test_install_twice_changes_nothing_and_uninstall_leaves_nothing(wheel, tmp_path):
    opts = Options(root=tmp_path, venv=False, wheel=wheel)
    first = install(opts, echo=quiet)
    assert first
    installed = snapshot(tmp_path)
    for rel in [CONFIG, UNIT, ENABLE_LINK, MANIFEST, installer.UDEV_RULE, installer.SYSUSERS, installer.TMPFILES]:
        assert rel in installed, rel
    assert os.readlink(tmp_path / ENABLE_LINK) == "/" + UNIT
    assert install(opts, echo=quiet) == []
    assert snapshot(tmp_path) == installed
    assert uninstall(opts, echo=quiet)
    assert list(tmp_path.iterdir()) == []
    assert uninstall(opts, echo=quiet) == []


def test_dry_run_changes_nothing_and_shows_the_plan(wheel, tmp_path):
    lines: list[str] = []
    plan = install(Options(root=tmp_path, venv=False, dry_run=True, wheel=wheel), echo=lines.append)
    assert list(tmp_path.iterdir()) == []
    assert any(line.startswith("would write") and CONFIG in line for line in lines)
    assert len(lines) == len(plan)
    install(Options(root=tmp_path, venv=False, wheel=wheel), echo=quiet)
    before = snapshot(tmp_path)
    lines.clear()
    uninstall(Options(root=tmp_path, dry_run=True), echo=lines.append)
    assert snapshot(tmp_path) == before
    assert any(line.startswith("would remove") and "/opt/coldpick" in line for line in lines)


def test_uninstall_keeps_folders_that_held_other_files(wheel, tmp_path):
    other_rule = tmp_path / "etc/udev/rules.d/50-other.rules"
    other_rule.parent.mkdir(parents=True)
    other_rule.write_text('SUBSYSTEM=="tty", MODE="0660"\n')
    install(Options(root=tmp_path, venv=False, wheel=wheel), echo=quiet)
    # What systemd makes at the first start (StateDirectory=, LogsDirectory=): uninstall removes it too.
    for rel in ["var/lib/coldpick/counters.json", "var/log/coldpick/fault-0001.log"]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x")
    uninstall(Options(root=tmp_path), echo=quiet)
    assert other_rule.read_text()
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    # var/lib and var/log were not made by install, so they stay (as on a real box); coldpick's own are gone.
    assert left == ["etc", "etc/udev", "etc/udev/rules.d", "etc/udev/rules.d/50-other.rules",
                    "var", "var/lib", "var/log"]


def test_uninstall_keep_data_keeps_config_and_state(wheel, tmp_path):
    install(Options(root=tmp_path, venv=False, wheel=wheel), echo=quiet)
    (tmp_path / "etc/coldpick/calibration.json").write_text("{}")
    (tmp_path / "var/lib/coldpick").mkdir(parents=True)
    uninstall(Options(root=tmp_path, keep_data=True), echo=quiet)
    assert (tmp_path / CONFIG).is_file() and (tmp_path / "etc/coldpick/calibration.json").is_file()
    assert (tmp_path / "var/lib/coldpick").is_dir()
    assert not (tmp_path / UNIT).exists() and not (tmp_path / "opt/coldpick").exists()


def test_edited_config_is_kept_and_a_changed_template_goes_beside_it(wheel, tmp_path, monkeypatch):
    opts = Options(root=tmp_path, venv=False, wheel=wheel)
    install(opts, echo=quiet)
    config = tmp_path / CONFIG
    edited = config.read_text().replace("threads = 2", "threads = 1")
    assert edited != config.read_text()
    config.write_text(edited)
    assert install(opts, echo=quiet) == []  # an edit alone is the user's business
    assert config.read_text() == edited

    original = installer.config_template
    monkeypatch.setattr(installer, "config_template", lambda text=None: original(text) + "# upgraded\n")
    plan = install(opts, echo=quiet)
    assert [a.path for a in plan if a.verb == "write"] == [CONFIG + ".new", MANIFEST] or \
        [a.path for a in plan if a.verb == "write"] == [CONFIG + ".new"]
    assert config.read_text() == edited
    assert (tmp_path / (CONFIG + ".new")).read_text().endswith("# upgraded\n")
    assert install(opts, echo=quiet) == []


def test_untouched_config_follows_a_changed_template(wheel, tmp_path, monkeypatch):
    opts = Options(root=tmp_path, venv=False, wheel=wheel)
    install(opts, echo=quiet)
    original = installer.config_template
    monkeypatch.setattr(installer, "config_template", lambda text=None: original(text) + "# upgraded\n")
    install(opts, echo=quiet)
    assert (tmp_path / CONFIG).read_text().endswith("# upgraded\n")
    assert not (tmp_path / (CONFIG + ".new")).exists()
    assert install(opts, echo=quiet) == []


def upgrade_shipped(monkeypatch, name: str, tail: bytes) -> None:
    """Make the installer ship deploy/`name` with `tail` appended, as a newer release would."""
    original = installer.shipped_file
    monkeypatch.setattr(installer, "shipped_file", lambda n: original(n) + (tail if n == name else b""))


def test_edited_udev_rule_is_kept_and_a_changed_rule_goes_beside_it(wheel, tmp_path, monkeypatch):
    opts = Options(root=tmp_path, venv=False, wheel=wheel)
    install(opts, echo=quiet)
    rule, beside = tmp_path / installer.UDEV_RULE, tmp_path / (installer.UDEV_RULE + ".new")
    edited = rule.read_text().replace('"0483"', '"1a86"')  # README step 1: the board's USB ids
    rule.write_text(edited)
    assert install(opts, echo=quiet) == []  # an edit alone is the operator's business
    assert rule.read_text() == edited

    upgrade_shipped(monkeypatch, "70-coldpick.rules", b"# v2\n")
    lines: list[str] = []
    plan = install(opts, echo=lines.append)
    assert [(a.verb, a.path) for a in plan] == [("write", installer.UDEV_RULE + ".new"), ("write", MANIFEST)]
    assert f"/{installer.UDEV_RULE} has local edits and is kept" in lines[0]
    assert rule.read_text() == edited and beside.read_text().endswith("# v2\n")
    assert install(opts, echo=quiet) == []
    beside.unlink()  # merged by hand: it does not come back
    assert install(opts, echo=quiet) == []

    upgrade_shipped(monkeypatch, "70-coldpick.rules", b"# v3\n")
    install(opts, echo=quiet)
    assert rule.read_text() == edited and beside.read_text().endswith("# v3\n")
    uninstall(opts, echo=quiet)
    assert list(tmp_path.iterdir()) == []  # the .new beside the rule goes too


def test_untouched_udev_rule_follows_a_changed_version(wheel, tmp_path, monkeypatch):
    opts = Options(root=tmp_path, venv=False, wheel=wheel)
    install(opts, echo=quiet)
    upgrade_shipped(monkeypatch, "70-coldpick.rules", b"# v2\n")
    plan = install(opts, echo=quiet)
    assert [(a.verb, a.path, a.note) for a in plan][0] == (
        "write", installer.UDEV_RULE, "new version; the file had no local edits")
    assert (tmp_path / installer.UDEV_RULE).read_text().endswith("# v2\n")
    assert not (tmp_path / (installer.UDEV_RULE + ".new")).exists()
    assert install(opts, echo=quiet) == []


def test_a_rule_found_without_a_manifest_is_kept(wheel, tmp_path):
    rule = tmp_path / installer.UDEV_RULE
    rule.parent.mkdir(parents=True)
    rule.write_text('SUBSYSTEM=="tty", ATTRS{idVendor}=="1a86", SYMLINK+="coldpick-mcu"\n')  # set up by hand
    opts = Options(root=tmp_path, venv=False, wheel=wheel)
    install(opts, echo=quiet)
    assert "1a86" in rule.read_text()
    assert (tmp_path / (installer.UDEV_RULE + ".new")).read_bytes() == installer.shipped_file("70-coldpick.rules")
    assert install(opts, echo=quiet) == []


def test_config_template_is_the_runtime_default_with_the_box_devices():
    from edge_runtime.config import load_config

    text = installer.config_template()
    import tomllib

    parsed = tomllib.loads(text)
    assert parsed["source"]["url"] == "zed:/dev/coldpick-cam"
    assert parsed["link"]["url"] == "serial:///dev/coldpick-mcu?baud=921600"
    assert parsed["stereo"]["calibration"] == "/etc/coldpick/calibration.json"
    default = tomllib.loads((ROOT / "edge_runtime/default.toml").read_text())
    assert parsed["model"] == default["model"] and parsed["planner"] == default["planner"]


def test_config_template_is_accepted_by_the_runtime_loader(tmp_path):
    from edge_runtime.config import load_config

    path = tmp_path / "coldpick.toml"
    path.write_text(installer.config_template())
    config = load_config(path)
    assert config.link.url == "serial:///dev/coldpick-mcu?baud=921600"


def test_template_refuses_a_default_toml_without_the_keys(monkeypatch):
    monkeypatch.setitem(installer.BOX_CONFIG, ("source", "no_such_key"), "x")
    with pytest.raises(DeployError, match=r"\[source\] no_such_key"):
        installer.config_template()


def test_image_root_gets_the_user_created_in_its_passwd(wheel, tmp_path):
    if shutil.which("systemd-sysusers") is None:
        pytest.skip("systemd-sysusers is not installed")
    etc = tmp_path / "etc"
    etc.mkdir()
    for name in ["passwd", "group", "shadow", "gshadow"]:
        if Path("/etc", name).is_file():
            shutil.copy2(Path("/etc", name), etc / name)
    opts = Options(root=tmp_path, venv=False, wheel=wheel)
    install(opts, echo=quiet)
    user = [line for line in (etc / "passwd").read_text().splitlines() if line.startswith("coldpick:")]
    assert len(user) == 1 and user[0].endswith(":/var/lib/coldpick:/usr/sbin/nologin")
    assert install(opts, echo=quiet) == []
    if shutil.which("systemd-tmpfiles") and os.geteuid() == 0:
        # The tmpfiles entry against the image: the state and logs folders, owned by the new user.
        subprocess.run(["systemd-tmpfiles", f"--root={tmp_path}", "--create",
                        str(tmp_path / installer.TMPFILES)], check=True, capture_output=True)
        uid = int(user[0].split(":")[2])
        for rel in ["var/lib/coldpick", "var/log/coldpick"]:
            st = (tmp_path / rel).stat()
            assert (st.st_uid, st.st_mode & 0o777) == (uid, 0o750), rel
        uninstall(opts, echo=quiet)
        assert not (tmp_path / "var/lib/coldpick").exists() and not (tmp_path / "var/log/coldpick").exists()


def test_cli_refuses_a_relative_root_in_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "deploy", "install", "--root", "relative/dir"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "coldpick deploy: error: --root relative/dir: must be an absolute path"


def test_a_root_with_dot_dot_is_resolved_before_live_or_image_is_decided(wheel, tmp_path):
    # <tmp>/a/.. is <tmp>; the same code path would take /tmp/.. for the live / (never tried here).
    (tmp_path / "a").mkdir()
    (tmp_path / "etc").mkdir()
    (tmp_path / "etc/passwd").write_text("root:x:0:0:root:/root:/bin/sh\n")
    lines: list[str] = []
    plan = install(Options(root=tmp_path / "a" / "..", venv=False, wheel=wheel, dry_run=True), echo=lines.append)
    hooks = [a.note for a in plan if a.verb == "run"]
    assert hooks == [f"systemd-sysusers --root={tmp_path} {tmp_path}/etc/sysusers.d/coldpick.conf"]
    assert installer._checked(Options(root=tmp_path / "a" / "..")).root == tmp_path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "etc"]  # a dry run


def test_cli_refuses_a_missing_wheelhouse_before_doing_anything(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "deploy", "install", "--root", str(tmp_path),
                           "--find-links", str(tmp_path / "nonexist")], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip() == (f"coldpick deploy: error: --find-links {tmp_path}/nonexist: no such folder "
                                   "(the wheelhouse of the runtime deps)")
    assert list(tmp_path.iterdir()) == []


def test_cli_dry_run_prints_the_plan(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "deploy", "install", "--root", str(tmp_path),
                           "--no-venv", "--dry-run"], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "would write     /etc/systemd/system/coldpick.service  (new)" in proc.stdout
    assert proc.stdout.strip().endswith(f"planned under {tmp_path}")
    assert list(tmp_path.iterdir()) == []


# ---- with a real venv (the venv_root fixture, conftest.py; the full one is the slow test) ----


def test_venv_is_installed_for_its_final_path_and_holds_no_torch(venv_root):
    venv = venv_root / VENV
    shebang = (venv / "bin/coldpick").read_text().splitlines()[0]
    assert shebang == "#!/opt/coldpick/venv/bin/python"
    for path in [*(venv / "bin").iterdir(), venv / "pyvenv.cfg"]:
        if path.is_file() and not path.is_symlink():
            assert str(venv_root).encode() not in path.read_bytes(), path
    pyc = next((venv / "lib").rglob("edge_runtime/__pycache__/cli.*.pyc"))
    assert b"/opt/coldpick/venv/lib/" in pyc.read_bytes() and str(venv_root).encode() not in pyc.read_bytes()
    py = str(venv / "bin/python")
    out = subprocess.run([py, "-I", "-c", "import importlib.util as u, edge_runtime; print(u.find_spec('torch'), edge_runtime.__file__)"],
                         capture_output=True, text=True, check=True, cwd=venv_root).stdout.split()
    assert out[0] == "None"
    assert out[1].startswith(str(venv))  # its own copy, not the checkout
    errors = subprocess.run([py, "-I", "-c", "import edge_runtime.errors as e; print(e.EX_CONFIG)"],
                            capture_output=True, text=True, check=True)
    assert errors.stdout.strip() == "78"


def test_venv_install_twice_changes_nothing(venv_root, venv_opts):
    before = snapshot(venv_root)
    assert install(Options(root=venv_root, **venv_opts), echo=quiet) == []
    assert snapshot(venv_root) == before


def test_another_interpreter_or_wheel_rebuilds_the_venv(tmp_path, venv_root, venv_opts):
    stamp = json.loads((venv_root / installer.VENV_STAMP).read_text())
    assert stamp["deps"] == "none (--no-deps)"
    plan = installer.plan_install(Options(root=venv_root, **{**venv_opts, "python": "/usr/bin/python3-other"}), tmp_path)
    assert [a.verb for a in plan] == ["venv"]
    other = tmp_path / venv_opts["wheel"].name
    with zipfile.ZipFile(venv_opts["wheel"]) as src, zipfile.ZipFile(other, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item) + (b"\n" if item.filename.endswith("edge_runtime/__init__.py") else b""))
    plan = installer.plan_install(Options(root=venv_root, **{**venv_opts, "wheel": other}), tmp_path)
    assert [a.verb for a in plan] == ["venv"]


@pytest.mark.slow
def test_full_venv_runs_the_runtime(wheel, tmp_path):
    """The real path: runtime deps from the package index (or pip's cache); a few hundred MB, ~15-60 s."""
    install(Options(root=tmp_path, wheel=wheel), echo=quiet)
    py = str(tmp_path / VENV / "bin/python")
    code = "import numpy, cv2, onnxruntime, serial, importlib.util as u; assert u.find_spec('torch') is None"
    subprocess.run([py, "-c", code], check=True, cwd=tmp_path)
    subprocess.run([py, "-m", "edge_runtime.cli", "--help"], check=True, capture_output=True, cwd=tmp_path)
    assert install(Options(root=tmp_path, wheel=wheel), echo=quiet) == []
    uninstall(Options(root=tmp_path), echo=quiet)
    assert list(tmp_path.iterdir()) == []


def test_live_root_plan_ends_with_the_system_hooks(wheel, tmp_path):
    """On / the plan (only planned here, never applied) creates the user, reloads udev and systemd, restarts."""
    if (Path("/") / UNIT).exists():
        pytest.skip("coldpick is installed on this machine")
    plan = installer.plan_install(Options(root=Path("/"), venv=False, wheel=wheel), tmp_path)
    hooks = [a.note for a in plan if a.verb == "run"]
    assert hooks == [
        "systemd-sysusers /etc/sysusers.d/coldpick.conf",
        "systemd-tmpfiles --create /etc/tmpfiles.d/coldpick.conf",
        "udevadm control --reload-rules",
        "udevadm trigger --action=add --subsystem-match=tty --subsystem-match=video4linux",
        "systemctl daemon-reload",
        "systemctl try-restart coldpick.service",
    ]
    assert not (Path("/") / UNIT).exists()
    assert installer.plan_uninstall(Options(root=Path("/"))) == []


def test_no_enable_removes_the_boot_symlink(wheel, tmp_path):
    install(Options(root=tmp_path, venv=False, wheel=wheel), echo=quiet)
    plan = install(Options(root=tmp_path, venv=False, wheel=wheel, enable=False), echo=quiet)
    assert [(a.verb, a.path) for a in plan][0] == ("remove", ENABLE_LINK)
    assert not (tmp_path / ENABLE_LINK).is_symlink()
    assert install(Options(root=tmp_path, venv=False, wheel=wheel, enable=False), echo=quiet) == []


# ---- upgrades, rollback and verification ----


def rewrite_wheel(src: Path, dst: Path, member: str, change) -> Path:
    """A copy of the wheel `src` with one member's bytes passed through `change`."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item)
            zout.writestr(item, change(data) if item.filename == member else data)
    return dst


def built_from(root: Path, rel: str) -> str:
    return json.loads((root / rel / installer.STAMP_NAME).read_text())["wheel_content_sha256"]


def test_upgrade_swaps_in_a_checked_venv_and_rollback_swaps_back(tmp_path, venv_opts):
    root = tmp_path / "box"
    root.mkdir()
    old = venv_opts["wheel"]
    new = rewrite_wheel(old, tmp_path / old.name, "edge_runtime/__init__.py", lambda b: b + b"\n# v2\n")
    install(Options(root=root, **venv_opts), echo=quiet)
    lines: list[str] = []
    plan = install(Options(root=root, **{**venv_opts, "wheel": new}), echo=lines.append)
    assert [a.verb for a in plan] == ["venv"] and "old one kept as /opt/coldpick/venv.prev" in lines[0]
    assert built_from(root, VENV) == installer.wheel_digest(new)
    assert built_from(root, installer.VENV_PREV) == installer.wheel_digest(old)
    assert not (root / installer.VENV_NEW).exists()
    assert b"# v2" in next((root / VENV).rglob("edge_runtime/__init__.py")).read_bytes()

    assert [a.verb for a in installer.rollback(Options(root=root), echo=quiet)] == ["swap"]
    assert built_from(root, VENV) == installer.wheel_digest(old)
    assert built_from(root, installer.VENV_PREV) == installer.wheel_digest(new)
    shebang = (root / VENV / "bin/coldpick").read_text().splitlines()[0]
    assert shebang == "#!/opt/coldpick/venv/bin/python"  # the swapped-back venv still names its final path
    subprocess.run([str(root / VENV / "bin/python"), "-I", "-c", "import edge_runtime.errors"], check=True)
    installer.rollback(Options(root=root), echo=quiet)  # and forward again
    assert built_from(root, VENV) == installer.wheel_digest(new)
    assert install(Options(root=root, **{**venv_opts, "wheel": new}), echo=quiet) == []
    uninstall(Options(root=root), echo=quiet)
    assert list(root.iterdir()) == []


def test_install_from_the_checkout_twice_does_nothing_and_keeps_venv_prev(tmp_path, venv_opts, monkeypatch):
    """Each run builds the wheel afresh (the kernels too); an unchanged checkout must not rebuild the venv,
    or venv.prev would end up holding a copy of the current one. ~15 s: two venv builds, two wheel builds."""
    src = tmp_path / "checkout"
    installer.copy_packaged_files(installer.source_checkout(), src)  # frozen: other writers edit the checkout
    monkeypatch.setattr(installer, "source_checkout", lambda: src)
    root = tmp_path / "box"
    root.mkdir()
    old = rewrite_wheel(venv_opts["wheel"], tmp_path / venv_opts["wheel"].name, "edge_runtime/__init__.py",
                        lambda b: b + b"\n# the release before\n")
    install(Options(root=root, **{**venv_opts, "wheel": old}), echo=quiet)
    opts = Options(root=root, no_deps=True, python=sys.executable)  # no --wheel: built from the checkout
    assert [a.verb for a in install(opts, echo=quiet)] == ["venv"]
    assert built_from(root, installer.VENV_PREV) == installer.wheel_digest(old)
    before = snapshot(root)
    assert install(opts, echo=quiet) == []
    assert snapshot(root) == before
    assert built_from(root, installer.VENV_PREV) == installer.wheel_digest(old)


def test_the_wheel_builds_to_the_same_bytes_from_an_unchanged_checkout(tmp_path):
    src = tmp_path / "checkout"
    installer.copy_packaged_files(installer.source_checkout(), src)
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    a, b = installer.build_wheel(src, tmp_path / "a"), installer.build_wheel(src, tmp_path / "b")
    assert installer.wheel_digest(a) == installer.wheel_digest(b)
    assert a.read_bytes() == b.read_bytes()  # the zip's timestamps too (SOURCE_DATE_EPOCH)
    assert str(tmp_path).encode() not in a.read_bytes()  # no build folder in the kernels' debug info
    (src / "edge_runtime/_fastpath.c").write_text((src / "edge_runtime/_fastpath.c").read_text() + "\n/* v2 */\n")
    (tmp_path / "c").mkdir()
    assert installer.wheel_digest(installer.build_wheel(src, tmp_path / "c")) != installer.wheel_digest(a)


def test_a_failed_upgrade_leaves_the_installed_venv_alone(tmp_path, venv_root, venv_opts):
    root = tmp_path / "box"
    shutil.copytree(venv_root / "opt", root / "opt", symlinks=True)
    shutil.copytree(venv_root / "etc", root / "etc", symlinks=True)
    before = snapshot(root)
    broken = rewrite_wheel(venv_opts["wheel"], tmp_path / venv_opts["wheel"].name, "edge_runtime/errors.py",
                           lambda b: b"raise SystemExit('this release is broken')\n" + b)
    with pytest.raises(DeployError, match="cannot run coldpick from the new venv /opt/coldpick/venv.new"):
        install(Options(root=root, **{**venv_opts, "wheel": broken}), echo=quiet)
    after = snapshot(root)
    assert not (root / installer.VENV_NEW).exists(), "the failed build was left behind"
    after.pop("opt/coldpick"), before.pop("opt/coldpick")  # its mtime: the build came and went
    assert after == before
    assert installer.verify(Options(root=root), echo=quiet) == []
    with pytest.raises(DeployError, match="no previous venv to roll back to"):
        installer.rollback(Options(root=root), echo=quiet)


def test_verify_passes_on_an_install_and_names_each_damage(tmp_path, venv_root):
    lines: list[str] = []
    assert installer.verify(Options(root=venv_root), echo=lines.append) == []
    assert any("files checked against pip's RECORDs, 0 wrong" in line for line in lines)
    root = tmp_path / "box"
    shutil.copytree(venv_root / "opt", root / "opt", symlinks=True)
    shutil.copytree(venv_root / "etc", root / "etc", symlinks=True)
    (root / UNIT).write_text((root / UNIT).read_text().replace("ProtectHome=yes", "ProtectHome=no"))
    (root / installer.UDEV_RULE).unlink()
    (root / ENABLE_LINK).unlink()
    config = root / CONFIG
    config.write_text(config.read_text().replace("threads = 2", "threads = 0"))
    cli = next((root / VENV).rglob("site-packages/edge_runtime/cli.py"))
    cli.write_bytes(cli.read_bytes() + b"\n")
    problems = installer.verify(Options(root=root), echo=quiet)
    assert problems[:2] == [f"changed /{UNIT}: sha256 differs from the installed file; {installer.REINSTALL}",
                            f"missing /{installer.UDEV_RULE}: {installer.REINSTALL}"]
    assert "[model] threads" in problems[2] and "exit 78" in problems[2]
    assert problems[3].startswith(f"/{ENABLE_LINK} is not a symlink")
    assert problems[4] == (f"changed /{cli.relative_to(root)}: sha256 differs from pip's RECORD; the venv is damaged: "
                           f"remove /{VENV}, then `coldpick deploy install` builds it afresh (/{installer.VENV_PREV} stays)")
    assert len(problems) == 5


def test_verify_reports_operator_edits_and_gives_the_config_its_own_hint(tmp_path, venv_root):
    root = tmp_path / "box"
    shutil.copytree(venv_root / "opt", root / "opt", symlinks=True)
    shutil.copytree(venv_root / "etc", root / "etc", symlinks=True)
    rule = root / installer.UDEV_RULE
    rule.write_text(rule.read_text().replace('"0483"', '"1a86"'))  # README step 1
    (root / (installer.UDEV_RULE + ".new")).write_text("# a newer rule\n")
    lines: list[str] = []
    assert installer.verify(Options(root=root), echo=lines.append) == []
    assert f"edited    /{installer.UDEV_RULE}  (local edits, which install keeps)" in lines
    assert any(line.startswith(f"new       /{installer.UDEV_RULE}.new  (") and "merge it" in line for line in lines)

    config = root / CONFIG
    config.write_text(config.read_text().replace("threads = 2", "threads = 0"))
    problems = installer.verify(Options(root=root), echo=quiet)
    assert problems == [f"/{CONFIG}: [model] threads: expected an integer in 1..64, got 0: the service would stop "
                        "with exit 78 (EX_CONFIG), and install never overwrites this file: "
                        f"fix [model] threads in /{CONFIG}"]


def test_verify_after_no_venv_reports_the_venv_the_unit_needs(wheel, tmp_path):
    install(Options(root=tmp_path, venv=False, wheel=wheel), echo=quiet)
    assert installer.verify(Options(root=tmp_path), echo=quiet) == [
        f"missing /{VENV}, which the unit runs coldpick from: `coldpick deploy install` (without --no-venv) builds it"]


def test_cli_verify_and_rollback_fail_in_one_line(tmp_path, venv_root):
    def deploy(*args, root=tmp_path):
        return subprocess.run([sys.executable, "-m", "edge_runtime.cli", "deploy", *args, "--root", str(root)],
                              capture_output=True, text=True, cwd=ROOT)

    proc = deploy("verify")
    assert proc.returncode == 2 and proc.stderr.strip() == (
        f"coldpick deploy: error: nothing installed under {tmp_path}: no /{MANIFEST}")
    proc = deploy("verify", root=venv_root)
    assert proc.returncode == 0 and proc.stdout.strip().endswith(f"verify: {venv_root} is as installed")
    assert deploy("install", "--no-venv").returncode == 0
    (tmp_path / UNIT).unlink()
    proc = deploy("verify")
    assert proc.returncode == 2 and f"PROBLEM   missing /{UNIT}: {installer.REINSTALL}" in proc.stdout
    assert f"PROBLEM   missing /{VENV}, which the unit runs" in proc.stdout
    assert proc.stderr.strip() == (f"coldpick deploy: error: verify: 2 problem(s) under {tmp_path}; "
                                   "each PROBLEM line says what mends it")
    proc = deploy("rollback")
    assert proc.returncode == 2 and "no previous venv to roll back to" in proc.stderr


def test_the_wheel_carries_the_compiled_kernels_and_no_stale_build(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
    built = [n for n in names if n.startswith("edge_runtime/_fastpath") and n.endswith(".so")]
    assert len(built) == 1, names  # setup.py came along, and the checkout's own .so did not
    assert "edge_runtime/_fastpath.c" in names  # the source beside it, as package data


def test_building_without_the_build_tools_names_them(tmp_path):
    bare = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(bare)], check=True)
    with pytest.raises(DeployError, match=r"setuptools >= 68 and wheel in .*bare/bin/python.*pip install"):
        installer.check_build_tools(str(bare / "bin" / "python"))
    installer.check_build_tools()  # the one running the tests has them


def test_a_venv_python_of_another_version_is_refused_before_building(tmp_path):
    other = tmp_path / "bin" / "python3.99"
    other.parent.mkdir()
    other.write_text("#!/bin/sh\necho 3.99\n")
    other.chmod(0o755)
    (tmp_path / "box").mkdir()
    with pytest.raises(DeployError, match=r"python3.99 is 3.99, but this installer runs on 3\.\d+"):
        install(Options(root=tmp_path / "box", python=str(other)), echo=lambda line: None)
    assert not any((tmp_path / "box").iterdir())  # refused before anything was built or laid out
    installer.check_wheel_python(sys.executable)  # the same version passes
