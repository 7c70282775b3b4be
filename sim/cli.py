"""The synthetic cold-store warehouse: training data, preview sheets, single scenes and a speed benchmark.

Scenes are stacked cartons on pallets or in rack bays, 0.8-3 m in front of a ZED 2i-like stereo rig,
with hard negatives (crates, sacks, wrapped goods, loose labels, film, rack steel) and cold-store
conditions (frost haze, low light, glare, condensation, motion blur, sensor noise). Everything is
deterministic from the seed.

examples:
  coldpick sim dataset --out data/sim --train 2000 --val 200 --seed 1 --workers 2
  coldpick sim dataset --out data/sim640 --train 4000 --val 400 --width 640    # faster, 640x360
  coldpick sim preview --out docs/sim_preview.png
  coldpick sim render --seed 7 --out /tmp/scene7 --conditions harsh           # left/right PNG, depth, truth
  coldpick sim bench --frames 60                                              # stereo pairs per second
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from edge_runtime.argtypes import SEED_MAX, int_in
from sim.errors import SimError

log = logging.getLogger("coldpick.sim")

RENDER_DOC = """Render one scene as the rig sees it and write everything known about it into a folder:
  left.png, right.png            the stereo pair (1280x720, rectified), cold-store conditions applied
  depth_left_m.npy, ..._right    z per pixel in that eye's camera frame, metres (inf where nothing is)
  truth.json                     the rig's true calibration, the conditions, and per carton: its box and
                                 ignore flag in each eye, the grasp point in camera and world frames, the normal

examples:
  coldpick sim render --seed 7 --out /tmp/scene7                        # conditions sampled from the seed
  coldpick sim render --seed 7 --out /tmp/scene7-clean --conditions ideal   # no effects: the clean render
"""

BENCH_DOC = """Time the renderer on one core (OpenCV pinned to one thread), in CPU seconds, so the figure holds on a
shared machine; wall time is printed beside it.

  live stream   what `--source sim` delivers: the stack's clean render is cached, each frame draws new
                sensor noise for both eyes (the issue asks for >= 15 pairs/s at 1280x720)
  first frame   rendering both eyes of the stack; the same cost is paid once after every pick
  fresh scene   a new random scene, both eyes, random conditions (what `sim dataset` pays per image,
                left eye only there)

example:
  coldpick sim bench --frames 100 --scenes 5 --json /tmp/sim_bench.json
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sim_command", metavar="<sim command>")

    p = sub.add_parser("dataset", help="write a YOLO-format training set (images/, labels/, data.yaml)",
                       description=_doc("sim.dataset"), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="output folder (new, empty, or an earlier sim dataset)")
    p.add_argument("--train", type=int, required=True, metavar="N", help="number of training images")
    p.add_argument("--val", type=int, required=True, metavar="M", help="number of validation images")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=0, help="dataset seed (default 0)")
    p.add_argument("--width", type=int, default=1280, help="image width, 16:9 (default 1280 = the ZED 2i's HD)")
    p.add_argument("--format", choices=("jpg", "png"), default="jpg", help="image format (default jpg, quality 92)")
    p.add_argument("--boxes", choices=("front", "carton"), default="front",
                   help="what a label boxes: the visible front face (default; the face the gripper takes) or the "
                        "whole visible carton")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1); output is identical")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(_run=_dataset)

    p = sub.add_parser("preview", help="write a contact sheet of rendered scenes with their truth drawn",
                       description=_doc("sim.preview"), formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="examples:\n  coldpick sim preview --out docs/sim_preview.png\n"
                              "  coldpick sim preview --out /tmp/sheet.png --seed 100 --tiles 6   # other scenes")
    p.add_argument("--out", required=True, type=Path, help="PNG to write, e.g. docs/sim_preview.png")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=0, help="first scene seed (default 0)")
    p.add_argument("--tiles", type=int, default=9, help="annotated frames below the stereo row (default 9)")
    p.set_defaults(_run=_preview)

    p = sub.add_parser("render", help="render one scene: left/right PNG, depth (.npy, metres) and truth JSON",
                       description=RENDER_DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="folder to write into")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=0, help="scene seed")
    p.add_argument("--conditions", default="random",
                   help="ideal, clear, cold, harsh, or random (sampled from the seed; default)")
    p.set_defaults(_run=_render)

    p = sub.add_parser("bench", help="measure rendering speed on one core: the live (cached) stream and fresh scenes",
                       description=BENCH_DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=60, help="live frames to time (default 60)")
    p.add_argument("--scenes", type=int, default=5, help="fresh scenes to time (default 5)")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=0)
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.set_defaults(_run=_bench)


def main(args: argparse.Namespace) -> int:
    run = getattr(args, "_run", None)
    if run is None:
        raise SimError("name a sim command: dataset, preview, render or bench (see coldpick sim --help)")
    return run(args)


def _doc(module: str) -> str:
    import importlib

    return (importlib.import_module(module).__doc__ or "").strip()


def _dataset(args) -> int:
    from sim.dataset import DatasetSpec, write_dataset

    if args.workers < 1:
        raise SimError(f"--workers must be at least 1, got {args.workers}")
    spec = DatasetSpec(args.out, args.train, args.val, args.seed, args.width, args.format, boxes=args.boxes)
    manifest = write_dataset(spec, workers=args.workers, progress=not args.no_progress)
    s = manifest["splits"]
    print(f"wrote {s['train']['images']} train + {s['val']['images']} val images to {args.out} "
          f"({s['train']['labels'] + s['val']['labels']} {manifest['label_boxes']} labels, "
          f"{s['train']['ignored'] + s['val']['ignored']} visible cartons left unlabelled) "
          f"in {manifest['render_s']:.1f} s; data.yaml: {Path(args.out) / 'data.yaml'}")
    return 0


def _preview(args) -> int:
    import cv2

    from sim.preview import contact_sheet
    from sim.rig import StereoRig

    if args.tiles < 1:
        raise SimError(f"--tiles must be at least 1, got {args.tiles}")
    if args.out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise SimError(f"--out must name a .png (or .jpg) file, got {args.out}")
    _make_folder(args.out.parent)
    sheet = contact_sheet(StereoRig.zed2i(), seed=args.seed, tiles=args.tiles)
    _write_png(args.out, sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


def _make_folder(path: Path) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SimError(f"cannot create the folder {path}: {exc.strerror}") from None


def _write_png(path: Path, image: np.ndarray, params=()) -> None:
    import cv2

    try:
        ok = cv2.imwrite(str(path), image, list(params))
    except cv2.error:
        ok = False
    if not ok:
        raise SimError(f"could not write {path} (is the folder writable, and does the name end in .png?)")


def _conditions(name: str):
    from sim.effects import Conditions

    return None if name == "random" else Conditions.preset(name)


def _render(args) -> int:
    from sim.rig import StereoRig
    from sim.stereo import synthesize

    conditions = _conditions(args.conditions)
    _make_folder(args.out)
    rig = StereoRig.zed2i()
    sample = synthesize(rig, args.seed, conditions=conditions)
    _write_png(args.out / "left.png", sample.left)
    _write_png(args.out / "right.png", sample.right)
    np.save(args.out / "depth_left_m.npy", sample.render.left.depth_m)
    np.save(args.out / "depth_right_m.npy", sample.render.right.depth_m)
    from dataclasses import asdict

    truth = {
        "seed": args.seed,
        "rig": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in rig.true_calibration().items()},
        "conditions": asdict(sample.conditions),
        "cartons": [t.as_dict() for t in sample.truth],
    }
    (args.out / "truth.json").write_text(json.dumps(truth, indent=1))
    labelled = sum(not t.left.ignore for t in sample.truth)
    print(f"wrote {args.out}/left.png, right.png, depth_*_m.npy, truth.json: {labelled} labelled cartons "
          f"of {len(sample.truth)}")
    return 0


def _bench(args) -> int:
    import cv2

    from sim.live import LiveStack
    from sim.rig import StereoRig
    from sim.stereo import synthesize

    if args.frames < 1 or args.scenes < 1:
        raise SimError(f"--frames and --scenes must be at least 1, got {args.frames} and {args.scenes}")
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # the figure the issue asks for is per core
    try:
        figures = _bench_figures(args, StereoRig.zed2i(), synthesize, LiveStack)
    finally:
        cv2.setNumThreads(threads)
    f = figures
    print(f"one core, {f['image_size'][0]}x{f['image_size'][1]} per eye; CPU time (wall time on this machine):")
    print(f"  live stream, new noise on the cached render: {1000 * f['live_frame_cpu_s']:.1f} ms/pair = "
          f"{f['live_pairs_per_s']:.1f} pairs/s ({1000 * f['live_frame_wall_s']:.1f} ms wall)")
    print(f"  live stream, first frame (render both eyes): {1000 * f['live_first_frame_cpu_s']:.0f} ms "
          f"({1000 * f['live_first_frame_wall_s']:.0f} ms wall); frame after a pick: "
          f"{1000 * f['live_after_pick_cpu_s']:.0f} ms ({1000 * f['live_after_pick_wall_s']:.0f} ms wall)")
    print(f"  fresh scene, both eyes, random conditions: {1000 * f['fresh_scene_cpu_s']:.0f} ms/pair = "
          f"{f['fresh_scene_pairs_per_s']:.2f} pairs/s ({1000 * f['fresh_scene_wall_s']:.0f} ms wall)")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))
    return 0


def _timed(fn, n: int = 1) -> tuple[float, float]:
    """(cpu_s, wall_s) per call of fn, over n calls."""
    cpu, wall = time.process_time(), time.monotonic()
    for _ in range(n):
        fn()
    return (time.process_time() - cpu) / n, (time.monotonic() - wall) / n


def _bench_figures(args, rig, synthesize, LiveStack) -> dict:
    synthesize(rig, args.seed + 10_000)  # warm caches (noise bank, sensor noise field) outside the timing
    seeds = iter(range(args.seed, args.seed + args.scenes))
    fresh_cpu, fresh_wall = _timed(lambda: synthesize(rig, next(seeds)), args.scenes)
    stack = LiveStack(seed=args.seed)
    first_cpu, first_wall = _timed(stack.frame)
    live_cpu, live_wall = _timed(stack.frame, args.frames)
    carton = next((t.carton_id for t in stack.truth().cartons if not t.left.ignore), None)
    pick_cpu = pick_wall = float("nan")
    if carton is not None:
        stack.remove(carton)
        pick_cpu, pick_wall = _timed(stack.frame)
    return {
        "image_size": list(rig.image_size),
        "threads": 1,
        "fresh_scene_cpu_s": round(fresh_cpu, 4),
        "fresh_scene_wall_s": round(fresh_wall, 4),
        "fresh_scene_pairs_per_s": round(1.0 / fresh_cpu, 2),
        "live_first_frame_cpu_s": round(first_cpu, 4),
        "live_first_frame_wall_s": round(first_wall, 4),
        "live_frame_cpu_s": round(live_cpu, 5),
        "live_frame_wall_s": round(live_wall, 5),
        "live_pairs_per_s": round(1.0 / live_cpu, 1),
        "live_after_pick_cpu_s": round(pick_cpu, 4),
        "live_after_pick_wall_s": round(pick_wall, 4),
        "scenes": args.scenes,
        "frames": args.frames,
    }
