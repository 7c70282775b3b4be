"""One bench run: pin the cores, render the frames, then time the loop, its peers, the variants and the shapes.

Everything here is torch-free (ONNX Runtime, OpenCV, numpy). The result is one JSON-able dict that
bench.report turns into Markdown and PNGs; `coldpick bench --json` prints its headline as the last line.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort

from bench import floor, peers
from bench.frames import render_frames, replay_capture, save_frames
from bench.pipeline import STAGES, Run, build_stages, run_frames
from bench.variants import read_manifest
from edge_runtime.capture import split_side_by_side
from edge_runtime.detector import Detector

log = logging.getLogger("coldpick.bench")

PERCENTILES = (50, 95, 99)
ROUNDS = 4  # the loop runs in this many blocks, each followed by a block of bare inference
WAKE_PINGS = 100  # pty pings per case for the wake-up floor, spread over the rounds
VARIANT_WARMUP = 3  # inferences before timing one file of the variant table (ORT settles after one or two)


@dataclass
class BenchOptions:
    """What to measure; the CLI fills it from its flags."""

    model: Path
    threads: int = 2
    frames: int = 200  # frames per loop run (after warm-up)
    warmup: int = 10
    variant_frames: int = 40  # inferences per model in the variant table
    peer_frames: int = 60
    stacks: int = 4  # distinct sim scenes in the frame set
    per_stack: int = 2
    cache: Path | None = None  # bench.variants cache; None: no variant table
    variants: tuple[str, ...] = ("base", "ca", "ghost", "all")
    scales: tuple[str, ...] = ("n", "s")
    sizes: tuple[tuple[int, int], ...] = ((320, 320), (416, 416), (640, 640))
    precisions: tuple[str, ...] = ("fp32", "int8")
    probes: bool = True  # include the @dw3 Ghost probes found in the cache
    overlap: bool = True  # also measure capture+rectify in a second thread
    first_command: bool = True  # measure start -> first command in a fresh process
    first_command_frames: int = 30  # frames that process runs after its first, for its RSS
    headline_e2e: tuple[str, str, tuple[int, int], str] | None = ("all", "s", (640, 640), "int8")
    calibration: Path | None = None
    calibrated: bool = True  # also run the loop on the distorted sim rig with its calibration (real remaps)
    profile_ops: bool = True  # the per-op breakdown behind the Ghost question
    machine_note: str = ""


def pin_cores(n: int) -> list[int]:
    """Pin every thread of this process (and the threads it starts later) to the first n allowed cores."""
    allowed = sorted(os.sched_getaffinity(0))
    cpus = set(allowed[:n])
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except OSError:
            pass  # a thread that ended meanwhile
    return sorted(cpus)


def stats(values: list[float], percentiles: tuple[int, ...] = PERCENTILES) -> dict[str, float]:
    """n, mean, and the percentiles of a list of milliseconds, rounded to 0.01."""
    arr = np.asarray(values, dtype=np.float64)
    if not len(arr):
        return {"n": 0}
    out = {"n": int(len(arr)), "mean": round(float(arr.mean()), 2)}
    out.update({f"p{p}": round(float(np.percentile(arr, p)), 2) for p in percentiles})
    return out


def machine(cores: list[int], threads: int) -> dict[str, Any]:
    """What the numbers were measured on, including how busy the machine was."""
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import cv2

    from edge_runtime import fastpath

    return {
        "cpu": model, "cores_pinned": cores, "ort_threads": threads, "cpus_online": os.cpu_count(),
        "kernels": fastpath.description,  # the compiled per-frame kernels, or the numpy/OpenCV reference
        "loadavg_1m_at_start": round(os.getloadavg()[0], 2), "python": platform.python_version(),
        "onnxruntime": ort.__version__, "opencv": cv2.__version__, "numpy": np.__version__,
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
    }


def _model_row(path: Path, threads: int, images: list[np.ndarray], n: int, warmup: int,
               sgemm_best: float) -> dict[str, Any]:
    bare = peers.BareOrt(path, images, threads, warmup)
    det = bare.detector
    props = dict(det.session.get_modelmeta().custom_metadata_map)
    ms = bare.run(n)
    s = stats(ms)
    gflops = floor.model_gflops(path, props)
    row = {"model": path.name, "variant": det.meta.variant, "scale": det.meta.scale,
           "imgsz_hw": list(det.meta.imgsz_hw), "precision": det.meta.precision, "infer_ms": s,
           "fps": round(1e3 / s["p50"], 1), "gflops": round(gflops, 3) if gflops is not None else None}
    if gflops is not None:
        row["floor_ms"] = round(gflops / sgemm_best * 1e3, 2)
        row["fraction_of_floor"] = round(row["floor_ms"] / s["p50"], 3)
    return row


def loop_run(model: Path, frames, opts: BenchOptions, overlap: bool = False, n: int | None = None,
             between=None, rounds: int = 1, paired_bare: bool = False) -> dict:
    """The loop's stages on `model`: warm-up frames, then timed frames in `rounds` blocks with `between()`
    called after each (so a peer measured there sees the same machine load); per-stage and e2e stats.

    paired_bare: a bare inference of the loop's own session after every frame (pipeline.run_frames), the
    floor the overhead ratio divides by: "bare_infer_ms" (and its samples, "samples_ms"["bare"])."""
    stages = build_stages(model, opts.threads, opts.calibration)
    capture = replay_capture(frames)
    n = n or opts.frames
    try:
        run_frames(stages, capture, opts.warmup, overlap=overlap)
        run = Run(overlap=overlap)
        for i in range(rounds):
            run.extend(run_frames(stages, capture, n * (i + 1) // rounds - n * i // rounds, overlap=overlap,
                                  paired_bare=paired_bare))
            if between is not None:
                between()
        span_cpu = {}
        if not overlap:  # the CPU time of each span, on frames of their own (its readings would sit in the spans)
            spans = run_frames(stages, capture, max(20, n // 4), cpu_spans=True)
            span_cpu = {k: v for k, v in spans.cpu_ms.items() if k != "refine"}
            span_cpu["e2e of these frames"] = span_cpu.pop("e2e")
    finally:
        capture.close()
        stages.close()
    return {
        "model": model.name, "overlap": overlap, "frames": run.frames, "fps": round(run.fps, 2),
        "boxes": stages.perception.detector.meta.boxes, "narrow": stages.perception.locator.narrow,
        "e2e_ms": stats(run.e2e_ms), "to_write_ms": stats(run.to_write_ms),
        "stage_ms": {s: stats(run.stage_ms[s]) for s in STAGES},
        # per-span CPU (and those frames' own end-to-end), then the timed frames' refine and end-to-end
        "cpu_ms": {s: stats(v) for s, v in (*span_cpu.items(), ("refine", run.cpu_ms["refine"]),
                                            ("e2e", run.cpu_ms["e2e"]))} if not overlap else {},
        "samples_ms": {"e2e": [round(v, 3) for v in run.e2e_ms],
                       **{s: [round(v, 3) for v in run.stage_ms[s]] for s in STAGES},
                       **({"bare": [round(v, 3) for v in run.bare_ms]} if run.bare_ms else {})},
        **({"bare_infer_ms": stats(run.bare_ms), "bare_cpu_ms": stats(run.bare_cpu_ms)} if run.bare_ms else {}),
        "detections_per_frame": round(run.detections / max(1, run.frames), 2),
        "located_per_frame": round(run.located / max(1, run.frames), 2),
        "refined_per_frame": round(run.refined / max(1, run.frames), 2),
        "refine_ms": stats(run.refine_ms), "retargets": run.retargets,
        "travel_speed_m_s": stages.config.planner.travel_speed_m_s,
        "moves": run.moves, "refused": run.refused, "open_s": {k: round(v, 3) for k, v in stages.open_s.items()},
    }


def calibrated_loop(opts: BenchOptions) -> dict:
    """The loop on frames of the distorted sim rig (barrel distortion, toe-in: what a ZED 2i's raw frames need)
    with the rig's exact calibration, so rectify does real work, as on the edge box; with a bare inference after
    each frame (the ratio's floor), and a whole-pair remap (Rectifier.rectify, what the loop avoids) timed
    between its rounds."""
    from calib.sim_rig import sim_calibration, sim_rig
    from edge_runtime.rectify import Rectifier

    frames = render_frames(opts.stacks, opts.per_stack, rig="distorted")
    calibration = sim_calibration(sim_rig("distorted"))
    rectifier = Rectifier(calibration)
    bare = peers.BareOrt(opts.model, [f.left for f in frames], opts.threads, opts.warmup)
    whole: list[float] = []

    def between() -> None:
        for f in frames[:4]:  # right after an inference, as the loop would remap
            t = time.monotonic()
            rectifier.rectify(*split_side_by_side(f.side_by_side))
            whole.append((time.monotonic() - t) * 1e3)
            bare.run(1)

    with tempfile.TemporaryDirectory() as tmp:
        path = calibration.save(Path(tmp) / "distorted_sim_calib.json")
        cal_opts = dataclasses.replace(opts, calibration=path)
        loop = loop_run(opts.model, frames, cal_opts, n=max(20, opts.frames // 2), between=between, rounds=ROUNDS,
                        paired_bare=True)
    loop["rig"] = "distorted"
    loop["rectify_whole_ms"] = stats(whole)
    loop["overhead_ratio"] = round(loop["e2e_ms"]["p50"] / loop["bare_infer_ms"]["p50"], 3)
    return loop


def first_command(model: Path, frames, threads: int, n_frames: int = 30) -> dict:
    """Start a fresh Python process that runs the loop for n_frames; its start-to-first-command time and RSS."""
    with tempfile.TemporaryDirectory() as tmp:
        path = save_frames(frames[:2], Path(tmp) / "first_command_frames.npy")
        cmd = [sys.executable, "-m", "bench.first_command", "--model", str(model), "--frames-file", str(path),
               "--threads", str(threads), "--frames", str(n_frames)]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"bench.first_command failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def cache_models(opts: BenchOptions) -> list[dict]:
    """The cached variant files that match the selection, in table order."""
    if opts.cache is None:
        return []
    entries = read_manifest(opts.cache)
    chosen = []
    for e in entries.values():
        base = e["variant"].partition("@")[0]
        probe = "@" in e["variant"]
        if e["weights"].startswith("random-init") and (base in opts.variants) and e["scale"] in opts.scales \
                and tuple(e["imgsz_hw"]) in opts.sizes and e["precision"] in opts.precisions \
                and (opts.probes or not probe) and (opts.cache / e["name"]).is_file():
            chosen.append(e)
    order = {v: i for i, v in enumerate(opts.variants)}
    chosen.sort(key=lambda e: (e["scale"], e["imgsz_hw"][0] * e["imgsz_hw"][1], e["precision"],
                               order[e["variant"].partition("@")[0]], e["variant"]))
    return chosen


def shape_models(opts: BenchOptions) -> list[dict]:
    """Cache entries exported from trained weights at other input shapes (with their mAP, if measured);
    of the weights exported, only the most recently built ones."""
    if opts.cache is None:
        return []
    trained = [e for e in read_manifest(opts.cache).values()
               if not e["weights"].startswith("random-init") and (opts.cache / e["name"]).is_file()]
    if not trained:
        return []
    newest = max(trained, key=lambda e: (opts.cache / e["name"]).stat().st_mtime)["weights"]
    return [e for e in trained if e["weights"] == newest]


def run_bench(opts: BenchOptions, progress=lambda msg: None) -> dict[str, Any]:
    """Measure everything `opts` asks for and return the report dict."""
    t_start = time.monotonic()
    cores = pin_cores(opts.threads)
    result: dict[str, Any] = {"machine": machine(cores, opts.threads), "options": _options_dict(opts)}
    progress(f"pinned to cores {cores}; rendering {opts.stacks * opts.per_stack} sim frames")
    frames = render_frames(opts.stacks, opts.per_stack)
    lefts = [f.left for f in frames]
    progress("sgemm floor")
    result["sgemm_gflops"] = floor.sgemm_gflops()
    sgemm = result["sgemm_gflops"]["best"]

    progress(f"loop on {opts.model.name}: {opts.frames} frames, each followed by a bare inference")
    bare = peers.BareOrt(opts.model, lefts, opts.threads, opts.warmup)
    gap_s = float(np.median(bare.run(20))) / 1e3  # the wake-up floor's gap: one inference
    with floor.PtyPing() as wake:
        def between() -> None:  # after each loop round: the wake-up floor
            wake.ping(gap_s, WAKE_PINGS // ROUNDS)

        loop = loop_run(opts.model, frames, opts, between=between, rounds=ROUNDS, paired_bare=True)
        result["wake_floor"] = wake.summary()
    result["loop"] = loop
    if opts.calibrated:
        progress("loop on the distorted sim rig with its calibration: real remaps")
        result["loop_calibrated"] = calibrated_loop(opts)
    if opts.overlap:
        progress("loop with capture+rectify overlapped in a second thread")
        result["loop_overlap"] = loop_run(opts.model, frames, opts, overlap=True)

    progress("peers: bare ONNX Runtime, OpenCV DNN, naive")
    ours = peers.detections_per_image(
        lambda img: bare.detector.detect(img, conf_thres=0.25, iou_thres=0.45)[0], lefts)
    peer_ms = {
        "bare_ort": (loop["samples_ms"]["bare"], ours),  # paired with the loop's frames (pipeline.run_frames)
        "opencv_dnn": _or_error(lambda: peers.opencv_dnn(opts.model, lefts, opts.peer_frames, opts.warmup,
                                                         opts.threads)),
        "naive": peers.naive(opts.model, lefts, opts.peer_frames, opts.warmup),
    }
    result["peers"] = _peer_table(peer_ms, loop)
    result["peers"]["bare_ort"]["cpu_ms"] = loop["bare_cpu_ms"]
    result["shipped"] = _model_row(opts.model, opts.threads, lefts, opts.variant_frames, opts.warmup, sgemm)

    models = cache_models(opts)
    result["variants"] = []
    for i, entry in enumerate(models):
        progress(f"variant {i + 1}/{len(models)}: {entry['name']}")
        row = _model_row(opts.cache / entry["name"], opts.threads, lefts, opts.variant_frames, VARIANT_WARMUP,
                         sgemm)
        row["variant"] = entry["variant"]  # the metadata of a @dw3 probe names the variant it was built from
        result["variants"].append(row)

    result["shapes"] = []
    for entry in shape_models(opts):
        progress(f"shape {entry['name']}")
        row = _model_row(opts.cache / entry["name"], opts.threads, lefts, opts.variant_frames, opts.warmup, sgemm)
        row.update({k: entry[k] for k in ("map50", "map50_95", "eval") if k in entry})
        result["shapes"].append(row)

    if opts.headline_e2e and opts.cache is not None:
        v, s, hw, p = opts.headline_e2e
        from bench.variants import file_name

        path = opts.cache / file_name(v, s, hw, p)
        if path.is_file():
            progress(f"loop on {path.name} (the paper's comparison)")
            result["headline_loop"] = loop_run(path, frames, opts, n=max(20, opts.frames // 4))

    if opts.profile_ops and models:
        from bench.opprofile import ghost_breakdown

        progress("per-op profile: base vs ghost vs ghost@dw3")
        result["op_profile"] = ghost_breakdown(opts.cache, lefts[0], opts.threads)

    if opts.first_command:
        progress("start to first command, in a fresh process")
        result["first_command"] = first_command(opts.model, frames, opts.threads, opts.first_command_frames)

    result["headline"] = headline(result)
    result["machine"]["loadavg_1m_at_end"] = round(os.getloadavg()[0], 2)
    result["machine"]["note"] = opts.machine_note
    result["seconds"] = round(time.monotonic() - t_start, 1)
    return result


def _or_error(fn):
    try:
        return fn()
    except Exception as exc:  # a peer runtime that cannot load the model is a result, not a crash
        return {"error": f"{type(exc).__name__}: {str(exc).strip().splitlines()[0][:200]}"}


def _peer_table(peer_ms: dict[str, Any], loop: dict) -> dict[str, dict]:
    """Each peer's p50 and its ratio to the coldpick span it does the same work as."""
    detect_p50 = float(np.median(np.add(np.add(loop["samples_ms"]["letterbox"], loop["samples_ms"]["infer"]),
                                        loop["samples_ms"]["nms"])))
    e2e_p50 = loop["e2e_ms"]["p50"]
    out = {}
    for name, timed in peer_ms.items():
        if isinstance(timed, dict):
            out[name] = {"p50": None, "ratio": None, **timed}
            continue
        ms, counts = timed
        s = stats(ms)
        if name == "bare_ort":
            out[name] = {"p50": s["p50"], "p99": s["p99"], "ratio": round(e2e_p50 / s["p50"], 3),
                         "ratio_means": "coldpick end-to-end p50 / bare inference p50"}
        else:
            out[name] = {"p50": s["p50"], "p99": s["p99"], "ratio": round(s["p50"] / detect_p50, 3),
                         "ratio_means": "peer p50 / coldpick letterbox+infer+nms p50 (per frame)",
                         "coldpick_detect_p50": round(detect_p50, 2)}
        out[name]["detections_per_image"] = counts
    return out


def headline(r: dict[str, Any]) -> dict[str, Any]:
    """The figures `--json` prints as its last line."""
    loop = r["loop"]
    bare = r["peers"]["bare_ort"]["p50"]
    h = {
        "model": loop["model"],
        "e2e_ms": {k: loop["e2e_ms"][k] for k in ("p50", "p95", "p99")},
        "bare_infer_ms": {"p50": bare, "p99": r["peers"]["bare_ort"]["p99"]},
        "overhead_ratio": round(loop["e2e_ms"]["p50"] / bare, 3),
        # The same up to the command written (no ACK wait); older bench.json files have no to_write_ms.
        "to_write_ms": {k: loop["to_write_ms"][k] for k in ("p50", "p99")} if "to_write_ms" in loop else None,
        "overhead_ratio_to_write": round(loop["to_write_ms"]["p50"] / bare, 3) if "to_write_ms" in loop else None,
        "cpu_overhead_ratio": _cpu_ratio(r),
        "fps": loop["fps"],
        "rss_mb": r.get("first_command", {}).get("rss_mb"),
        "first_command_s": r.get("first_command", {}).get("first_command_s"),
        "peers": {k: {"p50": v["p50"], "ratio": v["ratio"]} for k, v in r["peers"].items()},
        "sgemm_gflops": r["sgemm_gflops"]["best"],
        "wake_floor": r.get("wake_floor"),  # older bench.json files have none
    }
    if "loop_calibrated" in r:
        c = r["loop_calibrated"]
        h["calibrated"] = {"rig": c["rig"], "e2e_p50": c["e2e_ms"]["p50"], "e2e_p99": c["e2e_ms"]["p99"],
                           "bare_infer_p50": c["bare_infer_ms"]["p50"], "overhead_ratio": c["overhead_ratio"],
                           "rectify_p50": c["stage_ms"]["rectify"]["p50"], "locate_p50": c["stage_ms"]["locate"]["p50"],
                           "rectify_whole_p50": c["rectify_whole_ms"].get("p50")}
    if "loop_overlap" in r:
        h["overlap"] = {"e2e_p50": r["loop_overlap"]["e2e_ms"]["p50"], "fps": r["loop_overlap"]["fps"]}
    h.update(int8_vs_fp32(r.get("shapes") or []))
    if "headline_loop" in r:
        hl = r["headline_loop"]
        h["s_all_int8_640"] = {"model": hl["model"], "e2e_p50": hl["e2e_ms"]["p50"], "e2e_p99": hl["e2e_ms"]["p99"],
                               "paper_rtx3060_ms": 31.6}
    return h


def _cpu_ratio(r: dict[str, Any]) -> float | None:
    """Process CPU per frame of the loop over that of one bare inference (p50s): the overhead in work done."""
    loop_cpu = r["loop"].get("cpu_ms", {}).get("e2e", {}).get("p50")
    bare_cpu = r["peers"]["bare_ort"].get("cpu_ms", {}).get("p50")
    return round(loop_cpu / bare_cpu, 3) if loop_cpu and bare_cpu else None


def int8_vs_fp32(shapes: list[dict]) -> dict[str, Any]:
    """INT8 against FP32 of the trained weights at each shape both were measured at: speed-up and mAP change."""
    out = {}
    for fp in (x for x in shapes if x["precision"] == "fp32"):
        q = next((x for x in shapes if x["precision"] == "int8" and x["imgsz_hw"] == fp["imgsz_hw"]), None)
        if q is None:
            continue
        key = f"{fp['imgsz_hw'][0]}x{fp['imgsz_hw'][1]}"
        row = {"fp32_p50": fp["infer_ms"]["p50"], "int8_p50": q["infer_ms"]["p50"],
               "speedup": round(fp["infer_ms"]["p50"] / q["infer_ms"]["p50"], 3)}
        for m in ("map50", "map50_95"):
            if fp.get(m) is not None and q.get(m) is not None:
                row[f"{m}_fp32"], row[f"{m}_int8"] = fp[m], q[m]
                row[f"{m}_change"] = round(q[m] - fp[m], 4)
        out[key] = row
    return {"int8_vs_fp32": out} if out else {}


def _options_dict(opts: BenchOptions) -> dict[str, Any]:
    d = dict(opts.__dict__)
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}


def peak_rss_mb() -> float:
    """Peak resident set size of this process, MB."""
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)

