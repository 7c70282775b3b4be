"""journald-style logging: `<N>` prefixes and no timestamps only when stderr really is the journal stream."""

import logging
import os
import re
import subprocess
import sys
from pathlib import Path

from edge_runtime.logsetup import JournalFormatter, sd_priority

ROOT = Path(__file__).resolve().parents[2]

LOGGING_CHILD = """
import logging
from edge_runtime.logsetup import setup_logging
setup_logging(0)
log = logging.getLogger("coldpick.test")
log.debug("hidden")
log.info("picked carton 3")
log.warning("vacuum low")
try:
    1 / 0
except ZeroDivisionError:
    log.exception("link fault")
"""


def _run_child(journal_stream: str | None) -> list[str]:
    """Run LOGGING_CHILD with stderr on a real pipe; JOURNAL_STREAM "match" names that pipe's dev:inode."""
    read_fd, write_fd = os.pipe()
    st = os.fstat(write_fd)
    env = {k: v for k, v in os.environ.items() if k not in ("JOURNAL_STREAM", "INVOCATION_ID")}
    if journal_stream == "match":
        env["JOURNAL_STREAM"] = f"{st.st_dev}:{st.st_ino}"
    elif journal_stream is not None:
        env["JOURNAL_STREAM"] = journal_stream
    proc = subprocess.Popen([sys.executable, "-c", LOGGING_CHILD], stderr=write_fd, env=env, cwd=ROOT)
    os.close(write_fd)
    with os.fdopen(read_fd) as pipe:
        out = pipe.read()
    assert proc.wait(30) == 0
    return out.splitlines()


def test_journal_stream_gets_priority_prefixes_and_no_timestamps():
    lines = _run_child("match")
    assert lines[0] == "<6>coldpick.test: picked carton 3"
    assert lines[1] == "<4>coldpick.test: vacuum low"
    assert lines[2] == "<3>coldpick.test: link fault"
    # Every traceback line keeps the error priority: journald makes one entry per line.
    assert len(lines) > 4 and all(line.startswith("<3>") for line in lines[2:])
    assert lines[-1] == "<3>ZeroDivisionError: division by zero"
    assert not any("hidden" in line for line in lines)


def test_terminal_gets_timestamps_and_letters():
    lines = _run_child(None)
    assert re.fullmatch(r"\d\d:\d\d:\d\d I coldpick\.test: picked carton 3", lines[0]), lines[0]
    assert not any(line.startswith("<") for line in lines)


def test_inherited_journal_stream_of_another_fd_is_not_trusted():
    # Under systemd, `coldpick run 2>file` in an ExecStartPre shell inherits JOURNAL_STREAM of the journal,
    # not of the file: the variable alone must not switch the format.
    lines = _run_child("12345:67890")
    assert re.match(r"\d\d:\d\d:\d\d I ", lines[0]), lines[0]
    lines = _run_child("garbage")
    assert re.match(r"\d\d:\d\d:\d\d I ", lines[0]), lines[0]


def test_priorities_follow_syslog_for_every_level():
    assert [sd_priority(lv) for lv in (50, 40, 30, 20, 10)] == [2, 3, 4, 6, 7]
    assert sd_priority(35) == 4 and sd_priority(25) == 6 and sd_priority(5) == 7 and sd_priority(60) == 2


def test_formatter_prefixes_each_line_of_a_multiline_message():
    record = logging.LogRecord("coldpick.loop", logging.WARNING, __file__, 1, "two\nlines", None, None)
    assert JournalFormatter("%(message)s").format(record) == "<4>coldpick.loop: two\n<4>lines"


def test_verbose_levels():
    code = (
        "import logging\nfrom edge_runtime.logsetup import setup_logging\n"
        "for v in (0, 1, 2):\n"
        "    setup_logging(v)\n"
        "    print(v, logging.getLogger('coldpick.x').isEnabledFor(10), logging.getLogger('other').isEnabledFor(10))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert out.split("\n")[:3] == ["0 False False", "1 True False", "2 True True"]
