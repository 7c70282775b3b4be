"""What the console costs the loop while an operator watches, and what the operator sees (`coldpick console bench`).

The real loop (the configured model, camera and link; by default the shipped ONNX model, `sim` and `emu`,
built by `run_cli.build_loop` exactly as `coldpick run` builds it) runs in manual mode, so it perceives
every frame and picks nothing. It runs in blocks of frames, in three arms:

    off      no console work at all: nothing published, no commands taken
    remote   the console on, and one viewer process (console.viewer) making a page's HTTP requests: what
             an operator's browser on another machine costs the edge box
    browser  the console on, and a headless Chromium logged in, drawing the video and the panels on the same
             two cores as the loop (the worst case: a browser on the edge box itself)

in the order off, remote, browser, browser, remote, off, ... so that a drift in the machine's load falls on
every arm alike. The headline is the loop's end-to-end latency (capture to plan) at p50 with the remote
viewer against off, as a percentage of the off p50; the issue's budget is 5 %.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

BUDGET_PCT = 5.0
SETTLE_S = 2.5  # after the page leaves: in-flight long-polls end and the encoder goes idle (VIEWER_IDLE_S)


ARMS = ("off", "remote", "browser")


@dataclass
class Block:
    """One block of frames in one arm: what the loop and the watcher measured during it."""

    arm: str  # one of ARMS
    e2e_ms: list[float]
    infer_ms: list[float]
    frame_t: list[float]  # monotonic s at each frame's perception start
    publish_ms: list[float]  # loop-thread time spent publishing to the console
    cpu_process_s: float  # this process (loop, sim, emulator, console threads)
    cpu_watcher_s: float  # the watcher's process tree (chromium + chromedriver, or the viewer)
    video: dict[str, Any] = field(default_factory=dict)  # the watcher's own measurements

    @property
    def wall_s(self) -> float:
        return self.frame_t[-1] - self.frame_t[0] if len(self.frame_t) > 1 else 0.0

    @property
    def fps(self) -> float:
        return (len(self.frame_t) - 1) / self.wall_s if self.wall_s > 0 else 0.0


def arm_order(rounds: int) -> list[str]:
    """off, remote, browser, then browser, remote, off, ...: each pair of rounds is balanced against drift."""
    order: list[str] = []
    for r in range(rounds):
        order += list(ARMS) if r % 2 == 0 else list(reversed(ARMS))
    return order


def percentile(values: list[float], q: float) -> float | None:
    """The q-th percentile, or None for no values."""
    return round(float(np.percentile(values, q)), 2) if values else None


def tree_cpu_s(root_pid: int) -> float:
    """User+system CPU seconds of a process and all its descendants (from /proc; 0 for vanished ones)."""
    tick = os.sysconf("SC_CLK_TCK")
    parents: dict[int, int] = {}
    times: dict[int, float] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": state ppid ... utime stime
        parents[int(entry)] = int(fields[1])
        times[int(entry)] = (int(fields[11]) + int(fields[12])) / tick
    total, todo, seen = 0.0, [root_pid], set()
    while todo:
        pid = todo.pop()
        if pid in seen:
            continue
        seen.add(pid)
        total += times.get(pid, 0.0)
        todo += [p for p, pp in parents.items() if pp == pid]
    return total


class _Instrumented:
    """Wraps the loop's perception and console publish to time them, without changing what they do."""

    def __init__(self, loop: Any):
        self.frame_t: list[float] = []
        self.publish_ms: list[float] = []
        perceive, publish = loop.perceive, loop._publish

        def timed_perceive(frame: Any) -> Any:
            self.frame_t.append(time.monotonic())
            return perceive(frame)

        def timed_publish(*args: Any) -> None:
            t0 = time.monotonic()
            publish(*args)
            if loop.bridge is not None:
                self.publish_ms.append((time.monotonic() - t0) * 1e3)

        loop.perceive, loop._publish = timed_perceive, timed_publish

    def take(self) -> tuple[list[float], list[float]]:
        frame_t, publish_ms = self.frame_t, self.publish_ms
        self.frame_t, self.publish_ms = [], []
        return frame_t, publish_ms


RESET_PAGE_STATS = (
    "const s = window.coldpickStats; s.delays.length = 0; s.serverAges.length = 0; s.frames = 0;"
    " s.firstFrameT = performance.now();"
)
READ_PAGE_STATS = (
    "const s = window.coldpickStats; return {frames: s.frames, delays_ms: s.delays.slice(),"
    " server_ages_ms: s.serverAges.slice(), seconds: (performance.now() - s.firstFrameT) / 1000};"
)
# Runs `n` commands one after another through the page's own send(), timing each from click to verdict.
TIME_COMMANDS = """
const [cmd, n, gapMs, done] = arguments;
(async () => {
  const out = [];
  for (let i = 0; i < n; i++) {
    const t0 = performance.now();
    const body = await window.coldpickSend(cmd);
    out.push({ms: performance.now() - t0, status: body ? body.status : "error"});
    await new Promise((r) => setTimeout(r, gapMs));
  }
  done(out);
})();
"""


def run_bench(config_path: str | None, *, model: str | None, rounds: int, frames: int,
              commands: int, log: Any = print) -> dict[str, Any]:
    """Run the alternating blocks and the command timings; returns the report as a plain dict."""
    from console.session import console_session
    from edge_runtime.errors import ColdpickError

    with console_session(config_path, model=model) as session:
        config, loop, page, url = session.config, session.loop, session.page, session.url
        user, password = session.user, session.password
        bridge = loop.bridge
        loop.control.mode = "manual"  # perceive every frame, pick nothing: the same work in every arm
        probe = _Instrumented(loop)
        browser_pid = page.driver.service.process.pid
        log(f"console bench: {config.model.path or 'shipped model'}, source {config.source.url}, "
            f"link {config.link.url}; {rounds} rounds x {len(ARMS)} blocks x {frames} frames")
        loop.run(frames=5)  # warm-up: first frames, caches, the page's clock sync
        page.wait_frames(1, timeout_s=60.0)
        blocks: list[Block] = []
        done = loop.report.counters.frames
        for i, arm in enumerate(arm_order(rounds)):
            page.driver.get("about:blank")
            loop.bridge = None
            time.sleep(SETTLE_S)
            viewer = None
            if arm == "browser":
                loop.bridge = bridge
                page.driver.get(url)
                page.wait(lambda: page.by_id("app").is_displayed(), "the console")
                page.wait_frames(1, timeout_s=60.0)  # the newest frame so far, at once
                page.driver.execute_script(RESET_PAGE_STATS)
            elif arm == "remote":
                loop.bridge = bridge
                viewer = _start_viewer(url, user, password)
            watcher_pid = viewer.pid if viewer is not None else browser_pid
            probe.take()
            n0 = len(loop.report.e2e_ms)
            cpu0, w0 = time.process_time(), tree_cpu_s(watcher_pid)
            done += frames
            loop.run(frames=done)
            cpu1, w1 = time.process_time(), tree_cpu_s(watcher_pid)
            frame_t, publish_ms = probe.take()
            video: dict[str, Any] = {}
            if arm == "browser":
                video = page.driver.execute_script(READ_PAGE_STATS)
            elif viewer is not None:
                video = _stop_viewer(viewer)
            block = Block(arm, loop.report.e2e_ms[n0:], loop.report.stage_ms["infer"][n0:], frame_t, publish_ms,
                          cpu1 - cpu0, w1 - w0, video)
            if len(block.e2e_ms) < frames:  # no figure from a short block: say why the loop stopped
                raise ColdpickError(f"console bench: block {i + 1} ({arm}) got {len(block.e2e_ms)} of {frames} "
                                    f"frames: the loop stopped ({loop.report.stop_reason})")
            blocks.append(block)
            log(f"  block {i + 1:2d} {arm:7s}: e2e p50 {percentile(block.e2e_ms, 50)} ms, "
                f"infer p50 {percentile(block.infer_ms, 50)} ms, {block.fps:.2f} fps"
                + (f", video delay p50 {percentile(video['delays_ms'], 50)} ms, {video['frames']} frames"
                   if video else ""))
        loop.bridge = bridge
        page.driver.get(url)
        page.wait(lambda: page.by_id("app").is_displayed(), "the console")
        timings = _time_commands(loop, page, commands)
    return report(blocks, timings, config, model)


def _start_viewer(url: str, user: str, password: str) -> subprocess.Popen:
    """The remote operator's traffic in a process of its own (console.viewer), logged in and watching."""
    proc = subprocess.Popen([sys.executable, "-m", "console.viewer", url, user], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    proc.stdin.write(password + "\n")
    proc.stdin.flush()
    if proc.stdout.readline().strip() != "watching":
        proc.kill()
        raise RuntimeError("console bench: the viewer process did not log in")
    return proc


def _stop_viewer(proc: subprocess.Popen) -> dict[str, Any]:
    """Close the viewer's stdin and read its JSON stats."""
    out, _ = proc.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])


def _time_commands(loop: Any, page: Any, n: int) -> dict[str, list[dict[str, Any]]]:
    """Click-to-verdict times from the page while the loop runs (manual mode): suction off is queued for the
    loop thread (taken at its next frame), mode is a switch and stop is urgent (both taken at once)."""
    runner = threading.Thread(target=loop.run, kwargs={"frames": loop.report.counters.frames + 10**6},
                              name="bench-loop", daemon=True)
    runner.start()
    try:
        page.driver.set_script_timeout(300)
        # 0.3 s apart: under the control rate limit (5/s), so none is refused for speed.
        return {
            "suction_off (queued)": page.driver.execute_async_script(
                TIME_COMMANDS, {"action": "suction", "on": False}, n, 300),
            "mode (switch)": page.driver.execute_async_script(
                TIME_COMMANDS, {"action": "mode", "mode": "manual"}, n, 300),
            "stop (urgent)": page.driver.execute_async_script(TIME_COMMANDS, {"action": "stop"}, n, 100),
        }
    finally:
        loop.stop.set()
        runner.join(60)


def report(blocks: list[Block], timings: dict[str, list[dict[str, Any]]], config: Any,
           model: str | None) -> dict[str, Any]:
    """The JSON report: per arm, the overhead against the budget, the video and the command round trips."""
    arms: dict[str, dict[str, Any]] = {}
    for arm in ARMS:
        bs = [b for b in blocks if b.arm == arm]
        n_frames = sum(len(b.e2e_ms) for b in bs)
        e2e = [v for b in bs for v in b.e2e_ms]
        delays = [v for b in bs for v in b.video.get("delays_ms", [])]
        shown = sum(b.video.get("frames", 0) for b in bs)
        seconds = sum(b.video.get("seconds", 0.0) for b in bs)
        arms[arm] = {
            "frames": n_frames,
            "e2e_ms_p50": percentile(e2e, 50), "e2e_ms_p95": percentile(e2e, 95),
            "infer_ms_p50": percentile([v for b in bs for v in b.infer_ms], 50),
            "fps": round(float(np.mean([b.fps for b in bs])), 3),
            "cpu_process_ms_per_frame": round(1e3 * sum(b.cpu_process_s for b in bs) / max(1, n_frames), 2),
            "cpu_watcher_ms_per_frame": round(1e3 * sum(b.cpu_watcher_s for b in bs) / max(1, n_frames), 2),
            "loop_thread_publish_ms_p50": percentile([v for b in bs for v in b.publish_ms], 50),
            "block_e2e_ms_p50": [percentile(b.e2e_ms, 50) for b in bs],
        }
        if arm != "off":
            arms[arm].update({
                "video_frames": shown,
                "video_fps": round(shown / seconds, 2) if seconds else None,
                "video_delay_ms_p50": percentile(delays, 50), "video_delay_ms_p95": percentile(delays, 95),
            })
    base = arms["off"]["e2e_ms_p50"]
    for arm in ARMS[1:]:
        a = arms[arm]
        a["overhead_pct_p50"] = round(100.0 * (a["e2e_ms_p50"] - base) / base, 2)
        # Paired: against the off block of the same round, which ran next to it in time.
        a["overhead_pct_per_round"] = [
            round(100.0 * (percentile(b.e2e_ms, 50) - percentile(o.e2e_ms, 50)) / percentile(o.e2e_ms, 50), 2)
            for r in range(0, len(blocks), len(ARMS))
            for b in blocks[r:r + len(ARMS)] if b.arm == arm
            for o in blocks[r:r + len(ARMS)] if o.arm == "off"
        ]
        # The console's own CPU in the edge process per frame, against the off p50: what it would add to
        # the latency if every bit of it landed on the loop's path; steadier than e2e on a loaded machine.
        a["console_cpu_ms_per_frame"] = round(a["cpu_process_ms_per_frame"] - arms["off"]["cpu_process_ms_per_frame"], 2)
        a["console_cpu_pct_of_p50"] = round(100.0 * a["console_cpu_ms_per_frame"] / base, 2)
    off_p50s = [v for v in arms["off"]["block_e2e_ms_p50"] if v is not None]
    noise_pct = round(100.0 * (max(off_p50s) - min(off_p50s)) / base, 2) if off_p50s else None
    browser_blocks = [b for b in blocks if b.arm == "browser"]
    server_ages = [v for b in browser_blocks for v in b.video.get("server_ages_ms", [])]
    arms["browser"]["video_capture_to_sent_ms_p50"] = percentile(server_ages, 50)
    commands = {}
    for action, rows in timings.items():
        ms = [r["ms"] for r in rows if r["status"] == "ok"]
        commands[action] = {"n": len(rows), "ok": len(ms), "p50_ms": percentile(ms, 50),
                            "p95_ms": percentile(ms, 95), "max_ms": percentile(ms, 100)}
    remote = arms["remote"]["overhead_pct_p50"]
    return {
        "what": "the console's cost to the loop with one viewer watching, and what the viewer sees",
        "model": model or config.model.path or "shipped",
        "source": config.source.url,
        "link": config.link.url,
        "mode": "manual (perceive every frame, no picks) in every arm",
        "arms_meaning": {
            "off": "no console work: nothing published, no commands taken",
            "remote": "console on, one viewer process doing a page's HTTP traffic (an operator's browser on "
                      "another machine costs the edge box this)",
            "browser": "console on, headless Chromium drawing the page on the same 2 cores as the loop",
        },
        "video_fps_cap": getattr(config.console, "video_fps", 10.0),
        "cpus": len(os.sched_getaffinity(0)),
        "loadavg_1m": round(os.getloadavg()[0], 2),
        "arms": arms,
        "budget_pct": BUDGET_PCT,
        "off_block_spread_pct": noise_pct,  # how far the off blocks' own p50s lie apart: the resolution here
        "overhead_pct_p50": remote,
        "within_budget": remote <= BUDGET_PCT,
        "commands": commands,
    }


def format_report(r: dict[str, Any]) -> str:
    """The report as a few human lines."""
    a = r["arms"]
    lines = [f"console bench ({r['model']}, {r['source']}, {r['link']}; {r['cpus']} cores, "
             f"load {r['loadavg_1m']}); loop in manual mode, e2e = capture -> plan"]
    for arm in ARMS:
        x = a[arm]
        line = (f"  {arm:7s} e2e p50 {x['e2e_ms_p50']} ms p95 {x['e2e_ms_p95']} ms, infer p50 {x['infer_ms_p50']} ms, "
                f"{x['fps']} fps, CPU/frame: edge process {x['cpu_process_ms_per_frame']} ms")
        if arm != "off":
            line += (f" (console {x['console_cpu_ms_per_frame']:+.1f} ms = {x['console_cpu_pct_of_p50']:+.1f} % of "
                     f"the off p50), watcher {x['cpu_watcher_ms_per_frame']} ms; publish on the loop thread p50 "
                     f"{x['loop_thread_publish_ms_p50']} ms\n          overhead {x['overhead_pct_p50']:+.1f} % of p50 "
                     f"(per round {x['overhead_pct_per_round']}); video capture -> "
                     f"{'drawn' if arm == 'browser' else 'received'} p50 {x['video_delay_ms_p50']} ms "
                     f"p95 {x['video_delay_ms_p95']} ms, {x['video_fps']} fps")
        lines.append(line)
    lines.append(f"  console cost with a remote viewer: {r['overhead_pct_p50']:+.1f} % of p50, budget "
                 f"{r['budget_pct']:.0f} %: {'met' if r['within_budget'] else 'NOT met'} (the off blocks' p50s "
                 f"alone spread {r['off_block_spread_pct']} %)")
    for action, c in r["commands"].items():
        lines.append(f"  command {action}: click -> verdict in the browser p50 {c['p50_ms']} ms, p95 {c['p95_ms']} ms "
                     f"({c['ok']}/{c['n']} ok)")
    return "\n".join(lines)
