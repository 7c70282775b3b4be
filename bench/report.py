"""The bench report: bench.json (everything measured), two PNGs and the Markdown page built from them.

    write_report(result, Path("docs/benchmarks"), markdown=Path("docs/benchmarks.md"))
    # docs/benchmarks/bench.json, stages.png (latency histogram per stage), variants.png (variant bar chart)

The PNGs need matplotlib (the export extra); without it the JSON and Markdown are still written and the
page says the figures were skipped. `coldpick bench --render docs/benchmarks/bench.json` rebuilds the page
and figures from a saved JSON without measuring again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from bench.pipeline import STAGES

# Wei et al. 2023, Table 4 (RTX 3060 + Ryzen 7 5800H, PyTorch): 1000 frames in 31.645 s for base (31.6 ms a frame,
# Table 2's 31.6 FPS) and in 30.960 s for `all`.
PAPER_RTX3060_MS = 31.6
PAPER_RTX3060_ALL_MS = 31.0
REGENERATE = ("coldpick bench --build-variants --weights models/weights/coldpick-all-n-384x640.pt "
              "--shapes 384x640 640x640 416x416 --variant-runs 25 --report docs/benchmarks --markdown docs/benchmarks.md")


def write_report(result: dict[str, Any], out_dir: Path, markdown: Path | None = None) -> list[Path]:
    """Write bench.json, the PNGs and (if asked) the Markdown page; returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "bench.json"]
    (out_dir / "bench.json").write_text(json.dumps(result, indent=1))
    figures = _figures(result, out_dir)
    written += figures
    if markdown is not None:
        markdown.parent.mkdir(parents=True, exist_ok=True)
        markdown.write_text(render_markdown(result, out_dir, markdown, figures))
        written.append(markdown)
    return written


def _figures(result: dict[str, Any], out_dir: Path) -> list[Path]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib import ticker
    except ModuleNotFoundError:
        return []
    paths = [_stage_histograms(plt, ticker, result, out_dir / "stages.png")]
    if result.get("variants"):
        paths.append(_variant_bars(plt, result, out_dir / "variants.png"))
    return paths


def _stage_histograms(plt, ticker, result: dict[str, Any], path: Path) -> Path:
    loop = result["loop"]
    names = ["e2e", *STAGES]
    fig, axes = plt.subplots(3, 3, figsize=(12, 8.5))
    for ax, name in zip(axes.flat, names):
        ms = loop["samples_ms"][name]
        lo, hi = max(min(ms), 1e-3), max(max(ms), 1e-3)
        wide = hi > lo * 10  # a long tail: log bins, or the bulk is one bar
        ax.hist(ms, bins=np.geomspace(lo, hi * 1.0001, 40) if wide else 40,
                color="#d62728" if name == "e2e" else "#1f77b4")
        if wide:
            ax.set_xscale("log")
            ax.xaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(ticker.NullFormatter())
        # The lines from the samples themselves: the stats are rounded to 0.01 ms, and a stage of a few
        # microseconds (rectify of an already rectified pair) drew its p50 at 0.00, left of every sample.
        p50, p99 = np.percentile(ms, [50, 99])
        for value, style in ((p50, "-"), (p99, "--")):
            ax.axvline(value, color="black", linestyle=style, linewidth=1)
        digits = 2 if p50 >= 0.1 else 3
        ax.set_title(f"{'end-to-end' if name == 'e2e' else name}: p50 {p50:.{digits}f}, p99 {p99:.{digits}f} ms",
                     fontsize=10)
        ax.set_xlabel("ms per frame" + (" (log scale)" if wide else ""))
    fig.suptitle(f"coldpick loop on {loop['model']}, {loop['frames']} frames, "
                 f"{result['machine']['ort_threads']} threads on cores {result['machine']['cores_pinned']} "
                 f"(solid: p50, dashed: p99)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _variant_bars(plt, result: dict[str, Any], path: Path) -> Path:
    rows = result["variants"]
    groups = sorted({(r["scale"], tuple(r["imgsz_hw"])) for r in rows}, key=lambda g: (g[0], g[1][0] * g[1][1]))
    names = []
    for r in rows:
        if r["variant"] not in names:
            names.append(r["variant"])
    fig, axes = plt.subplots(1, len(groups), figsize=(max(3.2 * len(groups) + 1, 9), 4.8), squeeze=False)
    colors = {"fp32": "#1f77b4", "int8": "#ff7f0e"}
    for ax, (scale, hw) in zip(axes[0], groups):
        width = 0.4
        for j, prec in enumerate(("fp32", "int8")):
            xs, ys = [], []
            for i, v in enumerate(names):
                hit = [r for r in rows if (r["scale"], tuple(r["imgsz_hw"]), r["variant"], r["precision"]) ==
                       (scale, hw, v, prec)]
                if hit:
                    xs.append(i + (j - 0.5) * width)
                    ys.append(hit[0]["infer_ms"]["p50"])
            ax.bar(xs, ys, width, color=colors[prec], label=prec.upper())
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(names, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"{scale} @ {hw[1]}x{hw[0]}", fontsize=10)
        ax.set_ylabel("inference p50, ms")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].legend()
    fig.suptitle(f"ONNX Runtime inference p50 per variant, {result['machine']['ort_threads']} threads\n"
                 f"(random-init weights: latency depends on the shapes only)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _f(v: Any, nd: int = 1, unit: str = "") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, (int, float)):
        return f"{v:.{nd}f}{unit}"
    return str(v)


def _pct(a: float, b: float) -> str:
    return f"{(a / b - 1) * 100:+.0f}%"


def render_markdown(r: dict[str, Any], out_dir: Path, markdown: Path, figures: list[Path]) -> str:
    """The Markdown page (links relative to where it is written)."""
    rel = Path(os.path.relpath(out_dir, markdown.parent))
    h, m, loop = r["headline"], r["machine"], r["loop"]
    lines = [
        "# Benchmarks: the edge loop on 2 CPU cores",
        "",
        f"Written by `coldpick bench`; this page in the repository is regenerated with `{REGENERATE}` (the "
        f"`--build-variants` half needs the export extra; the timing half runs without torch). Raw numbers: "
        f"[{rel}/bench.json]({rel}/bench.json).",
        "",
        f"Measured {m['date_utc']} UTC on {m['cpu']}, pinned to cores {m['cores_pinned']} "
        f"(`sched_setaffinity`), ONNX Runtime {m['onnxruntime']} with {m['ort_threads']} intra-op threads, "
        f"OpenCV {m['opencv']}, numpy {m['numpy']}; the per-frame kernels {m.get('kernels', 'n/a')}. "
        f"Load average {m['loadavg_1m_at_start']} at the start and "
        f"{m.get('loadavg_1m_at_end', 'n/a')} at the end of the run. {m.get('note', '')}".rstrip(),
        "",
        "## Headline",
        "",
        "| figure | value |",
        "|---|---|",
        f"| model | `{h['model']}` |",
        f"| end-to-end p50 / p95 / p99 | {_f(h['e2e_ms']['p50'])} / {_f(h['e2e_ms']['p95'])} / "
        f"{_f(h['e2e_ms']['p99'])} ms |",
        f"| bare ONNX Runtime inference p50 / p99 | {_f(h['bare_infer_ms']['p50'])} / "
        f"{_f(h['bare_infer_ms']['p99'])} ms |",
        f"| overhead ratio (end-to-end p50 / bare p50) | {_f(h['overhead_ratio'], 3)} |",
        *([f"| to the command written, without the ACK's wait: p50 / p99, ratio | "
           f"{_f(h['to_write_ms']['p50'])} / {_f(h['to_write_ms']['p99'])} ms, "
           f"{_f(h['overhead_ratio_to_write'], 3)} |"] if h.get("to_write_ms") else []),
        f"| the same in CPU time (process CPU per frame / per bare inference, p50) | "
        f"{_f(h.get('cpu_overhead_ratio'), 3)} |",
        f"| sustained FPS (one frame at a time) | {_f(h['fps'])} |",
        f"| peak RSS of the loop process | {_f(h['rss_mb'], 0, ' MB')} |",
        f"| process start to first command | {_f(h['first_command_s'], 2, ' s')} |",
        f"| sgemm floor (numpy float32, best of 12) | {_f(h['sgemm_gflops'])} GFLOP/s |",
        *([f"| wake-up floor: a pty ping to a process asleep for one inference ({_f(h['wake_floor']['gap_ms'], 1)} ms), p50 "
           f"write / round trip | {_f(h['wake_floor']['after_gap_write_ms'], 3)} / "
           f"{_f(h['wake_floor']['after_gap_rtt_ms'], 3)} ms (back to back: "
           f"{_f(h['wake_floor']['warm_write_ms'], 3)} / {_f(h['wake_floor']['warm_rtt_ms'], 3)} ms) |"]
          if h.get("wake_floor") else []),
    ]
    if "s_all_int8_640" in h:
        s = h["s_all_int8_640"]
        lines.append(f"| s-scale `all`, INT8, 640x640: end-to-end p50 / p99 | {_f(s['e2e_p50'])} / "
                     f"{_f(s['e2e_p99'])} ms (paper, Table 4, RTX 3060: {PAPER_RTX3060_MS} ms a frame for base, "
                     f"{PAPER_RTX3060_ALL_MS} ms for all) |")
    for hw, q in (h.get("int8_vs_fp32") or {}).items():
        change = (f", mAP50-95 {q['map50_95_fp32']:.3f} -> {q['map50_95_int8']:.3f} ({q['map50_95_change']:+.3f})"
                  if "map50_95_change" in q else "")
        # speedup is FP32 time over INT8 time: below 1, INT8 is the slower one, and the page says so
        pace = (f"{q['speedup']:.2f}x faster inference" if q["speedup"] >= 1 else
                f"inference {1 / q['speedup']:.2f}x slower")
        lines.append(f"| INT8 vs FP32, trained weights at {hw} | {pace} "
                     f"({q['fp32_p50']:.1f} -> {q['int8_p50']:.1f} ms){change} |")
    if "calibrated" in h:
        c = h["calibrated"]
        lines.append(f"| with a real calibration ({c['rig']} sim rig): end-to-end p50 / p99, ratio | "
                     f"{_f(c['e2e_p50'])} / {_f(c['e2e_p99'])} ms, {_f(c['overhead_ratio'], 3)} |")
    lines += ["", _stage_section(r, rel, figures), _overhead_section(r), _calibrated_section(r), _overlap_section(r),
              _peer_section(r), _variant_section(r, rel, figures), _ghost_section(r), _shape_section(r),
              _first_command_section(r), _method_section()]
    return "\n".join(lines).rstrip() + "\n"


def _stage_section(r: dict[str, Any], rel: Path, figures: list[Path]) -> str:
    loop = r["loop"]
    out = ["## Per stage", "",
           f"{loop['frames']} timed frames ({r['options']['stacks']} sim stacks x {r['options']['per_stack']} noise "
           f"draws, replayed through the loop's Capture); {loop['detections_per_frame']} detections "
           f"and {loop['located_per_frame']} located faces per frame; {loop['moves']} MOVE_TO commands sent, "
           f"{loop['refused']} refused.", "",
           "| stage | p50 ms | p95 ms | p99 ms | share of e2e p50 |", "|---|---|---|---|---|"]
    e2e = loop["e2e_ms"]["p50"]
    for name in STAGES:
        s = loop["stage_ms"][name]
        out.append(f"| {name} | {_f(s['p50'], 2)} | {_f(s['p95'], 2)} | {_f(s['p99'], 2)} | "
                   f"{s['p50'] / e2e * 100:.1f}% |")
    s = loop["e2e_ms"]
    out.append(f"| **end-to-end** | **{_f(s['p50'], 2)}** | {_f(s['p95'], 2)} | {_f(s['p99'], 2)} | |")
    rf = loop.get("refine_ms") or {}
    if rf.get("n"):
        out.append(f"| refine, during the first move (not in end-to-end) | {_f(rf['p50'], 2)} | {_f(rf['p95'], 2)} | "
                   f"{_f(rf['p99'], 2)} | |")
    cpu = loop.get("cpu_ms") or {}
    if cpu:
        bare = r["peers"]["bare_ort"].get("cpu_ms", {})
        out += ["", "CPU time of the process (all its threads) per frame: what each span costs in work, whatever "
                "else runs on the machine. detect+coarse = letterbox + infer + nms + the coarse locate of every box; "
                "refine = the full locate of the carton the planner picks, while the pick's first move travels. "
                "The spans inside end-to-end (down to \"e2e of these frames\") are from frames of their own, after the timed "
                "ones: each CPU reading is a system call, and the timed frames read it only at their two ends "
                "(refine and e2e).", "",
                "| span | CPU ms p50 | p95 |", "|---|---|---|"]
        out += [f"| {k} | {_f(v.get('p50'), 2)} | {_f(v.get('p95'), 2)} |" for k, v in cpu.items()]
        if bare:
            out.append(f"| bare inference (peer) | {_f(bare.get('p50'), 2)} | {_f(bare.get('p95'), 2)} |")
    if any(p.name == "stages.png" for p in figures):
        out += ["", f"![latency histogram per stage]({rel}/stages.png)"]
    return "\n".join(out) + "\n"


def _overhead_section(r: dict[str, Any]) -> str:
    loop, h = r["loop"], r["headline"]
    e2e = loop["e2e_ms"]["p50"]
    others = sorted(((loop["stage_ms"][s]["p50"], s) for s in STAGES if s != "infer"), reverse=True)
    bare = h["bare_infer_ms"]["p50"]
    over_pct = (e2e / bare - 1) * 100  # from the p50s themselves, not the ratio rounded to 3 places
    met = over_pct <= 10.0
    beyond = e2e - bare
    text = [f"End-to-end p50 {e2e:.2f} ms against bare inference p50 {bare:.2f} ms: ratio "
           f"{h['overhead_ratio']:.3f} ({over_pct:.2f} % over), so the 10% budget is {'met' if met else 'NOT met'} "
           f"on this run. "
           f"The loop spends {beyond:.2f} ms beyond inference. The budget is a tenth of inference, so those "
           f"{beyond:.2f} ms fit it only where inference takes {10 * beyond:.0f} ms or more. On a faster or idler "
           f"host both shrink, inference the most, so the ratio rises (the 2-vCPU VM these pages are made on runs "
           f"inference at 15 ms in some hours and 34 ms in others; docs/notes/ has runs at both). "
           f"By stage p50 (medians do not add up exactly): " +
           ", ".join(f"{name} {ms:.2f} ms" for ms, name in others) + "."]
    if loop.get("to_write_ms", {}).get("n"):
        tw = loop["to_write_ms"]["p50"]
        text.append(f"The end-to-end span ends at the MCU's ACK of the frame's command; up to the command written "
                    f"to the port it is {tw:.1f} ms p50 (ratio {tw / h['bare_infer_ms']['p50']:.3f}), so the MCU's "
                    f"round trip (here the emulator process on a pty) is {e2e - tw:.2f} ms of it.")
    wake = r.get("wake_floor")
    if wake:
        text.append(f"Part of the link stage ({loop['stage_ms']['link']['p50']:.2f} ms p50) is the machine's, not "
                    f"the protocol's: the emulator has slept through the frame's inference, and a bare 20-byte ping "
                    f"over a pty to a process asleep for {wake['gap_ms']:.1f} ms costs "
                    f"{wake['after_gap_write_ms']:.3f} ms inside write() and {wake['after_gap_rtt_ms']:.3f} ms for "
                    f"the round trip (back to back: {wake['warm_write_ms']:.3f} and {wake['warm_rtt_ms']:.3f} ms), "
                    f"measured between the loop's rounds (bench.floor.PtyPing). A real MCU is another device, so on "
                    f"the edge box this wake-up is not the host's to pay, but a USB serial link has its own.")
    loc = loop["stage_ms"]["locate"]["p50"]
    if loop["detections_per_frame"]:
        text.append(f"Locate finds a coarse face for each of {loop['detections_per_frame']:.1f} detections a frame "
                    f"({loc:.2f} ms p50); the planner chooses on those.")
    rf = loop.get("refine_ms") or {}
    if rf.get("n"):
        what = ("the sub-pixel fit and the front-face narrowing" if loop.get("narrow", True) else
                "the sub-pixel fit; the model boxes front faces, so no narrowing")
        text.append(f"The chosen carton's refine ({what}, "
                    f"{loop.get('refined_per_frame', 0):.2f} cartons a frame, {rf['p50']:.1f} ms p50, {rf['p99']:.1f} "
                    f"ms p99) runs once the pick's first move is acknowledged, while the gantry travels to the "
                    f"carton, so it is not in the end-to-end span (at the configured "
                    f"{loop['travel_speed_m_s']:g} m/s, even a 10 cm move takes at least "
                    f"{100 / loop['travel_speed_m_s']:.0f} ms). In "
                    f"{loop.get('retargets', 0)} of {loop['moves']} frames the refine chose another carton (or none) "
                    f"than the coarse faces did: the loop then re-aims at the travel plane.")
    return "## What the loop costs beyond inference\n\n" + " ".join(text) + "\n"


def _calibrated_section(r: dict[str, Any]) -> str:
    """The loop with real remaps: the distorted sim rig's frames and its exact calibration."""
    c = r.get("loop_calibrated")
    if not c:
        return ""
    a = r["loop"]
    e2e, bare = c["e2e_ms"]["p50"], c["bare_infer_ms"]["p50"]
    whole = c["rectify_whole_ms"].get("p50")
    out = ["## With a real calibration", "",
           "The sim rig above is ideal: its raw frames are already rectified, so its calibration is the identity and "
           "rectify passes them through. A ZED 2i's raw side-by-side frames are not (lens distortion, the eyes not "
           "quite parallel), and on the edge box rectify then has real work. This run repeats the loop on the "
           "distorted sim rig (barrel distortion, toe-in, a vertical offset; `calib.sim_rig`) with its exact "
           f"calibration: {c['frames']} frames, {c['detections_per_frame']} detections and "
           f"{c['located_per_frame']} located faces a frame.", "",
           "| stage | ideal rig p50 ms | distorted rig p50 ms | p95 | p99 |", "|---|---|---|---|---|"]
    for name in STAGES:
        s = c["stage_ms"][name]
        out.append(f"| {name} | {_f(a['stage_ms'][name]['p50'], 2)} | {_f(s['p50'], 2)} | {_f(s['p95'], 2)} | "
                   f"{_f(s['p99'], 2)} |")
    out.append(f"| **end-to-end** | **{_f(a['e2e_ms']['p50'], 2)}** | **{_f(e2e, 2)}** | {_f(c['e2e_ms']['p95'], 2)} | "
               f"{_f(c['e2e_ms']['p99'], 2)} |")
    out += ["", f"End-to-end p50 {e2e:.1f} ms against bare inference p50 {bare:.1f} ms (after each of this "
            f"loop's frames): ratio {c['overhead_ratio']:.3f}, {e2e - bare:.2f} ms beyond inference. Remapping both "
            f"eyes whole, as `Rectifier.rectify` does, took {_f(whole, 2)} ms p50 a frame right after an inference. "
            "The loop does less (`Rectifier.rectify_lazy`): the rectify stage makes only the left eye at the "
            "detector's scale (the raw eye resized to the letterbox's size as the letterbox would, then remapped with maps "
            "made for that size), which the letterbox then takes as it is; with the detector at 1:2, as the shipped "
            "model is on 1280x720 eyes, the coarse stereo search reads that and the right eye at half size, "
            "remapped only where a box's strip is (inside the locate stage). Full resolution is remapped only "
            "where something reads it: small templates, and the refine of the chosen carton while the first move "
            "travels. `docs/notes/2026-12-22/probes/lazy_ab.py` swaps the lazy and the whole remap in one "
            "process.", ""]
    return "\n".join(out)


def _overlap_section(r: dict[str, Any]) -> str:
    if "loop_overlap" not in r:
        return ""
    a, b = r["loop"], r["loop_overlap"]
    better = b["fps"] > a["fps"] * 1.05 and b["e2e_ms"]["p50"] <= a["e2e_ms"]["p50"] * 1.05
    return "\n".join([
        "## Capture and rectify in a second thread?", "",
        "| mode | FPS | e2e p50 ms | e2e p99 ms | infer p50 ms |", "|---|---|---|---|---|",
        f"| one thread (the loop as shipped) | {_f(a['fps'])} | {_f(a['e2e_ms']['p50'])} | {_f(a['e2e_ms']['p99'])} | "
        f"{_f(a['stage_ms']['infer']['p50'])} |",
        f"| capture+rectify overlapped | {_f(b['fps'])} | {_f(b['e2e_ms']['p50'])} | {_f(b['e2e_ms']['p99'])} | "
        f"{_f(b['stage_ms']['infer']['p50'])} |", "",
        f"Overlapped: {_pct(b['fps'], a['fps'])} FPS, {_pct(b['e2e_ms']['p50'], a['e2e_ms']['p50'])} end-to-end "
        f"p50, {_pct(b['stage_ms']['infer']['p50'], a['stage_ms']['infer']['p50'])} inference p50. " +
        ("It helps on both counts here." if better else
         "It does not pay on 2 cores: capture and rectify (the ideal rig's pass-through) are a small share of a "
         "frame, the second thread "
         "competes with ONNX Runtime's two threads for the same cores, and a prefetched frame waits for the main "
         "thread, so it is older when it is used. The loop stays single-threaded."), ""])


def _peer_section(r: dict[str, Any]) -> str:
    out = ["## Peers (same ONNX file, same frames, same run)", "",
           "| peer | p50 ms | p99 ms | ratio | ratio means | detections per image |", "|---|---|---|---|---|---|"]
    ours = r["peers"]["bare_ort"].get("detections_per_image")
    for name, p in r["peers"].items():
        if p.get("error"):
            out.append(f"| {name} | n/a | n/a | n/a | could not run: {p['error']} | |")
            continue
        counts = p.get("detections_per_image") or []
        same = "coldpick's Detector" if name == "bare_ort" else (
            f"same as coldpick on {sum(a == b for a, b in zip(counts, ours or []))}/{len(counts)} images")
        out.append(f"| {name} | {_f(p['p50'], 2)} | {_f(p['p99'], 2)} | {_f(p['ratio'], 3)} | {p['ratio_means']} | "
                   f"{', '.join(map(str, counts))} ({same}) |")
    out += ["", "bare_ort is `session.run` alone of the loop's own session, on the input blob of the frame just run, "
            "after every frame of the loop (outside its spans), timed on the second of two runs in a row: the "
            "floor, sampled at the same moments as the frames (blocks of it between blocks of frames drifted "
            "with the VM's speed). opencv_dnn is "
            "`cv2.dnn.readNetFromONNX` + `blobFromImage` + `forward` + `NMSBoxes`. naive is the tutorial pipeline: "
            "default `InferenceSession`, new arrays and float64 maths every frame, NMS as a Python loop.", ""]
    return "\n".join(out)


def _variant_section(r: dict[str, Any], rel: Path, figures: list[Path]) -> str:
    rows = r.get("variants") or []
    if not rows:
        return "## Variants\n\nNot measured in this run (no variant cache; see `--build-variants`).\n"
    by_key = {(x["variant"], x["scale"], tuple(x["imgsz_hw"]), x["precision"]): x for x in rows}
    out = ["## Variants", "",
           "Randomly initialised weights exported by the real exporter (latency depends on the shapes, not the "
           f"values); INT8 is static QDQ calibrated on sim frames, Detect head in FP32. Inference only, "
           f"{r['options']['variant_frames']} runs each after warm-up. floor = GFLOPs at sgemm speed "
           f"({r['sgemm_gflops']['best']} GFLOP/s).", "",
           "| variant | scale | input HxW | precision | GFLOPs | p50 ms | p99 ms | FPS | floor ms | of floor | "
           "INT8 speed-up |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for x in rows:
        key = (x["variant"], x["scale"], tuple(x["imgsz_hw"]))
        speedup = ""
        if x["precision"] == "int8" and (*key, "fp32") in by_key:
            speedup = f"{by_key[(*key, 'fp32')]['infer_ms']['p50'] / x['infer_ms']['p50']:.2f}x"
        out.append(f"| {x['variant']} | {x['scale']} | {x['imgsz_hw'][0]}x{x['imgsz_hw'][1]} | {x['precision']} | "
                   f"{_f(x['gflops'], 2)} | {_f(x['infer_ms']['p50'], 1)} | {_f(x['infer_ms']['p99'], 1)} | "
                   f"{_f(x['fps'])} | {_f(x.get('floor_ms'), 1)} | {_f(x.get('fraction_of_floor'), 2)} | {speedup} |")
    if any(p.name == "variants.png" for p in figures):
        out += ["", f"![inference p50 per variant]({rel}/variants.png)"]
    return "\n".join(out) + "\n"


def _ghost_section(r: dict[str, Any]) -> str:
    prof = r.get("op_profile") or []
    if not prof:
        return ""
    rows = {p["model"].split("-")[0]: p for p in prof}
    out = ["## GhostConv: FLOPs against time", "",
           "ONNX Runtime's profiler, kernel time per inference grouped by kind of operation (FP32; GFLOP/s "
           "for the convs):", ""]
    kinds = []
    for p in prof:
        kinds += [k for k in p["kinds"] if k not in kinds]
    out.append("| kind | " + " | ".join(p["model"] for p in prof) + " |")
    out.append("|---|" + "---|" * len(prof))
    for k in kinds:
        cells = []
        for p in prof:
            c = p["kinds"].get(k)
            cells.append("" if c is None else f"{c['ms']:.2f} ms" + (f" @ {c['gflop_per_s']:.0f} GFLOP/s"
                                                                      if "gflop_per_s" in c else ""))
        out.append(f"| {k} | " + " | ".join(cells) + " |")
    out.append("| **model_run p50** | " + " | ".join(f"**{p['run_ms_p50']:.2f} ms**" for p in prof) + " |")
    base, ghost = rows.get("base"), rows.get("ghost")
    if base and ghost:
        gf = {p["model"]: sum(c.get("gflop", 0) for c in p["kinds"].values()) for p in prof}
        out += ["", f"Ghost has {_pct(gf[ghost['model']], gf[base['model']])} conv FLOPs and "
                f"{_pct(ghost['run_ms_p50'], base['run_ms_p50'])} time against base."]
    probe = rows.get("ghost@dw3")
    if probe and ghost:
        out.append(f"The 3x3 depthwise probe runs in {probe['run_ms_p50']:.2f} ms "
                   f"({_pct(probe['run_ms_p50'], ghost['run_ms_p50'])} against the 5x5 Ghost).")
    return "\n".join(out) + "\n"


def _shape_section(r: dict[str, Any]) -> str:
    rows = r.get("shapes") or []
    if not rows:
        return ""
    out = ["## Input shape (trained weights)", "",
           "A 16:9 frame letterboxed to a square input is mostly padding; a rectangular input exported with that "
           "shape (`coldpick export --imgsz H W`) skips it. mAP from `coldpick eval` on the sim validation set.",
           "", "| model | input HxW | precision | GFLOPs | infer p50 ms | p99 ms | mAP50 | mAP50-95 |",
           "|---|---|---|---|---|---|---|---|"]
    for x in sorted(rows, key=lambda x: (x["precision"], x["imgsz_hw"][0] * x["imgsz_hw"][1])):
        out.append(f"| {x['model']} | {x['imgsz_hw'][0]}x{x['imgsz_hw'][1]} | {x['precision']} | {_f(x['gflops'], 2)} "
                   f"| {_f(x['infer_ms']['p50'])} | {_f(x['infer_ms']['p99'])} | {_f(x.get('map50'), 3)} | "
                   f"{_f(x.get('map50_95'), 3)} |")
    return "\n".join(out) + "\n"


def _first_command_section(r: dict[str, Any]) -> str:
    fc = r.get("first_command")
    if not fc:
        return ""
    out = ["## Start to first command", "",
           "A fresh process (`python -m bench.first_command`), from the kernel's start time of the process to the "
           "ACK of the first MOVE_TO, with the frame already in memory as a camera would hold it:", "",
           "| part | s |", "|---|---|"]
    out += [f"| {k.replace('_', ' ')} | {v:.3f} |" for k, v in fc["breakdown_s"].items()]
    out += [f"| **total** | **{fc['first_command_s']:.3f}** |", "",
            f"Peak RSS of that process after {fc['frames']} more frames: {fc['rss_mb']:.0f} MB.", ""]
    return "\n".join(out)


def _method_section() -> str:
    return "\n".join([
        "## How it is measured", "",
        "- The loop's own parts, built as `coldpick run` builds them (bench/pipeline.py): Capture over rendered "
        "sim frames replayed like a side-by-side camera, Rectifier, Detector (letterbox, ONNX Runtime, NMS), "
        "Locator, the planner's target choice (the tool position from the MCU status its heartbeats and events "
        "keep, HostLink.known_status; a GET_STATUS when that is not fresh), and the host link to the firmware "
        "emulator over a real pty, which ACKs the pick's first MOVE_TO. The emulator runs as its own process "
        "(`coldpick emulator`), as the MCU is its own device.",
        "- End-to-end: from asking the capture for a frame to that ACK. Times are `time.monotonic()`.",
        "- Warm-up frames first; every timed frame is kept (no outlier trimming).",
        "- The emulator's mechanics run 1000x fast and waiting for a motion to end is outside the timed spans.", ""])
