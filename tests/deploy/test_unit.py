"""The unit, udev rule, sysusers and tmpfiles entries: systemd's own checkers on an installed root, and cross-checks."""

from __future__ import annotations

import configparser
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

from deploy.installer import CONFIG, UDEV_RULE, UNIT, VENV, config_template, shipped_file
from edge_runtime.errors import EX_CONFIG

ROOT = Path(__file__).resolve().parents[2]
MAX_EXPOSURE = 2.0

needs_analyze = pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")


def unit_settings() -> dict[str, list[str]]:
    """The unit's settings as key -> values (a key may repeat, as systemd allows)."""
    parser = configparser.ConfigParser(strict=False, interpolation=None, delimiters=("=",),
                                       dict_type=_MultiDict, empty_lines_in_values=False)
    parser.optionxform = str
    parser.read_string(shipped_file("coldpick.service").decode())
    out: dict[str, list[str]] = {}
    for section in parser.sections():
        for key, value in parser.items(section):
            out.setdefault(key, []).extend(value.split("\n") if isinstance(value, str) else value)
    return out


class _MultiDict(dict):
    def __setitem__(self, key, value):
        if isinstance(value, list) and key in self:
            self[key].extend(value)
        else:
            super().__setitem__(key, value)


@needs_analyze
def test_systemd_analyze_verify_is_clean_on_the_installed_root(venv_root):
    proc = subprocess.run(["systemd-analyze", "verify", f"--root={venv_root}", "coldpick.service"],
                          capture_output=True, text=True)
    # verify exits 0 even for unknown keys or bad values ("..., ignoring."): any output is a finding.
    assert proc.returncode == 0 and proc.stdout == "" and proc.stderr == "", proc.stdout + proc.stderr


@needs_analyze
def test_verify_does_catch_a_broken_unit(venv_root):
    """The check above can fail: a copy of the unit with a typo, in the same root, is reported."""
    broken = venv_root / "etc/systemd/system/coldpick-broken.service"
    broken.write_text(shipped_file("coldpick.service").decode().replace("ProtectHome=yes", "ProtectHme=yes"))
    try:
        proc = subprocess.run(["systemd-analyze", "verify", f"--root={venv_root}", "coldpick-broken.service"],
                              capture_output=True, text=True)
    finally:
        broken.unlink()
    assert "Unknown key 'ProtectHme'" in proc.stdout + proc.stderr


@needs_analyze
def test_security_exposure_is_at_most_2(venv_root, record_property):
    proc = subprocess.run(["systemd-analyze", "security", "--offline=true", f"--root={venv_root}",
                           "--no-pager", "coldpick.service"], capture_output=True, text=True)
    match = re.search(r"Overall exposure level for coldpick\.service: (\d+\.\d+)", proc.stdout)
    assert match, proc.stdout + proc.stderr
    exposure = float(match.group(1))
    record_property("exposure", exposure)
    print(f"systemd-analyze security exposure: {exposure}")
    assert exposure <= MAX_EXPOSURE


def test_unit_names_the_installed_paths_and_the_config_exit_code():
    s = unit_settings()
    exec_start = s["ExecStart"][0].split()
    assert exec_start[0] == f"/{VENV}/bin/coldpick"
    assert exec_start[1] == "run" and exec_start[exec_start.index("--config") + 1] == f"/{CONFIG}"
    assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"]
    assert str(EX_CONFIG) in s["RestartPreventExitStatus"][0].split()
    assert s["Restart"] == ["on-failure"]
    assert "StartLimitBurst" in s and "StartLimitIntervalSec" in s


def test_watchdog_outlasts_the_longest_blocking_step():
    """The loop pings between frames and pick steps; one motion may block for planner.motion_timeout_s."""
    s = unit_settings()
    watchdog_s = float(s["WatchdogSec"][0].rstrip("s"))
    default = tomllib.loads((ROOT / "edge_runtime/default.toml").read_text())
    assert watchdog_s > default["planner"]["motion_timeout_s"] + default["planner"]["vacuum_timeout_s"]


def test_hardening_settings_the_issue_names():
    s = unit_settings()
    for key, value in {
        "ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes", "NoNewPrivileges": "yes",
        "DevicePolicy": "closed", "MemoryDenyWriteExecute": "yes", "CapabilityBoundingSet": "",
        "StateDirectory": "coldpick", "LogsDirectory": "coldpick",
    }.items():
        assert s[key] == [value], key
    assert "@system-service" in s["SystemCallFilter"]
    assert set(s["SupplementaryGroups"][0].split()) == {"dialout", "video"}
    allowed = {v.split()[0] for v in s["DeviceAllow"]}
    assert {"char-ttyACM", "char-ttyUSB", "char-video4linux"} <= allowed
    assert "AF_UNIX" in s["RestrictAddressFamilies"][0].split()


# udev match/assign keys this rule may use, and the operators udev accepts.
UDEV_KEY = re.compile(r'(SUBSYSTEM|KERNEL|ATTRS?\{[a-zA-Z_]+\}|ENV\{[A-Z_]+\}|SYMLINK|GROUP|MODE|TAG)(==|!=|\+=|=)"([^"]*)"')


def test_udev_rule_gives_both_symlinks_and_parses():
    text = shipped_file("70-coldpick.rules").decode()
    rules = [line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    assert len(rules) == 2
    links = []
    for rule in rules:
        parts = [p.strip() for p in rule.split(",")]
        for part in parts:
            m = UDEV_KEY.fullmatch(part)
            assert m, f"not a udev key/operator/value: {part!r}"
            if m.group(1) == "SYMLINK":
                links.append(m.group(3))
        assert any(p.startswith("ATTRS{idVendor}==") for p in parts) and any(p.startswith("ATTRS{idProduct}==") for p in parts)
    assert links == ["coldpick-mcu", "coldpick-cam"]
    assert "PLACEHOLDER" in text  # the VID/PID values are documented as placeholders
    # The config template names the same devices.
    template = tomllib.loads(config_template())
    assert "/dev/coldpick-cam" in template["source"]["url"] and "/dev/coldpick-mcu" in template["link"]["url"]


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="systemd-sysusers is not installed")
def test_sysusers_entry_is_valid(tmp_path):
    (tmp_path / "etc").mkdir()
    conf = tmp_path / "coldpick.conf"
    conf.write_bytes(shipped_file("sysusers.conf"))
    proc = subprocess.run(["systemd-sysusers", f"--root={tmp_path}", "--dry-run", str(conf)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "Would create user 'coldpick'" in proc.stdout + proc.stderr or "coldpick" in proc.stdout + proc.stderr


def test_udev_rule_installs_where_udev_reads_it():
    assert UDEV_RULE.startswith("etc/udev/rules.d/") and UDEV_RULE.endswith(".rules")
    assert UNIT == "etc/systemd/system/coldpick.service"
