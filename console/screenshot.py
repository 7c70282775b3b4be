"""The documentation's picture of the console, from a real session (`coldpick console screenshot`).

The real loop picks on its own for a while (so the event log and the counters have a history), then the
operator takes over: Manual, a 10 mm jog, and, once a fresh frame with its detections is on the page, a
screenshot of the whole page (the window grown to the page's height).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any


PAGE_WIDTH_PX = 1500


def take_screenshot(config_path: str | None, out: Path, *, model: str | None, picks: int,
                    seed: int | None, log: Any = print) -> Path:
    """Run the session and write the PNG; returns its path."""
    from console.session import console_session

    # A jog waits for the loop's next frame; on a loaded machine the sim renders one in several seconds.
    overrides: dict[str, Any] = {"console.command_timeout_s": 30.0}
    if seed is not None:
        overrides["source.seed"] = seed
    with console_session(config_path, model=model, overrides=overrides) as s:
        loop, page = s.loop, s.page
        counters = loop.report.counters
        runner = threading.Thread(target=loop.run, name="screenshot-loop", daemon=True)
        runner.start()
        try:
            page.wait(lambda: counters.picks_ok + counters.picks_failed >= picks, f"{picks} automatic picks",
                      timeout_s=600.0)
            log(f"{counters.picks_ok} picks ok, {counters.picks_failed} failed; taking over")
            page.click("btn-manual")
            page.wait(lambda: page.text("badge-mode") == "MANUAL", "MANUAL badge")
            page.wait(lambda: not loop.link.get_status().moving, "the gantry at rest")
            page.click("jog-x-pos")
            page.wait(lambda: page.command_result().startswith("jog:"), "the jog's verdict")
            log(page.command_result())
            after = page.stats()["frames"]
            page.wait_frames(after + 2, timeout_s=120.0)  # a picture taken after the jog, with its boxes
            height_px = page.driver.execute_script("return document.documentElement.scrollHeight")
            page.driver.set_window_size(PAGE_WIDTH_PX, height_px + 100)
            page.wait_frames(page.stats()["frames"] + 1, timeout_s=120.0)
            time.sleep(0.5)  # the panels catch up with the new frame (their long-poll answers at a change)
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(str(out))
        finally:
            loop.stop.set()
            runner.join(60)
    return out
