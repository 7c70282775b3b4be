"""The console bench's parts: the arm order, the report's arithmetic, CPU accounting, and the remote viewer."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from console.bench import ARMS, Block, arm_order, report, tree_cpu_s


def test_arm_order_is_balanced_over_each_pair_of_rounds():
    order = arm_order(4)
    assert len(order) == 4 * len(ARMS)
    for r in range(0, 4, 2):
        pair = order[r * len(ARMS):(r + 2) * len(ARMS)]
        positions = {arm: [i for i, a in enumerate(pair) if a == arm] for arm in ARMS}
        assert len({sum(p) for p in positions.values()}) == 1, pair  # the same mean position for every arm


def _block(arm: str, e2e_ms: float, video: dict | None = None) -> Block:
    n = 20
    return Block(arm, [e2e_ms] * n, [e2e_ms / 2] * n, [i * 0.1 for i in range(n)], [0.2] * n, 1.0, 0.5,
                 video or {})


def test_report_gives_each_arm_its_overhead_against_off():
    video = {"frames": 20, "seconds": 4.0, "delays_ms": [150.0] * 20, "server_ages_ms": [100.0] * 20}
    blocks = [_block("off", 100.0), _block("remote", 103.0, video), _block("browser", 110.0, video),
              _block("browser", 112.0, video), _block("remote", 104.0, video), _block("off", 100.0)]
    timings = {"stop (urgent)": [{"ms": 5.0, "status": "ok"}, {"ms": 7.0, "status": "ok"}]}

    class Cfg:
        class model:
            path = "m.onnx"

        class source:
            url = "sim"

        class link:
            url = "emu"

        console = object()

    r = report(blocks, timings, Cfg, None)
    assert r["arms"]["remote"]["overhead_pct_p50"] == pytest.approx(3.5, abs=0.6)
    assert r["arms"]["remote"]["overhead_pct_per_round"] == [3.0, 4.0]
    assert r["arms"]["browser"]["overhead_pct_per_round"] == [10.0, 12.0]
    assert r["within_budget"] is True and r["overhead_pct_p50"] == r["arms"]["remote"]["overhead_pct_p50"]
    assert r["arms"]["browser"]["video_fps"] == 5.0 and r["arms"]["browser"]["video_delay_ms_p50"] == 150.0
    assert r["arms"]["off"]["fps"] == pytest.approx(10.0)
    assert r["arms"]["remote"]["console_cpu_ms_per_frame"] == 0.0 and r["off_block_spread_pct"] == 0.0
    assert r["commands"]["stop (urgent)"]["ok"] == 2 and r["commands"]["stop (urgent)"]["p50_ms"] == 6.0


def test_tree_cpu_counts_a_child_process():
    child = subprocess.Popen([sys.executable, "-c", "import time\nt = time.process_time()\n"
                              "while time.process_time() - t < 0.3: pass\ntime.sleep(30)"])
    try:
        deadline = time.monotonic() + 20
        while tree_cpu_s(os.getpid()) - time.process_time() < 0.25:  # the child's CPU, on top of ours
            assert time.monotonic() < deadline, "the child's CPU never showed up"
            time.sleep(0.1)
    finally:
        child.kill()
        child.wait()


def test_the_viewer_process_receives_frames_with_their_delay(console_env):
    """The remote viewer logs in like a page and receives JPEGs; its delays are capture -> received."""
    from console.bench import _start_viewer, _stop_viewer

    viewer = _start_viewer(console_env.url, console_env.user, console_env.password)
    try:
        time.sleep(1.5)
    finally:
        stats = _stop_viewer(viewer)
    assert stats["frames"] >= 3 and stats["errors"] == 0 and stats["states"] >= 2
    assert stats["delays_ms"] and all(0 <= d < 5000 for d in stats["delays_ms"])
    assert console_env.audit()[-1]["action"] == "login"


@pytest.mark.skipif(__import__("console.headless", fromlist=["x"]).chromium_missing() is not None,
                    reason="needs Debian's chromium and chromedriver")
@pytest.mark.flaky(reruns=1, only_rerun=["BrowserDied"])
def test_the_whole_bench_runs_every_block_to_its_frames():
    """`coldpick console bench` end to end on the embedded defaults, one round of blocks longer than
    planner.empty_frames_to_stop (25): every block gets its frames (manual-mode frames once ended them)."""
    from console.bench import run_bench

    lines: list[str] = []
    r = run_bench(None, model=None, rounds=1, frames=30, commands=1, log=lines.append)
    assert all(r["arms"][arm]["frames"] == 30 for arm in ARMS), r["arms"]
    assert r["arms"]["remote"]["video_frames"] > 0 and r["arms"]["browser"]["video_frames"] > 0
    assert all(c["ok"] == 1 for c in r["commands"].values()), r["commands"]
    assert sum(line.startswith("  block") for line in lines) == len(ARMS)
