"""The localization benchmark: rectify + locate on synthetic scenes against the sim's exact face centres.

Each scene is a fresh stack (sim.stereo.synthesize) under fixed cold-store conditions. The boxes given to
the locate stage come from one of three sources, in LEFT RECTIFIED pixels:
  truth   the sim's visible box of each labelled carton: what the detector is trained to draw. It takes in
          every visible face of the carton (a top face below the camera, a side face at a row's end),
          and stops where something hides the carton.
  face    the front face's own outline (its four corners projected through the rectification), clipped to
          the image, for fronts at least 90 % visible: isolates the stereo part (disparity, triangulation,
          T_world_cam) from the box geometry.
  front   the sim's visible box of each carton's front face, for fronts at least 90 % visible: the label
          a front-face detector is trained on (sim.dataset's default; sim.truth `front_label`).
  model   an ONNX detector's boxes; each is matched to the labelled carton it overlaps most (IoU >= 0.5),
          by its `front` box when the model boxes front faces (metadata `boxes`), else by its `truth` box.
The error of a located face is its world position minus the true front-face centre (sim truth), reported
per world axis (X along the rail, Y toward the stack, Z up) and in 3D, per camera-distance band.

Methods: "box" and "sgbm" are edge_runtime.locate's, refined (sub-pixel plane, narrowed to the front face,
occlusion test); "box-wide" and "sgbm-wide" skip the narrowing (the box's own centre, as before it);
"box-coarse" is the cheap location the loop computes for every detection (the planner refines only its
target). Cost is timed per frame in wall ms and process CPU ms, and per detection in CPU ms; "loop" is
what the edge loop spends: coarse for every detection plus one full refine (the first located one stands in
for the planner's target).

    report = run_bench(BenchOptions(scenes=40, boxes=("truth", "face")))
    print("\\n".join(format_report(report)))
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from calib.calibfile import Calibration
from calib.errors import CalibrationError

BOX_SOURCES = ("truth", "face", "front", "model")
# Bench method name -> (edge_runtime.locate method, refine, narrow).
VARIANTS = {"box": ("box", True, True), "sgbm": ("sgbm", True, True), "box-wide": ("box", True, False),
            "sgbm-wide": ("sgbm", True, False), "box-coarse": ("box", False, True)}
AXES = ("X", "Y", "Z")
MATCH_IOU = 0.5
FACE_VISIBLE = 0.9  # "face" boxes: only fronts at least this visible (the rest is hidden by something)


@dataclass(frozen=True)
class BenchOptions:
    """What to run: scenes, conditions, locate methods and box sources."""

    scenes: int = 40
    seed: int = 1000  # scene seeds seed .. seed + scenes - 1 (training scenes use low seeds)
    distance_m: tuple[float, float] = (1.0, 2.5)  # camera to the stack's front, along world Y
    conditions: str = "cold"  # sim.effects.Conditions preset
    methods: tuple[str, ...] = ("box", "sgbm")
    boxes: tuple[str, ...] = ("truth", "face")
    bands_m: tuple[float, ...] = (1.0, 1.5, 2.0, 2.5)  # band edges on the true face centre's camera z
    model: str = ""  # ONNX model for boxes "model"
    rig: str = "zed2i"  # sim rig rendering the scenes: calib.sim_rig.RIGS
    calibration: str = ""  # calibration file the runtime uses (default: the rig's exact calibration)
    min_confidence: float = 0.7  # below it a match counts as not located (the CLI takes [planner] min_confidence)


@dataclass
class Sample:
    """One box located (or not) by one method."""

    method: str
    boxes: str
    scene_seed: int
    carton_id: int
    z_true_m: float
    ok: bool
    reason: str
    confidence: float
    err_world_m: list[float] | None = None  # located minus true face centre, world m; None when not located
    top_layer: bool = False  # the carton is in its stack's top layer (what the planner picks first)


def run_bench(options: BenchOptions, progress=None) -> dict:
    """Run the benchmark; returns a JSON-ready report (options, per-sample rows, summaries, timings)."""
    from calib.calibfile import load
    from calib.sim_rig import sim_calibration, sim_rig
    from edge_runtime.config import load_config
    from edge_runtime.locate import Locator
    from edge_runtime.rectify import Rectifier
    from sim.effects import Conditions
    from sim.scene import SceneConfig
    from sim.stereo import synthesize

    for m in options.methods:
        if m not in VARIANTS:
            raise CalibrationError(f"unknown locate method {m!r}; expected one of {', '.join(VARIANTS)}")
    for b in options.boxes:
        if b not in BOX_SOURCES:
            raise CalibrationError(f"unknown box source {b!r}; expected one of {', '.join(BOX_SOURCES)}")
    if options.scenes < 1:
        raise CalibrationError(f"--scenes must be at least 1, got {options.scenes}")
    rig = sim_rig(options.rig)
    cal = load(options.calibration, expect_image_size=rig.image_size) if options.calibration else sim_calibration(rig)
    rectifier = Rectifier(cal)
    locators = {m: Locator(cal, VARIANTS[m][0], z_range_m=(0.5, 4.0), min_confidence=options.min_confidence,
                           narrow=VARIANTS[m][2]) for m in options.methods}
    detector = None
    if "model" in options.boxes:
        from edge_runtime.detector import Detector

        if not options.model:
            raise CalibrationError("--boxes model needs --model PATH.onnx (e.g. models/weights/coldpick-all-n-384x640.onnx)")
        detector = Detector(options.model, threads=2)
        detector.warmup()
    loop_locator = _loop_locator(cal, options.boxes[0], detector)
    config = SceneConfig(distance_m=tuple(options.distance_m))
    conditions = Conditions.preset(options.conditions)
    samples: list[Sample] = []
    timings: dict[str, list[float]] = {"rectify": [], "detect": [], **{f"locate_{m}": [] for m in options.methods}}
    cpu: dict[str, list[float]] = {f"locate_{m}": [] for m in [*options.methods, "loop"]}  # process CPU ms/frame
    per_det: dict[str, list[float]] = {k: [] for k in cpu}  # and per detection
    counts = {"scenes": 0, "labelled": 0, "face_hidden": 0, "detections": 0, "unmatched_detections": 0}
    for i in range(options.scenes):
        seed = options.seed + i
        sample = synthesize(rig, seed, config, conditions)
        t0 = time.monotonic()
        left_rect, right_rect = rectifier.rectify(sample.left, sample.right)
        timings["rectify"].append((time.monotonic() - t0) * 1e3)
        labelled = [t for t in sample.truth if not t.left.ignore]
        top_layer = max((t.layer for t in sample.truth), default=0)
        counts["scenes"] += 1
        counts["labelled"] += len(labelled)
        if not labelled:
            continue
        truth_xyxy = np.array([_raw_box_to_rect(rectifier, t.left.xyxy_px) for t in labelled])
        fronts = np.array([t.left.front_label for t in labelled])
        front_xyxy = np.array([_raw_box_to_rect(rectifier, t.left.front_xyxy_px) if t.left.front_label
                               else np.full(4, np.nan) for t in labelled])
        z_true = np.array([t.face_centre_cam_m[2] for t in labelled])
        centre_world = np.array([t.face_centre_world_m for t in labelled])
        for source in options.boxes:
            if source == "truth":
                xyxy, which = truth_xyxy, np.arange(len(labelled))
            elif source == "front":
                which = np.flatnonzero(fronts)
                xyxy = front_xyxy[which].reshape(-1, 4)
            elif source == "face":
                owner = sample.render.left.owner
                faces = [_face_box_rect(cal, rig, sample.render.scene.carton(t.carton_id), owner) for t in labelled]
                counts["face_hidden"] += sum(f is None for f in faces)
                keep = np.array([f is not None for f in faces])
                which = np.nonzero(keep)[0]
                xyxy = np.array([f for f in faces if f is not None]).reshape(-1, 4)
            else:
                t0 = time.monotonic()
                dets, _timing = detector.detect(left_rect, conf_thres=0.25, iou_thres=0.45, max_det=100)
                timings["detect"].append((time.monotonic() - t0) * 1e3)
                which = _match(dets[:, :4], front_xyxy if detector.meta.boxes == "front-face" else truth_xyxy)
                counts["detections"] += len(dets)
                counts["unmatched_detections"] += int((which < 0).sum())
                xyxy, which = dets[which >= 0, :4], which[which >= 0]
            dets6 = np.column_stack([xyxy, np.ones(len(xyxy)), np.zeros(len(xyxy))]) if len(xyxy) else np.zeros((0, 6))
            for method, locator in locators.items():
                c0 = time.process_time()
                located = locator.locate(left_rect, right_rect, dets6, refine=VARIANTS[method][1])
                c1 = time.process_time()
                if source == options.boxes[0] and len(dets6):
                    timings[f"locate_{method}"].append(located.t_ms)
                    cpu[f"locate_{method}"].append((c1 - c0) * 1e3)
                    per_det[f"locate_{method}"].append((c1 - c0) * 1e3 / len(dets6))
                for k, j in enumerate(which):
                    err = located.xyz_world_m[k] - centre_world[j]
                    samples.append(Sample(method, source, seed, labelled[j].carton_id, float(z_true[j]),
                                          bool(located.ok[k]), located.reason[k], float(located.confidence[k]),
                                          [float(v) for v in err] if located.ok[k] else None,
                                          labelled[j].layer == top_layer))
            if source == options.boxes[0] and len(dets6):
                ms = _loop_cpu_ms(loop_locator, left_rect, right_rect, dets6)
                cpu["locate_loop"].append(ms)
                per_det["locate_loop"].append(ms / len(dets6))
        if progress:
            progress(i + 1, options.scenes)
    report = {
        "options": asdict(options),
        "calibration": cal.source,
        "counts": counts,
        "timings_ms": {k: _spread(v) for k, v in timings.items() if v},
        "cpu_ms": {k: {**_spread(v), "per_detection": _spread(per_det[k])} for k, v in cpu.items() if v},
        "loop_narrow": loop_locator.narrow,  # the front-face narrowing of the "loop" cost's refine
        "summary": summarize(samples, options),
        "coarse_bars": coarse_bars(samples),
        "samples": [asdict(s) for s in samples],
    }
    return report


def _loop_locator(cal: Calibration, source: str, detector) -> "Locator":
    """The loop's locator for boxes from `source` (the one the "loop" cost is timed on), built from the
    embedded config as run_cli.build_perception builds it (run_cli.loop_locator): the sim's whole-carton boxes
    stand for a whole-carton model's, its front and face boxes for a front-face model's."""
    from edge_runtime.config import load_config
    from edge_runtime.run_cli import loop_locator

    boxes = detector.meta.boxes if source == "model" else ("carton" if source == "truth" else "front-face")
    return loop_locator(load_config(), cal, boxes)


def _loop_cpu_ms(locator, left_rect, right_rect, dets6) -> float:
    """CPU ms of the loop's locate work on one frame: coarse for every box, then one full refine (with the
    frame's detections as its neighbours, as the edge loop passes them)."""
    c0 = time.process_time()
    coarse = locator.locate(left_rect, right_rect, dets6, refine=False)
    first = np.flatnonzero(coarse.ok)
    if len(first):
        locator.refine_one(left_rect, right_rect, dets6[first[0]], neighbours=dets6)
    return (time.process_time() - c0) * 1e3


COARSE_BARS = (0.3, 0.4, 0.5, 0.6, 0.7)
_BOX_UNUSABLE = ("cut-off", "too-small", "outside-image")  # no bar lets these through


def coarse_bars(samples: list[Sample]) -> list[dict]:
    """Where to set the loop's coarse bar ([planner] min_coarse_confidence), per box source.

    The loop chooses on coarse faces and refines only the one it picks, so a coarse bar that is too high
    hides cartons that would refine fine (a plain face matches worse coarse), and one too low costs refines
    that fail. Pairs each box's `box-coarse` confidence with its `box` (refined) result: for each bar, the
    refined-ok boxes it keeps and the refines it wastes. Needs both methods in --methods.
    """
    out = []
    for source in sorted({s.boxes for s in samples}):
        coarse = {(s.scene_seed, s.carton_id): s for s in samples if s.boxes == source and s.method == "box-coarse"}
        refined = {(s.scene_seed, s.carton_id): s for s in samples if s.boxes == source and s.method == "box"}
        pairs = [(coarse[k], refined[k]) for k in coarse.keys() & refined.keys() if coarse[k].reason not in _BOX_UNUSABLE]
        if not pairs:
            continue
        good = sum(r.ok for _c, r in pairs)
        rows = [{"bar": b, "kept": sum(r.ok and c.confidence >= b for c, r in pairs),
                 "wasted": sum((not r.ok) and c.confidence >= b for c, r in pairs)} for b in COARSE_BARS]
        out.append({"boxes": source, "boxes_paired": len(pairs), "refine_ok": good, "bars": rows})
    return out


def summarize(samples: list[Sample], options: BenchOptions) -> list[dict]:
    """Per (boxes, method) and per distance band: located share, reasons, error stats per axis and 3D (cm)."""
    out = []
    edges = list(options.bands_m)
    # "all" is the banded range (the acceptance range); faces nearer or farther get their own rows, and
    # "top" is the top layer's cartons within the banded range (the planner picks those first).
    bands = [(edges[0], edges[-1])] + list(zip(edges[:-1], edges[1:])) + [(0.0, edges[0]), (edges[-1], np.inf)]
    for source in options.boxes:
        for method in options.methods:
            rows = [s for s in samples if s.boxes == source and s.method == method]
            for k, (lo, hi) in enumerate([*bands, (edges[0], edges[-1])]):
                part = [s for s in rows if lo <= s.z_true_m < hi and (k < len(bands) or s.top_layer)]
                if k >= len(edges) and not part:
                    continue
                err = np.array([s.err_world_m for s in part if s.ok]).reshape(-1, 3) * 100.0  # cm
                name = "all" if k == 0 else "top" if k == len(bands) else (
                    f"<{lo:.1f}" if lo == 0 else f">{lo:.1f}" if hi == np.inf else f"{lo:.1f}-{hi:.1f}")
                entry = {"boxes": source, "method": method, "band_m": name,
                         "n": len(part), "located": int(len(err)), "reasons": _reasons(part)}
                if len(err):
                    norm = np.linalg.norm(err, axis=1)
                    entry["err3d_cm"] = _stats(norm)
                    for a, axis in enumerate(AXES):
                        entry[f"err{axis}_cm"] = _stats(np.abs(err[:, a]))
                        entry[f"bias{axis}_cm"] = float(np.mean(err[:, a]))
                out.append(entry)
    return out


def format_report(report: dict) -> list[str]:
    """The report as text lines: one table row per (boxes, method, band)."""
    o = report["options"]
    lines = [
        f"localization benchmark: {report['counts']['scenes']} scenes (seeds {o['seed']}..{o['seed'] + o['scenes'] - 1}), "
        f"stack at {o['distance_m'][0]}-{o['distance_m'][1]} m, conditions '{o['conditions']}', rig {o['rig']}, "
        f"{report['counts']['labelled']} labelled cartons, min confidence {o['min_confidence']}",
        f"calibration: {report['calibration']}",
        "error = |located - true front-face centre| in world axes (X rail, Y depth, Z up), cm: mean / median / p95; "
        f"'all' = true face distance {o['bands_m'][0]}-{o['bands_m'][-1]} m",
        f"{'boxes':<6} {'method':<10} {'band m':<8} {'located':>12}  {'3D':>17}  {'X':>17}  {'Y':>17}  {'Z':>17}",
    ]
    for e in report["summary"]:
        loc = f"{e['located']}/{e['n']}"
        if "err3d_cm" in e:
            cells = [_cell(e[k]) for k in ("err3d_cm", "errX_cm", "errY_cm", "errZ_cm")]
        else:
            cells = ["-"] * 4
        lines.append(f"{e['boxes']:<6} {e['method']:<10} {e['band_m']:<8} {loc:>12}  " + "  ".join(f"{c:>17}" for c in cells))
    for e in report["summary"]:
        if e["band_m"] in ("all", "top") and e["reasons"]:
            why = ", ".join(f"{k} {v}" for k, v in sorted(e["reasons"].items()))
            lines.append(f"not located ({e['boxes']}, {e['method']}{', top layer' if e['band_m'] == 'top' else ''}): {why}")
    c = report["counts"]
    if "face" in o["boxes"]:
        lines.append(f"face boxes: {c['face_hidden']} of {c['labelled']} labelled cartons left out (front face "
                     f"under {FACE_VISIBLE:.0%} visible, or under 6 px)")
    if c["detections"]:
        lines.append(f"model boxes: {c['detections']} detections, {c['unmatched_detections']} matched no labelled "
                     f"carton (IoU < {MATCH_IOU})")
    for e in report.get("coarse_bars", []):
        lines.append(f"coarse bar ({e['boxes']} boxes, {e['boxes_paired']} usable, {e['refine_ok']} refine ok): " + ", ".join(
            f"{r['bar']:.1f} keeps {r['kept']} wastes {r['wasted']}" for r in e["bars"]))
    t = report["timings_ms"]
    lines.append("per frame, ms (mean / p95): " + ", ".join(
        f"{k} {v['mean']:.1f} / {v['p95']:.1f}" for k, v in t.items()))
    lines.append("locate CPU ms (process time, mean): " + ", ".join(
        f"{k[len('locate_'):]} {v['mean']:.1f}/frame {v['per_detection']['mean']:.2f}/det"
        for k, v in report.get("cpu_ms", {}).items()) + "; loop = coarse for all + 1 refine"
        + {True: " (narrowed)", False: " (not narrowed)"}.get(report.get("loop_narrow"), ""))
    lines.append("paper (Wei et al. 2023, Table 5, real rig, per-model mean position error): 1.01-1.21 cm")
    return lines


def plot_report(report: dict, path) -> None:
    """Scatter of 3D error against distance, one panel per box source, a colour per method (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    o = report["options"]
    sources = o["boxes"]
    fig, axes = plt.subplots(1, len(sources), figsize=(5.5 * len(sources), 4.2), squeeze=False, sharey=True)
    for ax, source in zip(axes[0], sources):
        for method, colour in zip(o["methods"], ("tab:blue", "tab:orange")):
            rows = [s for s in report["samples"] if s["boxes"] == source and s["method"] == method and s["ok"]]
            z = [s["z_true_m"] for s in rows]
            e = [100 * float(np.linalg.norm(s["err_world_m"])) for s in rows]
            ax.scatter(z, e, s=9, alpha=0.6, color=colour, label=f"{method} (n={len(rows)})")
        ax.axhline(0.5, color="green", lw=1, ls="--", label="target mean 0.5 cm")
        ax.axhline(1.2, color="red", lw=1, ls=":", label="target p95 1.2 cm")
        ax.set_title(f"boxes: {source}")
        ax.set_xlabel("true face distance z (m)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("3D error of the face centre (cm)")
    fig.suptitle(f"locate on {report['counts']['scenes']} sim scenes, conditions '{o['conditions']}'")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- helpers ---------------------------------------------------------------------------------------

def _raw_box_to_rect(rectifier, xyxy_raw_px: np.ndarray) -> np.ndarray:
    """A raw left-image box (4,) -> the box around its outline in the left rectified image (4,)."""
    if rectifier.identity:
        return np.asarray(xyxy_raw_px, np.float64)
    x0, y0, x1, y1 = xyxy_raw_px
    t = np.linspace(0.0, 1.0, 17)
    outline = np.concatenate([np.column_stack([x0 + t * (x1 - x0), np.full_like(t, y0)]),
                              np.column_stack([x0 + t * (x1 - x0), np.full_like(t, y1)]),
                              np.column_stack([np.full_like(t, x0), y0 + t * (y1 - y0)]),
                              np.column_stack([np.full_like(t, x1), y0 + t * (y1 - y0)])])
    rect = rectifier.raw_to_rect_px(outline, "left")
    return np.array([*rect.min(axis=0), *rect.max(axis=0)])


def _face_box_rect(cal: Calibration, rig, carton, owner: np.ndarray | None = None) -> np.ndarray | None:
    """The carton's front-face outline in the left rectified image, clipped to it (4,).

    None when under 6 px, or when less than FACE_VISIBLE of the outline shows the carton in the left eye's
    owner buffer (raw pixels): a face half behind something is not what the box would be measuring.
    """
    import cv2

    from sim.rig import transform_points

    w, d, h = carton.size_m
    corners_world = transform_points(carton.T_world_carton, [[sx * w / 2, -d / 2, sz * h / 2]
                                                             for sx, sz in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    xyz_cam = rig.world_to_cam(corners_world, "left")
    if owner is not None:
        raw = rig.project(xyz_cam, "left")
        mask = np.zeros(owner.shape, np.uint8)
        cv2.fillConvexPoly(mask, np.round(raw * 16).astype(np.int32), 1, shift=4)
        inside = mask.astype(bool)
        if not inside.any() or float(np.mean(owner[inside] == carton.carton_id)) < FACE_VISIBLE:
            return None
    xyz_rect = xyz_cam @ cal.rect.R1.T
    uvw = xyz_rect @ cal.rect.P1[:, :3].T + cal.rect.P1[:, 3]
    uv = uvw[:, :2] / uvw[:, 2:3]
    width, height = cal.image_size
    box = np.array([max(uv[:, 0].min(), -0.5), max(uv[:, 1].min(), -0.5),
                    min(uv[:, 0].max(), width - 0.5), min(uv[:, 1].max(), height - 0.5)])
    if box[2] - box[0] < 6 or box[3] - box[1] < 6:
        return None
    return box


def _match(dets_xyxy: np.ndarray, truth_xyxy: np.ndarray) -> np.ndarray:
    """For each detection, the index of the truth box it overlaps most with IoU >= MATCH_IOU, else -1."""
    if not len(dets_xyxy) or not len(truth_xyxy):
        return np.full(len(dets_xyxy), -1)
    a, b = dets_xyxy[:, None, :], truth_xyxy[None, :, :]
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area = lambda x: (x[..., 2] - x[..., 0]) * (x[..., 3] - x[..., 1])  # noqa: E731
    iou = np.nan_to_num(inter / (area(a) + area(b) - inter + 1e-9), nan=0.0)  # NaN: a carton without that box
    best = iou.argmax(axis=1)
    return np.where(iou[np.arange(len(best)), best] >= MATCH_IOU, best, -1)


def _stats(values: np.ndarray) -> dict:
    return {"mean": float(np.mean(values)), "median": float(np.median(values)), "p95": float(np.percentile(values, 95)),
            "max": float(np.max(values))}


def _spread(ms: list[float]) -> dict:
    return {"mean": float(np.mean(ms)), "p95": float(np.percentile(ms, 95)), "n": len(ms)}


def _reasons(rows: list[Sample]) -> dict:
    out: dict[str, int] = {}
    for s in rows:
        if not s.ok:
            out[s.reason] = out.get(s.reason, 0) + 1
    return out


def _cell(s: dict) -> str:
    return f"{s['mean']:.2f}/{s['median']:.2f}/{s['p95']:.2f}"
