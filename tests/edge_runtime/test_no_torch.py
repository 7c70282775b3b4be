"""The edge box never installs torch: the runtime packages and the CLI must work without it."""

import json
import pkgutil
import signal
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


def _coldpick(*argv: str) -> subprocess.CompletedProcess:
    return _run(f"from edge_runtime.cli import main\nraise SystemExit(main({list(argv)!r}))")


HELP_OF_EVERY_COMMAND = """
import contextlib, io
from edge_runtime.cli import COMMANDS, main
for name, _, _ in COMMANDS:
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        try:
            main([name, "--help"])
        except SystemExit as exc:
            assert exc.code == 0, name
    examples = [line for line in text.getvalue().splitlines() if line.lstrip().startswith(f"coldpick {name}")]
    assert examples, f"`coldpick {name} --help` shows no example command lines"
assert "torch" not in sys.modules
"""


def test_every_subcommand_help_works_without_torch():
    proc = _run(HELP_OF_EVERY_COMMAND)
    assert proc.returncode == 0, proc.stderr


def test_torch_commands_say_what_to_install():
    for argv in (["models"], ["export", "--weights", "w.pt", "--out", "m.onnx"]):
        proc = _coldpick(*argv)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.strip().splitlines() == [
            f"coldpick {argv[0]}: error: `coldpick {argv[0]}` needs torch, which is not installed; "
            "install it with: pip install 'coldpick[export]'"
        ]


def test_calib_works_without_torch(tmp_path):
    out = tmp_path / "calib.json"
    proc = _coldpick("calib", "from-sim", "--out", str(out))
    assert proc.returncode == 0 and out.is_file(), proc.stderr
    proc = _coldpick("calib", "check", str(out))
    assert proc.returncode == 0, proc.stderr


def test_emulator_serves_a_pty_without_torch():
    proc = subprocess.Popen([sys.executable, "-c", BLOCK_TORCH + "from edge_runtime.cli import main\n"
                             "raise SystemExit(main(['emulator', '--time-scale', '10']))"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        tty = proc.stdout.readline().strip()
        assert tty.startswith("/dev/pts/") and Path(tty).is_char_device(), (tty, proc.stderr)
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err


def test_run_closes_the_loop_without_torch(tmp_path):
    # The model is exported here, where torch is available; the loop then runs in a process that has none.
    from export.onnx_export import export_onnx
    from models.checkpoint import save_checkpoint
    from models.yolo import build_model

    weights = save_checkpoint(tmp_path / "w.pt", build_model("all", "n"), imgsz=(192, 320), data="untrained")
    model = export_onnx(weights, tmp_path / "m.onnx").out
    proc = _coldpick("run", "--model", str(model), "--frames", "3", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["frames"] == 3 and summary["stage_ms"]["infer"]["n"] == 3, proc.stdout
    assert "torch" not in proc.stderr
