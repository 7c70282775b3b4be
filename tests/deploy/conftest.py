"""An installed image root, made once: the host's systemd units (the OS part), then coldpick with a real venv."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from deploy.installer import Options, build_wheel, install, source_checkout

HOST_UNITS = Path("/usr/lib/systemd/system")


@pytest.fixture(scope="session")
def wheel(tmp_path_factory) -> Path:
    """One coldpick wheel for the session: the checkout keeps changing under other writers."""
    return build_wheel(source_checkout(), tmp_path_factory.mktemp("wheel"))


@pytest.fixture(scope="session")
def venv_opts(wheel) -> dict:
    """Install options for a real venv holding coldpick alone (offline and fast; the full one is the slow test)."""
    return {"no_deps": True, "python": sys.executable, "wheel": wheel}


@pytest.fixture(scope="session")
def venv_root(tmp_path_factory, venv_opts) -> Path:
    """A root with the OS's units, then a coldpick install with a real venv."""
    root = tmp_path_factory.mktemp("image")
    if HOST_UNITS.is_dir():
        # systemd-analyze --root needs the OS's own units (sysinit.target, ...) inside the root.
        shutil.copytree(HOST_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    install(Options(root=root, **venv_opts), echo=lambda _line: None)
    return root
