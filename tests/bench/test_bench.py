"""coldpick bench: a tiny real run (torch blocked, as on the edge box), its report, and the parts it rests on."""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import floor
from bench.cli import parse_size
from bench.frames import SimFrame, replay_capture
from bench.run import pin_cores, stats

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("no_torch", ROOT / "tests" / "edge_runtime" / "test_no_torch.py")
_no_torch = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_no_torch)
# torch blocked as on the edge box, then the CLI
BLOCK_TORCH = _no_torch.BLOCK_TORCH + "from edge_runtime.cli import main\nraise SystemExit(main(sys.argv[1:]))\n"


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """A variant cache with one tiny random-init model, built by the real exporter (torch side)."""
    from bench.variants import build_one

    cache = tmp_path_factory.mktemp("bench-cache")
    build_one(cache, "base", "n", (128, 128), "fp32")
    return cache


@pytest.fixture(scope="module")
def tiny_run(cache, tmp_path_factory):
    """`coldpick bench --quick ... --json --report` on the tiny model, with torch blocked as on the edge box."""
    out = tmp_path_factory.mktemp("bench-run")
    model = cache / "base-n-128x128-fp32.onnx"
    report, page = out / "report", out / "benchmarks.md"
    cmd = [sys.executable, "-c", BLOCK_TORCH, "bench", "--model", str(model), "--quick", "--frames", "6",
           "--cache", str(cache), "--variants", "base", "--scales", "n", "--imgsz", "128", "--precision", "fp32",
           "--json", "--report", str(report), "--markdown", str(page)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout, model, report, page


def test_json_headline_is_the_last_line(tiny_run):
    stdout, _model, _report, _page = tiny_run
    head = json.loads(stdout.strip().splitlines()[-1])
    assert head["e2e_ms"]["p50"] <= head["e2e_ms"]["p99"]
    assert head["overhead_ratio"] == pytest.approx(head["e2e_ms"]["p50"] / head["bare_infer_ms"]["p50"], rel=1e-2)
    # The span to the command written ends before the ACK's wait, the end-to-end span at the ACK.
    assert 0 < head["to_write_ms"]["p50"] < head["e2e_ms"]["p50"]
    assert head["overhead_ratio_to_write"] == pytest.approx(
        head["to_write_ms"]["p50"] / head["bare_infer_ms"]["p50"], rel=1e-2)
    assert set(head["peers"]) == {"bare_ort", "opencv_dnn", "naive"}
    assert all(p["p50"] > 0 and p["ratio"] > 0 for p in head["peers"].values())
    assert head["fps"] > 0 and head["rss_mb"] > 50 and head["first_command_s"] > 0
    assert 0 < head["wake_floor"]["after_gap_write_ms"] < head["wake_floor"]["after_gap_rtt_ms"]
    # A frame does at least the work of one inference, but process CPU per inference counts both of ORT's
    # threads however busy, and on this tiny model the other stages are mostly single-threaded: a fresh-clone
    # CI run gave 0.715 (while ORT's worker still spun between runs; the frame's refine, once inside the span,
    # had hidden that).
    assert head["cpu_overhead_ratio"] >= 0.4
    # The loop again with real remaps (the distorted sim rig, its calibration): the lazy rectify stage against
    # remapping both eyes whole.
    cal = head["calibrated"]
    assert cal["rig"] == "distorted" and cal["e2e_p50"] > 0 and cal["overhead_ratio"] > 0
    assert 0 < cal["rectify_p50"] < cal["rectify_whole_p50"]


def test_report_has_every_stage_the_variant_row_and_the_figures(tiny_run):
    _stdout, model, report, page = tiny_run
    full = json.loads((report / "bench.json").read_text())
    loop = full["loop"]
    assert loop["frames"] == 6 and set(loop["stage_ms"]) == {
        "capture", "rectify", "letterbox", "infer", "nms", "locate", "plan", "link"}
    # the spans from frames of their own (their readings are system calls), with those frames' end-to-end
    assert set(loop["cpu_ms"]) == {"capture", "rectify", "detect+coarse", "plan", "link", "e2e of these frames",
                                   "refine", "e2e"}
    spans = loop["cpu_ms"]
    assert spans["e2e of these frames"]["p50"] >= spans["detect+coarse"]["p50"] - 1e-6
    assert 0 <= loop["refined_per_frame"] <= loop["detections_per_frame"]  # the planner refines, not every box
    stage_sum = [sum(loop["samples_ms"][s][i] for s in loop["stage_ms"]) for i in range(6)]
    assert all(s <= e + 0.5 for s, e in zip(stage_sum, loop["samples_ms"]["e2e"]))  # stages lie inside e2e
    [row] = full["variants"]
    assert row["model"] == model.name and row["gflops"] > 0 and 0 < row["fraction_of_floor"] < 2
    assert (report / "stages.png").stat().st_size > 10_000 and (report / "variants.png").stat().st_size > 5_000
    text = page.read_text()
    for heading in ("## Headline", "## Per stage", "## Peers", "## Variants", "## Start to first command"):
        assert heading in text
    assert "(report/stages.png)" in text
    assert "wake-up floor" in text and "bench.floor.PtyPing" in text
    assert "## With a real calibration" in text and "with a real calibration (distorted sim rig)" in text
    cal = full["loop_calibrated"]
    assert cal["frames"] == 20 and cal["stage_ms"]["rectify"]["p50"] > loop["stage_ms"]["rectify"]["p50"]
    stage_sum = [sum(cal["samples_ms"][s][i] for s in cal["stage_ms"]) for i in range(cal["frames"])]
    assert all(s <= e + 0.5 for s, e in zip(stage_sum, cal["samples_ms"]["e2e"]))


def test_render_rebuilds_the_same_page_from_the_saved_json(tiny_run, tmp_path):
    _stdout, _model, report, page = tiny_run
    again = page.with_name("again.md")
    from edge_runtime.cli import main

    assert main(["bench", "--render", str(report / "bench.json"), "--markdown", str(again)]) == 0
    assert again.read_text() == page.read_text()


def test_graph_gflops_match_the_torch_count(cache):
    model = cache / "base-n-128x128-fp32.onnx"
    from_metadata = floor.model_gflops(model, {"conv_gflops": "1.0"})
    counted = floor.model_gflops(model, {})
    manifest = json.loads((cache / "manifest.json").read_text())
    assert from_metadata == 1.0
    assert counted == pytest.approx(manifest[model.name]["conv_gflops"], rel=1e-3)


def test_sgemm_floor_is_measured():
    r = floor.sgemm_gflops(n=256, runs=3)
    assert 0 < r["median"] <= r["best"]


def test_wake_floor_pings_a_real_process_over_a_pty():
    r = floor.wake_round_trip(gap_s=0.002, pings=5)
    assert r["gap_ms"] == 2.0 and r["pings"] == 5
    for case in ("warm", "after_gap"):  # the echo came back: the round trip holds the write and the reply
        assert 0 < r[f"{case}_write_ms"] < r[f"{case}_rtt_ms"] < 2000
    with floor.PtyPing() as ping:  # blocks add up, as the bench pings between its loop rounds
        ping.ping(0.001, 3)
        ping.ping(0.003, 3)
        child = ping._child
        assert ping.summary()["pings"] == 6 and ping.summary()["gap_ms"] == 2.0
    assert child.returncode == 0  # closing this end stopped the echo process cleanly


def test_replay_capture_splits_side_by_side_and_wraps():
    sbs = np.zeros((8, 16, 3), np.uint8)
    sbs[:, 8:] = 200
    capture = replay_capture([SimFrame(sbs, "truth")])
    try:
        a, b = capture.next_frame(1.0), capture.next_frame(1.0)
    finally:
        capture.close()
    assert a.left.shape == (8, 8, 3) and a.left.max() == 0 and a.right.min() == 200
    assert b.seq == a.seq + 1 and b.truth == "truth"


def test_pin_cores_and_stats():
    before = os.sched_getaffinity(0)
    try:
        cores = pin_cores(1)
        assert os.sched_getaffinity(0) == set(cores) and len(cores) == 1
    finally:
        os.sched_setaffinity(0, before)
    s = stats([1.0, 2.0, 3.0, 4.0, 100.0])
    assert s["p50"] == 3.0 and s["n"] == 5 and s["p99"] > 90


def test_parse_size():
    assert parse_size("416") == (416, 416) and parse_size("384x640") == (384, 640)
    with pytest.raises(Exception, match="HxW"):
        parse_size("big")


def test_first_command_rss_is_the_childs_own_not_its_big_parents(cache, tmp_path):
    """Linux carries ru_maxrss across fork+exec; the child must report its own peak (VmHWM)."""
    frames = tmp_path / "frames.npy"
    np.save(frames, np.full((2, 720, 2560, 3), 90, np.uint8))
    ballast = np.ones((600, 1024, 1024), np.uint8)  # this process now holds 600 MB
    cmd = [sys.executable, "-m", "bench.first_command", "--model", str(cache / "base-n-128x128-fp32.onnx"),
           "--frames-file", str(frames), "--frames", "2"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert ballast.sum() > 0 and 50 < out["rss_mb"] < 500


def test_a_cached_shape_entry_with_its_map_is_reused_not_refused(cache, tmp_path):
    """build_shapes adds map50/eval to a manifest entry; the next build_one must read past them."""
    import shutil

    from bench.variants import _add_entry, build_one, read_manifest

    mine = tmp_path / "cache"
    shutil.copytree(cache, mine)
    name = "base-n-128x128-fp32.onnx"
    entry = read_manifest(mine)[name]
    _add_entry(mine, name, {**entry, "map50": 0.5, "map50_95": 0.25, "eval": "sim val seed 1000, 3 images"})
    mtime = (mine / name).stat().st_mtime_ns
    built = build_one(mine, "base", "n", (128, 128), "fp32")
    assert built.name == name and built.imgsz_hw == (128, 128)
    assert (mine / name).stat().st_mtime_ns == mtime  # reused, not exported again


def test_the_emulator_runs_as_its_own_process_and_stops_with_the_stages(cache):
    """The bench's MCU emulator is a process of its own (as the MCU is a device of its own); closing the stages
    stops it, and the link to it carries the frames' commands."""
    from bench.frames import render_frames
    from bench.pipeline import build_stages, run_frames
    from bench.cli import BenchError

    stages = build_stages(cache / "base-n-128x128-fp32.onnx", threads=1)
    proc = stages.emulator
    try:
        assert proc is not None and proc.poll() is None and stages.link.emulator is None  # not in this process
        run = run_frames(stages, replay_capture(render_frames(1, 1)), 3)
        assert run.frames == 3 and stages.link.stats.commands > 0 and stages.link.stats.timeouts == 0
        assert run.bare_ms == []
        # The floor, paired: one bare inference of the loop's own session after each frame, outside its spans
        paired = run_frames(stages, replay_capture(render_frames(1, 1)), 3, paired_bare=True)
        assert len(paired.bare_ms) == len(paired.bare_cpu_ms) == paired.frames == 3
        assert all(b > 0 for b in paired.bare_ms) and paired.wall_s < sum(paired.e2e_ms) / 1e3 + 0.5
        with pytest.raises(BenchError, match="paired bare inference needs the sequential loop"):
            run_frames(stages, replay_capture(render_frames(1, 1)), 1, overlap=True, paired_bare=True)
    finally:
        stages.close()
    assert proc.wait(timeout=5) is not None and stages.emulator is None
    with pytest.raises(BenchError, match="emulator must be 'process' or 'thread'"):
        build_stages(cache / "base-n-128x128-fp32.onnx", threads=1, emulator="fork")


def test_parse_size_refuses_a_side_the_models_stride_does_not_tile():
    with pytest.raises(Exception, match="multiple of 32"):
        parse_size("100")
    with pytest.raises(Exception, match="multiple of 32"):
        parse_size("384x600")


@pytest.mark.parametrize("argv, message", [
    (["--variants", "bogus", "--no-first-command"], "--variants: bogus is not one of base, ca, ghost"),
    (["--scales", "x"], "--scales: x is not one of n, s"),
    (["--precision", "fp16"], "--precision: fp16 is not one of fp32, int8"),
    (["--threads", "99"], "--threads 99: expected 1..64"),
    (["--render", "pyproject.toml"], "not a bench.json (not JSON"),
    (["--markdown", "x.md"], "--markdown x.md: needs --report DIR"),
    (["--render", "calib/default_sim_calib.json"], "not a bench.json written by `coldpick bench --report`"),
])
def test_bad_bench_options_are_one_line_before_anything_is_measured(argv, message):
    out = subprocess.run([sys.executable, "-m", "edge_runtime.cli", "bench", *argv], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert message in out.stderr and "bench: peers" not in out.stderr, out.stderr


def test_the_page_says_slower_when_int8_is_the_slower_one(tmp_path):
    """The INT8 rows of the headline: FP32 time over INT8 time is the speed-up; below 1 the page says slower."""
    from edge_runtime.cli import main

    saved = json.loads((ROOT / "docs" / "benchmarks" / "bench.json").read_text())
    saved["headline"]["int8_vs_fp32"] = {
        "384x640": {"fp32_p50": 17.4, "int8_p50": 19.9, "speedup": 0.874},
        "416x416": {"fp32_p50": 15.9, "int8_p50": 13.8, "speedup": 1.152},
    }
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(saved))
    page = tmp_path / "page.md"
    assert main(["bench", "--render", str(path), "--markdown", str(page)]) == 0
    text = page.read_text()
    assert "| INT8 vs FP32, trained weights at 384x640 | inference 1.14x slower (17.4 -> 19.9 ms) |" in text
    assert "| INT8 vs FP32, trained weights at 416x416 | 1.15x faster inference (15.9 -> 13.8 ms) |" in text
    assert "0.87x faster" not in text


def test_the_budget_is_judged_on_the_p50s_not_on_the_rounded_ratio(tmp_path):
    """19.29 / 17.53 is 1.1004: it prints as 1.100, and it is over the 10 % budget, which the page says."""
    from edge_runtime.cli import main

    saved = json.loads((ROOT / "docs" / "benchmarks" / "bench.json").read_text())
    for e2e, bare, verdict in ((19.29, 17.53, "NOT met"), (19.28, 17.53, "met")):
        saved["loop"]["e2e_ms"]["p50"], saved["headline"]["bare_infer_ms"]["p50"] = e2e, bare
        saved["headline"]["overhead_ratio"] = round(e2e / bare, 3)
        path, page = tmp_path / "bench.json", tmp_path / "page.md"
        path.write_text(json.dumps(saved))
        assert main(["bench", "--render", str(path), "--markdown", str(page)]) == 0
        text = page.read_text()
        assert f"ratio 1.100 ({(e2e / bare - 1) * 100:.2f} % over), so the 10% budget is {verdict} on this run" in text
