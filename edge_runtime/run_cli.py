"""Run the closed picking loop: camera -> detect -> locate -> plan -> serial commands to the gantry.

With no options it runs the embedded defaults: the shipped model, the synthetic cold-store stack (`sim`)
and the firmware emulator on a fresh pty (`emu`). Each picked carton vanishes from the synthetic stack,
so the loop really empties it. One line is printed per pick (carton, world xyz, error against the
sim's truth, cycle time), then a summary: picks, localization error, per-stage and end-to-end latency,
dropped frames and link statistics. SIGINT or SIGTERM stops the motion safely (motors stopped, suction
kept if a carton is held), closes the link and exits 0.

examples:
  coldpick run --picks 10                         the demo: ten pick attempts on the synthetic stack
  coldpick run --frames 50 --json                 50 frames; the last line is the summary as JSON
  coldpick run --print-config > coldpick.toml     the effective config, to edit and pass with --config
  coldpick run --model /tmp/early.onnx --picks 3  another ONNX detector (coldpick export makes one)
  coldpick run --source 'sim?seed=2' --picks 3    another synthetic stack (a pick line shows each carton's error)
  coldpick run --link 'emu?noise=0.005' --picks 3 a noisy serial line: retransmits counted, nothing run twice
  coldpick run --config /etc/coldpick/coldpick.toml --source zed:/dev/video0 \\
               --link 'serial:///dev/ttyACM0?baud=921600'     the real machine
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from edge_runtime.argtypes import int_in
from edge_runtime.config import Config, load_config, to_toml
from edge_runtime.errors import ColdpickError
from edge_runtime.loop import STAGES, TRUTH_MATCH_RADIUS_M, EdgeLoop, Perception, PickRecord
from firmware_protocol.errors import ProtocolError

log = logging.getLogger("coldpick.run")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `coldpick run`."""
    parser.add_argument("--config", metavar="FILE", help="TOML config overriding the embedded defaults")
    parser.add_argument("--source", metavar="URL", help="frame source: sim, zed:/dev/videoN, v4l2:..., video:FILE, dir:DIR")
    parser.add_argument("--link", metavar="URL", help="MCU link: emu, serial:///dev/ttyACM0?baud=921600, a pyserial URL")
    parser.add_argument("--model", metavar="FILE", help="ONNX detector (default: the shipped models/weights/ one)")
    bound = parser.add_mutually_exclusive_group()
    bound.add_argument("--frames", type=int_in(1), metavar="N", help="stop after N processed frames")
    bound.add_argument("--picks", type=int_in(1), metavar="N", help="stop after N pick attempts (ok or failed)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object on the last line")
    parser.add_argument("--print-config", action="store_true", help="print the effective config as TOML and exit")


def main(args: argparse.Namespace) -> int:
    """Load the config, build the stages, run the loop, print the picks and the summary."""
    overrides = {k: v for k, v in (("source.url", args.source), ("link.url", args.link), ("model.path", args.model))
                 if v}
    config = load_config(args.config, overrides)
    if args.print_config:
        sys.stdout.write(to_toml(config))
        return 0
    if not getattr(args, "verbose", 0):
        logging.getLogger().setLevel(config.logging.level.upper())
    stop = threading.Event()
    notifier = _notifier(config)
    previous = _install_signal_handlers(stop, notifier)
    try:
        with ExitStack() as stack:
            loop = build_loop(config, stack, stop, notifier)
            try:
                report = loop.run(frames=args.frames, picks=args.picks, on_pick=_print_pick)
            except (ColdpickError, ProtocolError):
                summary = loop.report.summary()  # what was done before the link, MCU or source gave out
                print_summary(summary)
                if args.json:  # the last line is the JSON object, on a run that ended on an error too
                    print(json.dumps(summary, default=_jsonable, allow_nan=False), flush=True)
                raise
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if notifier is not None:
            notifier.close()
    summary = report.summary()
    print_summary(summary)
    if args.json:
        print(json.dumps(summary, default=_jsonable, allow_nan=False))
    return 0


def build_loop(config: Config, stack: ExitStack, stop: threading.Event, notifier: Any = None) -> EdgeLoop:
    """Open the source, the model, the calibration and the link (closed by `stack`) and assemble the loop."""
    from edge_runtime.capture import open_capture
    from firmware_protocol.link import open_link

    capture = open_capture(config.source.url, config.source)  # first: a bad URL fails before the model loads
    stack.callback(capture.close)
    perception = build_perception(config)
    check_camera_size(config, capture, perception.rectifier.calibration)  # before the link: nothing has moved
    link = open_link(config.link.url, **_link_options(config))
    stack.callback(link.close)
    loop = EdgeLoop(config, capture, link, perception, stop=stop, notifier=notifier)
    scene = getattr(capture.backend, "stack", None)
    emulator = getattr(link, "emulator", None)
    if scene is not None and emulator is not None:
        wire_sim_to_emulator(scene, emulator, loop.gripped.append)
    if config.console.enabled:
        attach_console(loop, config, stack)
    return loop


def attach_console(loop: EdgeLoop, config: Config, stack: ExitStack) -> None:
    """Serve the operator console from this process; its commands run through the loop's checked moves."""
    from console.bridge import ConsoleBridge
    from console.operator import OperatorControl
    from console.server import start_console

    control = OperatorControl(loop.link, move=loop.picker.move, standoff_m=config.planner.standoff_m)
    bridge = ConsoleBridge(urgent=control.urgent)
    server = start_console(config.console, bridge)
    stack.callback(server.close)
    log.info("operator console at %s", server.url)
    loop.attach_console(bridge, control)


def front_face_narrowing(setting: str, boxes: str) -> bool:
    """[stereo] narrow as the loop applies it to a model's boxes ("front-face" or "carton"): "on" and "off"
    force it, "auto" narrows whole-carton boxes only (a front-face detector's box is the face already)."""
    return {"on": True, "off": False}.get(setting, boxes != "front-face")


def loop_locator(config: Config, calibration: Any, boxes: str) -> Any:
    """The loop's Locator for a model whose boxes are `boxes` ("front-face" or "carton"), from the config.

    It is given the planner's confidence bars, as `coldpick calib locate-bench` measures it: below
    min_confidence the refine falls back to the carton's outline (a plain face has nothing inside to match)
    before it gives up with "low-confidence". With 0.0 here the loop once never took that fallback, so it ran
    another locator than the one measured, and the plain-faced top cartons of `make run` stayed below the bar.
    """
    from edge_runtime.locate import Locator

    return Locator(calibration, method=config.stereo.method, min_confidence=config.planner.min_confidence,
                   coarse_min_confidence=config.planner.min_coarse_confidence,
                   narrow=front_face_narrowing(config.stereo.narrow, boxes), border_px=config.stereo.border_px,
                   z_range_m=(config.stereo.z_near_m, config.stereo.z_far_m))


def build_perception(config: Config) -> Perception:
    """The detector (ONNX Runtime), the rectifier and the locator from the model and calibration files."""
    from calib.calibfile import load as load_calibration
    from edge_runtime.detector import Detector
    from edge_runtime.model_files import default_model_path
    from edge_runtime.rectify import Rectifier

    model_path = Path(config.model.path) if config.model.path else default_model_path()
    calibration = (load_calibration(Path(config.stereo.calibration)) if config.stereo.calibration
                   else sim_rig_calibration(config.source.url) or load_calibration(default_calibration_path()))
    detector = Detector(model_path, threads=config.model.threads)
    detector.warmup()
    locator = loop_locator(config, calibration, detector.meta.boxes)
    log.info("locate: %s boxes (%s), front-face narrowing %s", detector.meta.boxes,
             f"stereo.narrow = {config.stereo.narrow}", "on" if locator.narrow else "off")
    from edge_runtime import fastpath

    (log.info if fastpath.kernels is not None else log.warning)("per-frame kernels: %s", fastpath.description)
    return Perception(Rectifier(calibration), detector, locator, config.model)


def check_camera_size(config: Config, capture: Any, calibration: Any) -> None:
    """Refuse a calibration made for another image size than the camera's, before homing moves anything.

    Where the source knows its size only from its first frame (dir:, video:), the rectify stage refuses that
    frame instead (after homing)."""
    from calib.errors import CalibrationError

    size = capture.backend.eye_size()
    if size is None:
        return
    try:
        calibration.check_image_size(*size, what=f"{config.source.url} camera's images")
    except CalibrationError as exc:
        where = f"[stereo] calibration {config.stereo.calibration}" if config.stereo.calibration else \
            "the default calibration"
        raise CalibrationError(f"{where}: {exc}") from None


def sim_rig_calibration(source_url: str) -> Any:
    """With no calibration configured and a sim source naming another rig (`sim?rig=distorted`), that rig's
    exact calibration; None otherwise (the shipped file is the default rig's; an unknown rig is the source's
    error to report)."""
    from calib.sim_rig import RIGS, sim_calibration, sim_rig
    from edge_runtime.capture import parse_source_url

    kind, _target, params = parse_source_url(source_url)
    rig = params.get("rig", "zed2i")
    if kind != "sim" or rig == "zed2i" or rig not in RIGS:
        return None
    log.info("stereo: no calibration configured; using the exact calibration of the sim rig %r", rig)
    return sim_calibration(sim_rig(rig))


def default_calibration_path() -> Path:
    """The synthetic rig's calibration shipped with calib/."""
    from importlib import resources

    return Path(str(resources.files("calib").joinpath("default_sim_calib.json")))


def _link_options(config: Config) -> dict[str, Any]:
    options: dict[str, Any] = {"ack_timeout_s": config.link.ack_timeout_s, "max_tries": config.link.max_tries}
    if config.link.url.partition("?")[0] == "emu":
        from firmware_protocol.emulator import EmulatorOptions

        options["emulator_options"] = EmulatorOptions(time_scale=config.link.emulator_time_scale)
    return options


def wire_sim_to_emulator(scene: Any, emulator: Any, on_grip: Any = None) -> None:
    """The emulator's vacuum builds only on a synthetic carton face, and a gripped carton leaves the stack
    (and is passed to `on_grip(carton_id)`, so the loop knows which carton it really took)."""
    def grip(carton: int, _xyz_world_m: Any) -> None:
        scene.remove(carton)
        if on_grip is not None:
            on_grip(carton)

    emulator.set_hooks(surface_probe=scene.surface_at, on_grip=grip)


def _notifier(config: Config) -> Any:
    if not config.service.notify:
        return None
    from edge_runtime.sdnotify import Notifier

    return Notifier.from_env()


def _install_signal_handlers(stop: threading.Event, notifier: Any) -> dict[int, Any]:
    """SIGINT and SIGTERM set the stop flag; the loop then stops the motion safely and returns."""
    def handler(signum: int, _frame: Any) -> None:
        if not stop.is_set():
            log.warning("%s received: stopping safely", signal.Signals(signum).name)
            if notifier is not None:
                notifier.stopping()
        stop.set()

    previous = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, handler)
    return previous


def _print_pick(record: PickRecord) -> None:
    o = record.outcome
    x, y, z = record.xyz_world_m
    if record.error_mm is not None:
        dx, dy, dz = record.error_xyz_mm
        err = f"{record.error_mm:.1f} mm (x {dx:+.0f}, y {dy:+.0f}, z {dz:+.0f})"
    else:
        err = (f"n/a (no true carton within {TRUTH_MATCH_RADIUS_M * 1e3:.0f} mm)" if record.truth_known
               else "n/a (the source has no truth)")
    aimed = f" (aimed at {record.aimed_at})" if record.aimed_at else ""
    verdict = "ok" if o.ok else f"FAILED ({o.reason})"
    retries = f", {o.grasps} grasps" if o.grasps > 1 else ""
    print(f"pick {record.n}: carton {record.carton}{aimed} at world ({x:.3f}, {y:.3f}, {z:.3f}) m, error {err}, "
          f"frame age {record.frame_age_ms:.0f} ms, cycle {o.cycle_s:.2f} s{retries}: {verdict}", flush=True)


def print_summary(s: dict[str, Any]) -> None:
    """The human-readable summary."""
    def fmt(v: Any, unit: str = "") -> str:
        return "n/a" if v is None or v != v else f"{v:.1f}{unit}"

    c = s["counters"]
    cap = s["capture"]
    link = s["link"]
    loc, pick = s["loc_error_mm"], s["pick_error_mm"]
    lines = [
        f"summary: {s['picks_ok']} picks ok, {s['picks_failed']} failed in {s['wall_s']:.1f} s ({s['stop_reason']})",
        f"  localization error vs truth: mean {fmt(loc['mean'], ' mm')}, p95 {fmt(loc['p95'], ' mm')} "
        f"over {loc['n']} located faces; picked cartons: mean {fmt(pick['mean'], ' mm')} (n={pick['n']})",
        "  stage ms p50/p95: " + ", ".join(
            f"{k} {fmt(v['p50'])}/{fmt(v['p95'])}" for k, v in s["stage_ms"].items() if k in STAGES)
        + (f"; the target's refine (during the first move) {fmt(s['stage_ms']['refine']['p50'])}/"
           f"{fmt(s['stage_ms']['refine']['p95'])}" if "refine" in s["stage_ms"] else ""),
        f"  end-to-end ms (capture to decision): p50 {fmt(s['e2e_ms']['p50'])}, p95 {fmt(s['e2e_ms']['p95'])}, "
        f"p99 {fmt(s['e2e_ms']['p99'])}; pick cycle s p50 {fmt(s['cycle_s']['p50'])}",
        f"  frames: {s['frames']} processed, {s['dropped_frames']} dropped (superseded {cap.get('superseded', 0)}, "
        f"stale {cap.get('stale', 0)}, taken during a pick {c['frames_before_settle']}, timeouts "
        f"{c['frame_timeouts']}); source read failures {cap.get('read_failures', 0)}, failed reopen tries "
        f"{cap.get('open_failures', 0)}, reopens "
        f"{cap.get('reopens', 0)}, slow on-demand reads {cap.get('slow_reads', 0)}",
        f"  detections {c['detections']}, failed locates {c['failed_locates']}, low confidence {c['low_confidence']}, "
        f"straddling boxes {c['covered_dets']}, "
        f"outside the envelope {c['outside_envelope']}, grasp retries {c['grasp_retries']}, "
        f"skipped cartons {c['skipped_cartons']}, gripped another carton than aimed at {c['wrong_carton']}",
        f"  planner: {c['blocked_cartons']} sure cartons left alone under another detection in their column "
        f"(summed over frames, as detections are), "
        f"{c['retargets']} picks re-aimed by the refine, {c['refine_aborts']} called off at the travel plane "
        f"because the refine found no carton fit to pick",
        f"  link: {link.get('commands', 0)} commands, retransmits {link.get('retransmits', 0)}, timeouts "
        f"{link.get('timeouts', 0)}, NACKs {link.get('nacks', 0)}, CRC errors {link.get('crc_errors', 0)}, "
        f"dropped bytes {link.get('dropped_bytes', 0)}, RTT p50/p99 {fmt(link.get('rtt_p50_ms'))}/"
        f"{fmt(link.get('rtt_p99_ms'))} ms; loop link faults {c['link_faults']}, MCU resets {c['mcu_resets']}, "
        f"MCU faults cleared {c['mcu_faults']}, e-stops {c['estops']}, homings {c['rehomes']}",
    ]
    print("\n".join(lines), flush=True)


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "__dataclass_fields__"):
        return {k: getattr(value, k) for k in value.__dataclass_fields__}
    return str(value)
