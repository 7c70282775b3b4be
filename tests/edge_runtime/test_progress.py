"""The progress bar: redraws one line on a terminal, logs every 10 % elsewhere, stays quiet when disabled."""

import io
import logging

from edge_runtime.progress import Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_terminal_gets_one_redrawn_line():
    tty = Terminal()
    with Progress(4, label="dataset", stream=tty, width=8, min_interval_s=0.0) as bar:
        for _ in range(4):
            bar.update()
    text = tty.getvalue()
    assert text.count("\r") == 5 and text.endswith("\n")
    assert "dataset  [##......]  1/4" in text and "[########]  4/4" in text and "done in 0:00" in text


def test_not_a_terminal_logs_every_tenth(caplog):
    pipe = io.StringIO()
    with caplog.at_level(logging.INFO, logger="coldpick.progress"):
        with Progress(20, label="sim", stream=pipe) as bar:
            for _ in range(20):
                bar.update()
    assert pipe.getvalue() == ""
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 10 and lines[0].startswith("sim  [") and "20/20" in lines[-1]


def test_disabled_and_eta():
    tty = Terminal()
    with Progress(3, stream=tty, enabled=False) as bar:
        bar.update(3)
    assert tty.getvalue() == "" and bar.done == 3
    bar = Progress(100, stream=io.StringIO())
    bar.t_start -= 10.0  # 10 s for 25 items: 75 left at 2.5/s
    bar.done = 25
    assert "ETA 0:30" in bar.line() and "2.5/s" in bar.line()
