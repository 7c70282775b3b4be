"""The edge box never installs torch: the runtime packages and the CLI must work without it."""

import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# Packages the edge box runs. models/ and export/ are torch's side; their __init__ must still import.
RUNTIME_PACKAGES = ["edge_runtime", "firmware_protocol", "calib", "sim"]

BLOCK_TORCH = """
import importlib.abc, sys
class BlockTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ModuleNotFoundError("No module named 'torch' (blocked by test)", name="torch")
        return None
sys.meta_path.insert(0, BlockTorch())
"""


def _runtime_modules() -> list[str]:
    names = []
    for pkg in RUNTIME_PACKAGES:
        names.append(pkg)
        for info in pkgutil.walk_packages([str(ROOT / pkg)], prefix=pkg + "."):
            names.append(info.name)
    return names


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK_TORCH + code], cwd=ROOT, capture_output=True, text=True)


def test_blocker_really_blocks_torch():
    proc = _run("import torch")
    assert proc.returncode != 0 and "blocked by test" in proc.stderr


def test_every_runtime_module_imports_without_torch():
    modules = _runtime_modules()
    code = "import importlib\n" + "".join(f"importlib.import_module({m!r})\n" for m in modules)
    code += "assert 'torch' not in sys.modules\n"
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr


def test_cli_help_works_without_torch():
    proc = _run("from edge_runtime.cli import main\nraise SystemExit(main(['--help']))")
    assert proc.returncode == 0, proc.stderr
    assert "coldpick" in proc.stdout
