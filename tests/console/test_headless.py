"""The headless-browser helper reports a dead Chromium at once, with chromedriver's log, instead of waiting out
its timeout on a page that no longer exists (the browser is really killed here)."""

from __future__ import annotations

import os
import signal
import time

import pytest

from console.headless import BrowserDied, HeadlessConsole, chromium_missing

pytestmark = pytest.mark.skipif(chromium_missing() is not None, reason=f"headless browser: {chromium_missing()}")


def _children(pid: int) -> list[int]:
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):  # gone meanwhile
                continue
            if ppid == pid:
                kids.append(int(entry))
    return kids


def test_a_killed_browser_raises_browser_died_naming_the_wait_and_the_log():
    with HeadlessConsole("data:text/html,<p id=greeting>hello</p>", timeout_s=30.0) as page:
        assert page.text("greeting") == "hello"
        browsers = _children(page.driver.service.process.pid)
        assert browsers, "chromedriver has no child process"
        for pid in browsers:
            os.kill(pid, signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(BrowserDied) as died:
            page.text("greeting")
        assert time.monotonic() - t0 < 10.0  # at once, not after the 30 s timeout
    msg = str(died.value)
    assert "#greeting" in msg and "chromedriver's log says" in msg
    assert "renderer" in msg.split("chromedriver's log says", 1)[1]  # the log's own account of the loss


def test_a_live_page_that_lacks_the_element_still_times_out_naming_it():
    with HeadlessConsole("data:text/html,<p>nothing here</p>", timeout_s=1.0) as page:
        with pytest.raises(TimeoutError, match="#absent"):
            page.by_id("absent")
