"""A headless Chromium watching the console, for the browser test and the console bench (selenium, dev extra).

Debian's `chromium` driven by `/usr/bin/chromedriver`, with a fresh profile and no background traffic:

    with HeadlessConsole(url) as page:
        page.login("alice", "secret")
        page.wait_frames(10)
        print(page.stats())          # frames shown, video delay p50/p95 (capture -> drawn on the page)
"""

from __future__ import annotations

import shutil
import tempfile
import time
from typing import Any, Callable

from edge_runtime.errors import require

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
# --disable-dev-shm-usage: shared memory in the temp dir, not /dev/shm (a container's is often 64 MB, and the
# page crashes when it runs out). Debian's launcher adds it when /dev/shm has < 3.8 GB free; passing it always
# keeps the browser the same whatever the launcher decides.
FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic",
    "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-extensions", "--window-size=1500,1050",
)
LOG_TAIL_LINES = 25


class BrowserDied(RuntimeError):
    """The browser (or its page) went away under the driver: a crash of Chromium, not a wrong page."""


def chromium_missing() -> str | None:
    """Why a headless run is impossible here (a sentence), or None when chromium and chromedriver exist."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if shutil.which(p) is None]
    if missing:
        return f"{' and '.join(missing)} not installed (apt-get install -y chromium chromium-driver)"
    return None


class HeadlessConsole:
    """One headless Chromium page on the console; closes the browser and removes its profile on exit."""

    def __init__(self, url: str, timeout_s: float = 20.0):
        self.url = url
        self.timeout_s = timeout_s
        self._profile = tempfile.mkdtemp(prefix="coldpick-chromium-")
        self._log = f"{self._profile}/chromedriver.log"  # chromedriver's log, with Chromium's own stderr
        self.driver = None

    def __enter__(self) -> "HeadlessConsole":
        webdriver = require("selenium.webdriver", "console browser", extra="dev")
        from selenium.webdriver.chrome.service import Service

        opts = webdriver.ChromeOptions()
        opts.binary_location = CHROMIUM
        for flag in (*FLAGS, f"--user-data-dir={self._profile}"):
            opts.add_argument(flag)
        service = Service(CHROMEDRIVER, log_output=self._log, service_args=["--enable-chrome-logs"])
        self.driver = webdriver.Chrome(service=service, options=opts)
        self.driver.set_page_load_timeout(self.timeout_s)
        self.driver.get(self.url)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.driver is not None:
            self.driver.quit()
        shutil.rmtree(self._profile, ignore_errors=True)

    # ---- helpers -----------------------------------------------------------------------------

    def by_id(self, element_id: str):
        """The element with this id, waiting for it to exist."""
        from selenium.webdriver.common.by import By

        return self.wait(lambda: self.driver.find_element(By.ID, element_id), f"#{element_id}")

    def log_tail(self, lines: int = LOG_TAIL_LINES) -> str:
        """The last warnings and errors in chromedriver's log (Chromium's stderr included), for a crash report.

        The log's routine INFO lines (every command and reply) are left out; when there is nothing else,
        its last lines as they are."""
        try:
            with open(self._log, errors="replace") as f:
                text = f.readlines()
        except OSError as exc:
            return f"(no chromedriver log: {exc})"
        notable = [ln for ln in text if "dbus" not in ln  # no session bus in a container: noise
                   and any(k in ln for k in ("SEVERE", "WARNING", "ERROR", "FATAL", "Killed"))]
        return "".join((notable or text)[-lines:])

    def wait(self, condition: Callable[[], Any], what: str, timeout_s: float | None = None) -> Any:
        """Poll condition until it returns something truthy; raise TimeoutError naming `what`.

        A browser that died (the driver's session is gone) raises BrowserDied at once, with the tail of
        chromedriver's log: waiting for an element of a page that no longer exists only hides the crash."""
        from selenium.common.exceptions import InvalidSessionIdException, WebDriverException

        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        last_error: Exception | None = None
        while time.monotonic() < deadline:
            try:
                value = condition()
                if value:
                    return value
            except InvalidSessionIdException as exc:
                raise BrowserDied(f"browser: Chromium went away while waiting for {what} ({exc.msg}); "
                                  f"chromedriver's log says:\n{self.log_tail()}") from None
            except WebDriverException as exc:  # not there yet: keep polling until the deadline
                if "crashed" in (exc.msg or ""):  # "session deleted because of page crash ... tab crashed"
                    raise BrowserDied(f"browser: the page crashed while waiting for {what} ({exc.msg}); "
                                      f"chromedriver's log says:\n{self.log_tail()}") from None
                last_error = exc
            time.sleep(0.05)
        raise TimeoutError(f"browser: waited {timeout_s or self.timeout_s:.0f} s for {what}"
                           + (f" (last error: {last_error.msg})" if last_error is not None else ""))

    def text(self, element_id: str) -> str:
        """The visible text of an element."""
        return self.by_id(element_id).text

    def click(self, element_id: str) -> None:
        """Click an element once it is enabled."""
        el = self.by_id(element_id)
        self.wait(el.is_enabled, f"#{element_id} enabled")
        el.click()

    def login(self, user: str, password: str) -> None:
        """Fill the login form and wait for the console to appear."""
        self.by_id("login-user").send_keys(user)
        self.by_id("login-password").send_keys(password)
        self.click("login-submit")
        self.wait(lambda: self.by_id("app").is_displayed(), "the console after login")

    def stats(self) -> dict[str, Any]:
        """The page's own video measurements (frames shown, delay p50/p95 ms, fps shown)."""
        return self.driver.execute_script(
            "const s = window.coldpickStats; return {frames: s.frames, delay_ms_p50: s.delayP50,"
            " delay_ms_p95: s.delayP95, server_age_ms_p50: s.serverAgeP50, fps_shown: s.fps,"
            " errors: s.errors, delays_ms: s.delays.slice()};"
        )

    def wait_frames(self, n: int, timeout_s: float | None = None) -> dict[str, Any]:
        """Wait until the page has drawn at least n frames; returns its stats."""
        return self.wait(lambda: (s := self.stats())["frames"] >= n and s, f"{n} video frames", timeout_s)

    def command_result(self) -> str:
        """The text of the last command's verdict line."""
        return self.text("cmd-result")

    def screenshot(self, path: str) -> None:
        """Save a PNG of the page."""
        self.driver.save_screenshot(str(path))
