"""Calibrate the stereo camera and place it in the gantry frame; check and import calibration files.

A calibration file (versioned JSON) holds both eyes' intrinsics and distortion, the stereo R and T, the
rectification (alpha chosen so the detector's region has no black border), the camera-to-gantry
transform T_world_cam, and the errors measured while making it. `coldpick run` reads it from
[stereo] calibration; without one it uses the synthetic rig's file shipped with coldpick.

  stereo        from 15+ image pairs of a board moved around the view (checkerboard or ChArUco)
  extrinsic     T_world_cam from the board clamped to the gantry tool at known positions
  check         how good a calibration file is, optionally tested on fresh board pairs
  import-zed    start from the ZED factory calibration (SN<serial>.conf) when you have no board
  from-sim      the synthetic rig's exact calibration (the default the loop ships with)
  sim-boards    render noisy board pairs from the synthetic rig, to try `stereo` without a camera
  locate-bench  the locate stage's error against the sim's exact face centres, per axis and distance

Examples:
  coldpick calib sim-boards --out boards/ --count 18
  coldpick calib stereo --images boards/ --board 9x6 --square 0.06 --out calib.json
  coldpick calib stereo --source zed:/dev/video0 --board 9x6 --square 0.025 --count 20 --out calib.json
  coldpick calib import-zed SN32145678.conf --out calib.json
  coldpick calib extrinsic --calib calib.json --view board_a.png@0.90,1.50,1.20 --view board_b.png@1.30,2.00,0.90 \\
      --board 9x6 --square 0.06 --out calib.json
  coldpick calib check calib.json --images fresh_boards/ --board 9x6 --square 0.06
  coldpick calib locate-bench --scenes 40 --json locate.json --plot locate.png
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import cv2
import numpy as np

from calib.board import KINDS, BoardSpec
from calib.calibfile import DEFAULT_SIM_CALIB, load
from calib.check import GOOD_EXTRINSIC_RMS_PX
from calib.errors import CalibrationError
from calib.sim_rig import RIGS
from edge_runtime.argtypes import SEED_MAX, float_in, int_in

log = logging.getLogger("coldpick.calib")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The calib sub-subcommands."""
    sub = parser.add_subparsers(dest="calib_command", metavar="<step>", required=True)

    p = sub.add_parser("stereo", help="stereo calibration from board image pairs")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", metavar="DIR", help="left/ + right/, *_left + *_right, or side-by-side images")
    src.add_argument("--source", metavar="URL", help="capture pairs live, e.g. zed:/dev/video0 (see coldpick run)")
    p.add_argument("--count", type=int, default=20, help="--source: pairs to collect (default 20)")
    p.add_argument("--interval", type=float, default=1.0, help="--source: seconds between kept pairs (move the board)")
    _board_args(p)
    p.add_argument("--free-k3", action="store_true", help="also fit k3 (only if boards reached the image corners)")
    p.add_argument("--max-pair-rms", type=float, default=1.0, help="reject pairs above this RMS, px (default 1.0)")
    p.add_argument("--detector-roi", default="0,0,1,1", metavar="X0,Y0,X1,Y1",
                   help="region of the rectified image the detector uses, as fractions (default whole frame)")
    p.add_argument("--out", required=True, help="calibration JSON to write")

    p = sub.add_parser("extrinsic", help="T_world_cam from a board at known gantry positions")
    p.add_argument("--calib", required=True, help="calibration JSON with the stereo part")
    p.add_argument("--view", action="append", required=True, metavar="IMAGE@X,Y,Z",
                   help="left (or side-by-side) image of the board and the board origin in world metres; repeat")
    p.add_argument("--board-rot-deg", default="0,0,0", metavar="RX,RY,RZ",
                   help="board orientation: turns about world X, Y, Z from facing the camera (default 0,0,0)")
    _board_args(p)
    p.add_argument("--out", help="where to write (default: update --calib in place)")

    p = sub.add_parser("check", help="print how good a calibration file is")
    p.add_argument("calibration", nargs="?", default=str(DEFAULT_SIM_CALIB), help="calibration JSON")
    p.add_argument("--images", metavar="DIR", help="fresh board pairs to test it on")
    _board_args(p, required=False)
    p.add_argument("--json", action="store_true", help="print the file's quality section as JSON")

    p = sub.add_parser("import-zed", help="import a ZED factory calibration SN<serial>.conf")
    p.add_argument("conf", help="the SN<serial>.conf file (ZED tools keep it in /usr/local/zed/settings/)")
    p.add_argument("--resolution", default="HD", choices=("2K", "FHD", "HD", "VGA"), help="ZED mode (default HD)")
    p.add_argument("--out", required=True, help="calibration JSON to write")

    p = sub.add_parser("from-sim", help="write the synthetic rig's exact calibration")
    p.add_argument("--out", default=str(DEFAULT_SIM_CALIB), help=f"default: {DEFAULT_SIM_CALIB.name} in the package")
    p.add_argument("--rig", choices=RIGS, default="zed2i",
                   help="zed2i (ideal, the default camera) or distorted (a real remap; `--source 'sim?rig=distorted'`)")

    p = sub.add_parser("locate-bench", help="localization error of the locate stage on synthetic scenes",
                       description="Rectify and locate cartons in fresh sim scenes; compare each located face "
                                   "centre with the sim's exact one, per world axis and distance band.",
                       epilog="examples:\n"
                              "  coldpick calib locate-bench --scenes 40\n"
                              "  coldpick calib locate-bench --boxes truth,model --model models/weights/"
                              "coldpick-all-n-384x640.onnx --methods box\n"
                              "  coldpick calib locate-bench --rig distorted --calib calib.json --json r.json --plot r.png",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", type=int_in(1), default=40, help="scenes to render (default 40)")
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=1000, help="first scene seed (default 1000)")
    p.add_argument("--distance", default="1.0,2.5", metavar="NEAR,FAR", help="stack distance range, m")
    p.add_argument("--conditions", default="cold", help="sim conditions preset: ideal, clear, cold, harsh")
    p.add_argument("--methods", default="box,sgbm",
                   help="locate methods to compare: box, sgbm (narrowed to the front face), box-wide, sgbm-wide "
                        "(not narrowed), box-coarse (the loop's cheap pass for every box)")
    p.add_argument("--boxes", default="truth,face",
                   help="box sources: truth (sim visible boxes), face (true front-face outlines), model")
    p.add_argument("--model", default="", help="ONNX model for --boxes model")
    p.add_argument("--rig", default="zed2i", choices=RIGS, help="sim rig that renders the scenes")
    p.add_argument("--calib", default="", help="calibration file to locate with (default: the rig's exact one)")
    p.add_argument("--min-confidence", type=float_in(0.0, 1.0), default=None,
                   help="count matches below this confidence as not located (default: [planner] min_confidence)")
    p.add_argument("--json", metavar="FILE", help="write the full report (every sample) as JSON")
    p.add_argument("--plot", metavar="FILE", help="write error-vs-distance scatter plots (PNG; needs matplotlib)")

    p = sub.add_parser("sim-boards", help="render noisy checkerboard pairs from the synthetic rig")
    p.add_argument("--rig", default="zed2i", choices=RIGS, help="sim rig (distorted: lens distortion, toe-in)")
    p.add_argument("--out", required=True, help="folder to write left/ and right/ into")
    p.add_argument("--count", type=int, default=18)
    p.add_argument("--seed", type=int_in(0, SEED_MAX), default=1)
    p.add_argument("--noise", type=float, default=3.0, help="sensor noise sigma, grey levels")
    p.add_argument("--square", type=float, default=0.06, help="square size, m (9x6 inner corners)")


def _board_args(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument("--board", default="9x6", help="cols x rows: inner corners (checkerboard) or squares (ChArUco)")
    p.add_argument("--square", type=float, required=required, help="square size in metres, e.g. 0.025")
    p.add_argument("--kind", default="checkerboard", choices=KINDS)
    p.add_argument("--marker", type=float, default=0.0, help="ChArUco marker size, m (default 0.75 x square)")
    p.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco ArUco dictionary")


def _spec(args) -> BoardSpec:
    return BoardSpec.parse(args.kind, args.board, args.square, args.marker, args.dictionary)


def main(args) -> int:
    """Run one calib step."""
    step = args.calib_command.replace("-", "_")
    return globals()[f"_cmd_{step}"](args)


def _cmd_stereo(args) -> int:
    from calib.stereo import StereoOptions, calibrate_stereo

    roi = _floats(args.detector_roi, 4, "--detector-roi")
    if not (0 <= roi[0] < roi[2] <= 1 and 0 <= roi[1] < roi[3] <= 1):
        raise CalibrationError(f"--detector-roi {args.detector_roi}: need 0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1")
    spec = _spec(args)
    if args.images:
        pairs, where = list(_pairs_from_dir(Path(args.images))), args.images
    else:
        pairs, where = _pairs_from_source(args.source, spec, args.count, args.interval), args.source
    options = StereoOptions(free_k3=args.free_k3, max_pair_rms_px=args.max_pair_rms, roi_frac=tuple(roi))
    t0 = time.monotonic()
    result = calibrate_stereo(pairs, spec, options, source=f"stereo calibration from {where}, {spec.describe()}")
    cal = result.calibration
    for rep in result.pairs:
        detail = (f"RMS L {rep.rms_left_px:.3f} R {rep.rms_right_px:.3f} px, epipolar {rep.epipolar_px:.3f} px"
                  if rep.status == "used" else "")
        print(f"  {rep.name:<24} {rep.status:<22} {rep.n_corners:3d} corners  {detail}")
    q = cal.quality
    print(f"used {q['n_pairs_used']} of {q['n_pairs_given']} pairs in {time.monotonic() - t0:.1f} s: "
          f"RMS {q['rms_px']:.3f} px, epipolar mean {q['epipolar_mean_px']:.3f} px (worst {q['epipolar_max_px']:.3f}), "
          f"fx {cal.K1[0, 0]:.2f}/{cal.K2[0, 0]:.2f} px, baseline {cal.baseline_m * 1000:.2f} mm, "
          f"rectify alpha {cal.rect.alpha:.3f}")
    print(f"wrote {cal.save(args.out)} (T_world_cam is the default mount until `coldpick calib extrinsic`)")
    return 0


def _cmd_extrinsic(args) -> int:
    from calib.extrinsic import board_pose_world, solve_extrinsic

    cal = load(args.calib)
    rot = _floats(args.board_rot_deg, 3, "--board-rot-deg")
    views = []
    for text in args.view:
        image_path, sep, pos = text.rpartition("@")
        if not sep:
            raise CalibrationError(f"--view {text!r}: expected IMAGE@X,Y,Z (board origin in world metres)")
        origin_world_m = _floats(pos, 3, f"--view {text}")
        image = _read_image(Path(image_path))
        if image.shape[1] == 2 * cal.image_size[0]:
            image = image[:, : cal.image_size[0]]  # side-by-side: the left eye is the left half
        views.append((image_path, image, board_pose_world(origin_world_m, rot)))
    result = solve_extrinsic(cal, views, _spec(args))
    if result.rms_px > GOOD_EXTRINSIC_RMS_PX:
        raise CalibrationError(
            f"extrinsic fit: reprojection RMS {result.rms_px:.1f} px over {result.n_views} view(s) (limit "
            f"{GOOD_EXTRINSIC_RMS_PX} px): the board is not where the --view positions (and --board-rot-deg) say; "
            f"nothing written")
    extra = {"extrinsic_rms_px": result.rms_px, "extrinsic_views": result.n_views,
             "extrinsic_source": f"solvePnP, {result.n_views} board view(s), RMS {result.rms_px:.3f} px"}
    out = cal.with_extrinsic(result.T_world_cam, extra)
    c = result.camera_world_m
    print(f"camera at world ({c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}) m from {result.n_views} view(s), "
          f"{result.n_points} corners, reprojection RMS {result.rms_px:.3f} px")
    print(f"wrote {out.save(args.out or args.calib)}")
    return 0


def _cmd_check(args) -> int:
    from calib.check import check_pairs, summarize

    cal = load(args.calibration)
    if args.json:
        print(json.dumps(cal.to_json_dict()["quality"], indent=1))
        return 0
    rep = summarize(cal)
    if args.images:
        if args.square is None:
            raise CalibrationError("check --images needs --square (and --board/--kind) to know the board")
        check_pairs(cal, _pairs_from_dir(Path(args.images)), _spec(args), rep)
    print(f"calibration {args.calibration}")
    for line in rep.lines:
        print("  " + line)
    for problem in rep.problems:
        print(f"  PROBLEM: {problem}")
    print("  verdict: " + ("good" if rep.ok else f"{len(rep.problems)} problem(s)"))
    return 0 if rep.ok else 1


def _cmd_import_zed(args) -> int:
    from calib.zed_conf import read_zed_conf

    cal = read_zed_conf(args.conf, args.resolution)
    print(f"{cal.source}: fx {cal.K1[0, 0]:.2f} px, baseline {cal.baseline_m * 1000:.2f} mm, "
          f"rectify alpha {cal.rect.alpha:.3f}")
    print(f"wrote {cal.save(args.out)} (T_world_cam is the default mount until `coldpick calib extrinsic`)")
    return 0


def _cmd_from_sim(args) -> int:
    from calib.sim_rig import sim_calibration, sim_rig

    if args.rig != "zed2i" and Path(args.out).resolve() == DEFAULT_SIM_CALIB.resolve():
        raise CalibrationError(f"from-sim --rig {args.rig}: name the file with --out (the default one is the "
                               "ideal rig's, which the loop uses when no calibration is configured)")
    cal = sim_calibration(sim_rig(args.rig))
    print(f"wrote {cal.save(args.out)}: {cal.source}")
    return 0


def _cmd_locate_bench(args) -> int:
    from calib.locate_bench import BenchOptions, format_report, plot_report, run_bench

    options = BenchOptions(
        scenes=args.scenes, seed=args.seed, distance_m=tuple(_floats(args.distance, 2, "--distance")),
        conditions=args.conditions, methods=tuple(_names(args.methods)), boxes=tuple(_names(args.boxes)),
        model=args.model, rig=args.rig, calibration=args.calib, min_confidence=_min_confidence(args),
    )
    from sim.effects import Conditions
    from sim.errors import SimError

    try:
        Conditions.preset(options.conditions)
    except SimError as exc:
        raise CalibrationError(f"--conditions: {exc}") from None
    report = run_bench(options, progress=lambda i, n: log.info("scene %d/%d", i, n))
    for line in format_report(report):
        print(line)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
        print(f"wrote {args.json}")
    if args.plot:
        plot_report(report, args.plot)
        print(f"wrote {args.plot}")
    return 0


def _min_confidence(args) -> float:
    if args.min_confidence is not None:
        return args.min_confidence
    from edge_runtime.config import load_config

    return load_config().planner.min_confidence  # what the loop's planner picks by


def _names(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def _cmd_sim_boards(args) -> int:
    from calib.sim_rig import sim_rig
    from sim.boards import Checkerboard, calibration_poses, render_board_pair

    rig = sim_rig(args.rig)
    board = Checkerboard(9, 6, args.square)
    out = Path(args.out)
    (out / "left").mkdir(parents=True, exist_ok=True)
    (out / "right").mkdir(parents=True, exist_ok=True)
    for i, pose in enumerate(calibration_poses(rig, board, n=args.count, seed=args.seed)):
        view = render_board_pair(rig, board, pose, noise_sigma=args.noise, blur_sigma_px=0.6, gain=0.7, seed=args.seed * 1000 + i)
        cv2.imwrite(str(out / "left" / f"pair_{i:03d}.png"), view.left)
        cv2.imwrite(str(out / "right" / f"pair_{i:03d}.png"), view.right)
    print(f"wrote {args.count} pairs of a 9x6 checkerboard ({args.square} m squares) to {out}/left and {out}/right")
    return 0


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n:
        raise CalibrationError(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return values


def _read_image(path: Path) -> np.ndarray:
    if not path.is_file():
        raise CalibrationError(f"cannot read image {path}: no such file")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise CalibrationError(f"cannot read image {path} (missing or not an image)")
    return image


def _pairs_from_dir(folder: Path):
    """Yield (name, left, right) from a folder laid out as the dir: source expects."""
    from edge_runtime.capture import list_pairs, split_side_by_side

    if not folder.is_dir():
        raise CalibrationError(f"{folder}: no such folder")
    listed = list_pairs(folder)
    if not listed:
        raise CalibrationError(f"{folder}: no images (expected left/ and right/, *_left.png + *_right.png, "
                               "or side-by-side images)")
    for left_path, right_path in listed:
        left = _read_image(left_path)
        if right_path is None:
            left, right = split_side_by_side(left)
        else:
            right = _read_image(right_path)
        yield left_path.stem, left, right


def _pairs_from_source(url: str, spec: BoardSpec, count: int, interval_s: float) -> list:
    """Collect `count` pairs in which both eyes see the board, at least interval_s apart."""
    from calib.board import BoardDetector
    from edge_runtime.capture import FrameTimeout, SourceEnded, open_capture
    from edge_runtime.config import load_config

    detector = BoardDetector(spec)
    pairs, last_kept, seen = [], -1e9, 0
    print(f"collecting {count} pairs from {url}: move the board through the whole view, tilted, near and far")
    with open_capture(url, load_config().source) as cap:
        while len(pairs) < count:
            try:
                frame = cap.next_frame(timeout_s=5.0)
            except SourceEnded:
                break
            except FrameTimeout as exc:
                raise CalibrationError(f"{url}: {exc}") from None
            seen += 1
            if frame.t_capture - last_kept < interval_s:
                continue
            if detector.detect(frame.left) is None or detector.detect(frame.right) is None:
                continue
            last_kept = frame.t_capture
            pairs.append((f"frame_{frame.seq:05d}", frame.left, frame.right))
            print(f"  kept {len(pairs)}/{count} (frame {frame.seq})")
    log.info("kept %d of %d frames from %s", len(pairs), seen, url)
    return pairs
