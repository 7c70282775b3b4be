"""Bad paths and files on the command line give one line naming them, never a traceback (the real CLI)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PNG = ROOT / "docs" / "console.png"


def coldpick(*argv: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "edge_runtime.cli", *argv], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, input=stdin)


@pytest.fixture
def a_file(tmp_path) -> Path:
    """A regular file, so that a path under it cannot be made."""
    f = tmp_path / "plain.txt"
    f.write_text("not a folder\n")
    return f


@pytest.mark.parametrize("argv, reason", [
    (["protocol", "bench", "--commands", "10", "--frames", "100", "--json", "{F}/x.json"], "Not a directory"),
    (["sim", "dataset", "--out", "{F}", "--train", "1", "--val", "1"], "Not a directory"),
    (["console", "hash-password", "--user", "dave", "--password-stdin", "--file", "{D}"], "Is a directory"),
])
def test_an_output_path_that_cannot_be_made_is_named_in_one_line(argv, reason, a_file):
    argv = [a.replace("{F}", str(a_file)).replace("{D}", str(a_file.parent)) for a in argv]
    out = coldpick(*argv, stdin="longenough1\n")
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith(f"coldpick {argv[0]}: error: ") and reason in last and str(a_file.parent) in last, last


@pytest.mark.parametrize("argv, what", [
    (["run", "--config", str(PNG)], "config"),
    (["calib", "check", str(PNG)], "calibration file"),
    (["calib", "import-zed", str(PNG), "--out", "/dev/null"], "ZED calibration"),
])
def test_a_binary_file_where_text_goes_is_named_as_not_text(argv, what):
    out = coldpick(*argv)
    assert out.returncode in (2, 78) and "Traceback" not in out.stderr, out.stderr
    assert f"cannot read {what} {PNG}: not a text file" in out.stderr, out.stderr


@pytest.mark.parametrize("argv, message", [
    (["sim", "render", "--seed", "-5", "--out", "x"], "argument --seed: expected an integer in 0..4294967295, got -5"),
    (["train", "--data", "sim", "--mosaic", "2"], "argument --mosaic: expected a number in 0..1, got 2"),
    (["eval", "--data", "sim", "--max-images", "0"], "argument --max-images: expected an integer >= 1, got 0"),
    (["calib", "locate-bench", "--min-confidence", "nan"], "argument --min-confidence: expected a number in 0..1"),
])
def test_a_number_out_of_its_range_is_refused_by_the_parser_naming_the_flag(argv, message):
    out = coldpick(*argv)
    assert out.returncode == 2 and message in out.stderr and "Traceback" not in out.stderr, out.stderr
