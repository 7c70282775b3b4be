"""A real headless Chromium on the console of the real edge loop (synthetic camera, emulator on a pty).

Log in; see a frame and its detections; switch to manual and jog (the emulator's axes move by the step);
e-stop (latched on the emulator, further motion refused) then reset. Skipped only when Debian's
chromium/chromedriver are absent. COLDPICK_CONSOLE_SCREENSHOT=docs/console.png saves the page.

Rerun once, with a fresh loop and browser, only when Chromium itself died under the driver (BrowserDied, with
chromedriver's log in the report); a wrong page, a missed frame or a refused command fails at once.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from console.headless import HeadlessConsole, chromium_missing

pytestmark = pytest.mark.skipif(chromium_missing() is not None, reason=f"headless browser: {chromium_missing()}")


def _detection_rows(page) -> list[list[str]]:
    return page.driver.execute_script(
        "return [...document.querySelectorAll('#detections tbody tr')]"
        ".map(tr => [...tr.cells].map(td => td.textContent));"
    )


@pytest.mark.flaky(reruns=1, only_rerun=["BrowserDied"])
def test_operator_logs_in_watches_jogs_and_estops(real_loop_console, tmp_path):
    env = real_loop_console
    emulator = env.link.emulator
    with HeadlessConsole(env.url, timeout_s=60.0) as page:  # generous: a loaded machine renders slowly
        # 1. log in
        page.wait(lambda: page.by_id("login").is_displayed(), "the login form")
        page.login(env.user, env.password)
        assert page.text("who") == env.user

        # 2. a frame and its detections, with world XYZ
        stats = page.wait_frames(3)
        assert stats["frames"] >= 3 and stats["delay_ms_p50"] is not None
        rows = page.wait(lambda: _detection_rows(page), "detections in the table")
        located = [r for r in rows if r[3] != "–"]
        assert located, rows
        x_m, y_m, z_m = (float(v) for v in located[0][3:6])
        assert 0.0 <= x_m <= 2.4 and 0.8 <= y_m <= 3.2 and 0.0 <= z_m <= 2.2  # a face in front of the camera

        # 3. manual mode, then jog X+ by 10 mm: the emulator's axis moves by exactly that
        page.click("btn-manual")
        page.wait(lambda: page.text("badge-mode") == "MANUAL", "MANUAL badge")
        page.wait(lambda: page.by_id("manual").is_enabled(), "manual controls enabled")
        page.wait(lambda: not env.link.get_status().moving, "the gantry at rest (a pick taken over stops)")
        before = np.array(emulator.position_world_m())
        page.click("jog-x-pos")
        page.wait(lambda: page.command_result().startswith("jog: ok"), "the jog's verdict")
        after = np.array(emulator.position_world_m())
        assert after - before == pytest.approx([0.010, 0.0, 0.0], abs=2e-4)

        # 4. e-stop: latched on the controller, shown on the page, and motion is refused
        page.click("btn-estop")
        page.wait(lambda: page.text("badge-estop") == "E-STOP LATCHED", "E-STOP LATCHED badge")
        assert env.link.get_status().state == "ESTOP"
        page.click("jog-x-pos")
        page.wait(lambda: page.command_result().startswith("jog: refused"), "the refused jog")
        assert "e-stop" in page.command_result().lower()
        assert np.array(emulator.position_world_m()) == pytest.approx(after, abs=1e-6)

        # ... then reset: cleared on the controller and on the page, and the operator can home again
        page.click("btn-reset")
        page.wait(lambda: page.text("badge-estop") == "E-STOP CLEAR", "E-STOP CLEAR badge")
        assert "ESTOP" not in env.link.get_status().faults
        page.click("btn-home")
        page.wait(lambda: page.command_result().startswith("home: ok"), "home accepted after reset")

        shot = os.environ.get("COLDPICK_CONSOLE_SCREENSHOT") or tmp_path / "console.png"
        page.screenshot(shot)
    audit = env.audit()
    actions = [(e["action"], e["result"]) for e in audit]
    for want in (("login", "ok"), ("mode", "ok"), ("jog", "ok"), ("estop", "ok"), ("jog", "refused"),
                 ("reset", "ok"), ("home", "ok")):
        assert want in actions, (want, actions)
