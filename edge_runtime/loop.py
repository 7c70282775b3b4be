"""The closed loop: newest stereo frame -> rectify -> detect -> locate -> plan -> pick over the link.

One frame at a time, in one thread. Each stage is timed per frame, and the loop counts what degrades:
frames dropped (superseded in the camera buffer, too old, or not arriving), failed locates, link faults
and MCU resets. The end-to-end latency of a frame is its age when its result is used: from capture to the
moment the planner has chosen (or declined) a target.

Faults and what the loop does:
  - no frame in time (camera unplugged): counted; the capture reopens it with backoff; the loop waits.
  - MCU reset mid-cycle (the link raises McuResetDetected): counted; the loop re-homes and goes on.
    A carton that was held is counted as a failed pick (the reset vented the cup).
  - a motion that fails or a command the MCU refuses: that pick fails, the loop goes on.
  - stop requested (SIGINT/SIGTERM): the motors are stopped, suction is kept if a carton is held, the
    loop returns; the caller closes the link.

    loop = EdgeLoop(config, capture, link, perception)
    report = loop.run(picks=10, on_pick=print)
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from edge_runtime.capture import Capture, FrameTimeout, SourceEnded, StereoFrame
from edge_runtime.rectify import RectifiedPair
from edge_runtime.config import Config
from edge_runtime.errors import ColdpickError
from edge_runtime.plan import (
    Choice, EnvelopeError, McuNotReady, NoTarget, PickOutcome, Picker, StopRequested, Target, box_relations,
    as_list, choose_target,
)
from firmware_protocol.errors import (CommandFailed, LinkError, LinkTimeout, McuResetDetected, MotionFailed,
                                      ProtocolError)

log = logging.getLogger("coldpick.loop")

# A located face within this of a true face centre is that carton (for the error against truth).
TRUTH_MATCH_RADIUS_M = 0.15
STAGES = ("capture", "rectify", "letterbox", "infer", "nms", "locate", "plan")
# Faults (watchdog, stall, limit) the loop clears by itself before it gives up: more means a real problem.
MAX_FAULTS_IN_ROW = 3


class McuFaultPersists(ColdpickError):
    """The MCU keeps faulting however often the loop clears it: a person must look at the machine."""


@dataclass
class Seen:
    """What one frame showed: detections (M, 6) in left-rectified px and their located faces.

    Faces are coarse unless `refined`; `refine(i)` refines detection i in place (and returns what
    plan.choose_target's refine callback returns), so the planner refines only the carton it picks.
    """

    dets: np.ndarray
    xyz_world_m: np.ndarray  # (M, 3)
    confidence: np.ndarray  # (M,) the match's: coarse until refined
    ok: np.ndarray  # (M,) bool
    stage_ms: dict[str, float]
    left_rect: Any = None  # the left eye the boxes are in: an array, or a rectify.LazyEye (rectify.eye_image: all of it)
    truncated: bool = False  # NMS hit max_nms or max_det on this frame
    refined: np.ndarray | None = None  # (M,) bool: the accurate (refined) face centre; None: all are
    reason: tuple[str, ...] = ()  # (M,) edge_runtime.locate.REASONS
    refine: Callable[[int], tuple[np.ndarray, float, bool]] | None = None
    refine_ms: float = 0.0  # time spent in refine calls (during the first move of the pick), wall ms


class Perception:
    """rectify -> detect -> locate for one stereo frame, timing each stage.

    The locate stage is coarse for every detection (enough for the planner's rows and travel plane) and
    refined only for the carton the planner is about to pick (Seen.refine, called from choose_target);
    refine_all=True refines every detection up front instead (the console and tests that show them all).
    """

    def __init__(self, rectifier: Any, detector: Any, locator: Any, model_cfg: Any, refine_all: bool = False):
        self.rectifier, self.detector, self.locator, self.model_cfg = rectifier, detector, locator, model_cfg
        self.refine_all = refine_all

    def __call__(self, frame: StereoFrame) -> Seen:
        """Run the stages on one frame."""
        stage_ms: dict[str, float] = {}
        t = time.monotonic()
        pair = self.rectify(frame)
        stage_ms["rectify"] = (time.monotonic() - t) * 1e3
        return self.on_rectified(pair, stage_ms)

    def rectify(self, frame: StereoFrame) -> RectifiedPair:
        """The frame's pair as the later stages read it: with a real calibration, the left eye rectified at
        the detector's scale now, and both eyes at full resolution only where the locate stage reads them."""
        h, w = frame.left.shape[:2]
        small_h, small_w = self.detector.resized_hw((h, w))
        return self.rectifier.rectify_lazy(frame.left, frame.right, small_wh=(small_w, small_h))

    def on_rectified(self, pair: RectifiedPair, stage_ms: dict[str, float]) -> Seen:
        """detect -> locate on an already rectified pair (the bench rectifies in its own span or thread)."""
        m = self.model_cfg
        left_rect, right_rect = pair.left, pair.right
        # With lazy eyes the detector takes the left eye already at its scale; its boxes come back in full size.
        image, source_hw = (left_rect, None) if pair.left_small is None else (pair.left_small, left_rect.shape[:2])
        dets, timing = self.detector.detect(image, conf_thres=m.conf_threshold, iou_thres=m.iou_threshold,
                                            max_det=m.max_det, source_hw=source_hw)
        for name in ("letterbox", "infer", "nms"):
            stage_ms[name] = float(_timing(timing, name))
        t = time.monotonic()
        located = self.locator.locate(left_rect, right_rect, dets, refine=self.refine_all, half=pair.half)
        stage_ms["locate"] = (time.monotonic() - t) * 1e3
        dets = np.asarray(dets).reshape(-1, 6)
        # The Located is this frame's own (its arrays made by this call), so Seen takes them as they are, only
        # converted where one is not already what Seen holds: each copy was a numpy call paid cold.
        seen = Seen(dets, _own(located.xyz_world_m, np.float64, 2), _own(located.confidence, np.float64, 1),
                    _own(located.ok, bool, 1), stage_ms, left_rect, bool(getattr(timing, "truncated", False)),
                    _own(located.refined, bool, 1), tuple(located.reason))
        if not self.refine_all:
            # The planner gates coarse faces on their coarse confidence: a refine costs ~10 ms, and on 20 sim
            # scenes (shipped model's boxes) the coarse confidence kept 154 of the 158 boxes that refine to
            # >= 0.7 and dropped 15 of the 18 that do not; in the live stack a plain face would otherwise
            # be refined, rejected and replaced several times a frame.
            seen.refine = lambda i: self._refine(seen, left_rect, right_rect, i)
        return seen

    def _refine(self, seen: Seen, left_rect: np.ndarray, right_rect: np.ndarray, i: int):
        """Refine detection i of this frame in place; (xyz_world_m (3,), confidence, ok) for the planner."""
        t = time.monotonic()
        one = self.locator.refine_one(left_rect, right_rect, seen.dets[i], neighbours=seen.dets)
        seen.xyz_world_m[i], seen.confidence[i], seen.ok[i] = one.xyz_world_m[0], one.confidence[0], one.ok[0]
        seen.refined[i] = True
        seen.reason = seen.reason[:i] + (one.reason[0],) + seen.reason[i + 1:]
        seen.refine_ms += (time.monotonic() - t) * 1e3  # the loop reports it as "refine", not in "locate"
        return seen.xyz_world_m[i].copy(), float(seen.confidence[i]), bool(seen.ok[i])


def _own(values: Any, dtype: Any, ndim: int) -> np.ndarray:
    """values as a writable array of dtype with ndim dimensions ((M, 3) or (M,)): itself if it is one already."""
    if type(values) is np.ndarray and values.dtype == dtype and values.ndim == ndim and values.flags.writeable:
        return values
    return np.array(values, dtype).reshape((-1, 3) if ndim == 2 else -1)


def plan_frame(seen: Seen, tool_world_m: np.ndarray, config: Config, skipped_world_m: list[np.ndarray] = (),
               refine: Callable[[int], tuple[np.ndarray, float, bool]] | None = None) -> Choice:
    """The planner's choice on one frame, as the loop makes it (and `coldpick bench` times it).

    Boxes lying mostly inside more confident ones (on a seam between two cartons) are left out; every other
    box, located or not, stands for a carton still on the stack, so nothing below it in its column is picked.
    Without `refine` the choice is on the frame's coarse faces (the first move goes out on it); with
    seen.refine, the chosen carton is refined and the choice made again (plan.choose_target).
    """
    planner = config.planner
    covered, blocked = box_relations(seen.dets, planner.max_covered_frac)
    # In Python lists (choose_target takes them as they are): the mask arithmetic's small numpy calls, paid
    # cold right after inference, were 0.05 ms of the plan stage.
    frac, oks = planner.max_covered_frac, as_list(seen.ok, len(covered), bool)
    own = [c <= frac for c in covered.tolist()]
    choice = choose_target(seen.xyz_world_m, seen.confidence, [o and w for o, w in zip(oks, own)],
                           tool_world_m, planner, config.workspace, list(skipped_world_m), refine=refine,
                           blocked=blocked.tolist(), refined=seen.refined)
    choice.covered = sum(o and not w for o, w in zip(oks, own))
    return choice


def _timing(timing: Any, name: str) -> float:
    """A stage's milliseconds from the detector's timing record (a dict or an object with *_ms)."""
    if isinstance(timing, dict):
        return timing.get(f"{name}_ms", timing.get(name, 0.0))
    return getattr(timing, f"{name}_ms", getattr(timing, name, 0.0))


@dataclass
class PickRecord:
    """One pick as the run reports it."""

    n: int
    carton: str  # the carton gripped (sim truth), else the true carton nearest the located face, else det<i>
    xyz_world_m: list[float]
    error_mm: float | None  # located face centre vs that carton's true one; None without truth
    outcome: PickOutcome
    frame_age_ms: float
    error_xyz_mm: list[float] | None = None  # located minus true face centre, per world axis
    truth_known: bool = False  # the source reports ground truth (the sim)
    aimed_at: str | None = None  # the true carton nearest the located face, when it is not the one gripped


@dataclass
class Counters:
    """Everything the loop counts; all of it is in the summary."""

    frames: int = 0
    frame_timeouts: int = 0
    frames_before_settle: int = 0  # captured while a pick was still running, so thrown away
    detections: int = 0
    nms_truncated_frames: int = 0
    failed_locates: int = 0
    low_confidence: int = 0
    covered_dets: int = 0  # located boxes lying mostly inside more confident ones (straddling two cartons)
    blocked_cartons: int = 0  # sure cartons not picked: another detection is above them in their column
    retargets: int = 0  # picks whose refine (during the first move) chose another carton than the coarse face
    refine_aborts: int = 0  # picks ended at the travel plane: the refine rejected every carton
    outside_envelope: int = 0
    empty_frames: int = 0
    picks_ok: int = 0
    picks_failed: int = 0
    grasp_retries: int = 0
    skipped_cartons: int = 0
    wrong_carton: int = 0  # sim only: the cup gripped another carton than the one the located face is nearest
    link_faults: int = 0
    mcu_resets: int = 0
    mcu_faults: int = 0  # FAULT states cleared by the loop (RESET, re-home)
    estops: int = 0  # times a latched e-stop was found
    rehomes: int = 0


@dataclass
class RunReport:
    """The loop's result: counters, per-stage and end-to-end latencies, errors against truth, picks."""

    counters: Counters = field(default_factory=Counters)
    stage_ms: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})
    e2e_ms: list[float] = field(default_factory=list)
    loc_error_mm: list[float] = field(default_factory=list)
    pick_error_mm: list[float] = field(default_factory=list)
    cycle_s: list[float] = field(default_factory=list)
    picks: list[PickRecord] = field(default_factory=list)
    stop_reason: str = ""
    wall_s: float = 0.0
    capture: dict[str, Any] = field(default_factory=dict)
    link: dict[str, Any] = field(default_factory=dict)
    final_status: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The JSON summary (`coldpick run --json` prints this as its last line)."""
        c = self.counters
        cap = self.capture
        dropped = cap.get("superseded", 0) + cap.get("stale", 0) + c.frame_timeouts + c.frames_before_settle
        return _finite({
            "picks_ok": c.picks_ok,
            "picks_failed": c.picks_failed,
            "loc_error_mm": _stats(self.loc_error_mm, (95,)),
            "pick_error_mm": _stats(self.pick_error_mm, (95,)),
            "stage_ms": {s: _stats(v, (50, 95)) for s, v in self.stage_ms.items()},
            "e2e_ms": _stats(self.e2e_ms, (50, 95, 99)),
            "cycle_s": _stats(self.cycle_s, (50, 95)),
            "dropped_frames": dropped,
            "frames": c.frames,
            "counters": dict(c.__dict__),
            "capture": cap,
            "link": self.link,
            "final_status": self.final_status,
            "stop_reason": self.stop_reason,
            "wall_s": round(self.wall_s, 3),
        })


def _finite(value: Any) -> Any:
    """NaN and infinities (an RTT with no samples) as None, so the summary is strict JSON."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _stats(values: list[float], percentiles: tuple[int, ...]) -> dict[str, float | int | None]:
    out: dict[str, float | int | None] = {"n": len(values)}
    arr = np.asarray(values, dtype=np.float64)
    out["mean"] = round(float(arr.mean()), 3) if len(arr) else None
    for p in percentiles:
        out[f"p{p}"] = round(float(np.percentile(arr, p)), 3) if len(arr) else None
    return out


def truth_faces(truth: Any) -> tuple[list[str], np.ndarray]:
    """Carton ids and true face centres (K, 3) world m from a frame's sim truth; empty when unknown."""
    if truth is None:
        return [], np.zeros((0, 3))
    cartons = list(getattr(truth, "cartons", truth))
    ids = [f"c{c.carton_id}" for c in cartons]
    return ids, np.array([c.face_centre_world_m for c in cartons], dtype=np.float64).reshape(-1, 3)


def match_truth(xyz_world_m: np.ndarray, ids: list[str], faces_world_m: np.ndarray) -> tuple[list[str | None], np.ndarray]:
    """For each located face, the nearest true carton within TRUTH_MATCH_RADIUS_M and the error in mm."""
    names: list[str | None] = []
    err_mm = np.full(len(xyz_world_m), np.nan)
    for i, p in enumerate(xyz_world_m):
        if not len(faces_world_m) or not np.isfinite(p).all():
            names.append(None)
            continue
        d = np.linalg.norm(faces_world_m - p, axis=1)
        j = int(np.argmin(d))
        if d[j] <= TRUTH_MATCH_RADIUS_M:
            names.append(ids[j])
            err_mm[i] = d[j] * 1e3
        else:
            names.append(None)
    return names, err_mm


class EdgeLoop:
    """Frame in, carton out: the single-threaded edge loop over a Capture, a HostLink and the stages."""

    def __init__(self, config: Config, capture: Capture, link: Any, perception: Callable[[StereoFrame], Seen],
                 stop: threading.Event | None = None, notifier: Any = None):
        self.config, self.capture, self.link, self.perceive = config, capture, link, perception
        self.stop = stop or threading.Event()
        self.notifier = notifier
        self.picker = Picker(link, config.planner, config.workspace, self.stop, tick=self._tick)
        self.bridge: Any = None  # console.bridge.ConsoleBridge, when the console is on
        self.control: Any = None  # console.operator.OperatorControl: mode, system switch, manual commands
        self.report = RunReport()
        self.skipped_world_m: list[np.ndarray] = []
        self.gripped: list[int] = []  # carton ids the emulator's cup took, in order (sim + emu only)
        self.estop_latched = False  # seen latched at the last look; no pick starts while it is
        self._faults_in_row = 0
        self._in_pick = False
        self._settled_at = 0.0  # monotonic s when the last pick ended; older frames show the old stack
        self._ready_sent = False
        self._status_mark = (0.0, 0)  # (monotonic s, frames) when STATUS was last sent, for its FPS

    def run(self, frames: int | None = None, picks: int | None = None,
            on_pick: Callable[[PickRecord], None] | None = None) -> RunReport:
        """Loop until `frames` frames or `picks` pick attempts (None: until stopped or the source ends)."""
        t_start = time.monotonic()
        bounded = frames is not None or picks is not None
        c = self.report.counters
        self._in_pick = False  # a pick a stop request ended in an earlier run() is not this run's
        try:
            self._start_up()
            while True:
                if self.stop.is_set():
                    raise StopRequested("stop requested")
                if frames is not None and c.frames >= frames:
                    self.report.stop_reason = f"{frames} frames done"
                    break
                if picks is not None and c.picks_ok + c.picks_failed >= picks:
                    self.report.stop_reason = f"{picks} pick attempts done"
                    break
                if bounded and self.estop_latched:
                    self.report.stop_reason = "e-stop latched on the MCU"
                    break
                limit = self.config.planner.empty_frames_to_stop
                if bounded and limit and c.empty_frames >= limit:
                    self.report.stop_reason = f"nothing to pick in {limit} frames in a row"
                    break
                record = self._step()
                if record is not None and on_pick is not None:
                    on_pick(record)
        except StopRequested as exc:
            self.report.stop_reason = f"stopped: {exc}"
            log.warning("stop requested: motors stopped%s", ", suction kept (a carton is held)"
                        if self.picker.holding else "")
            self._safe_stop()
        except SourceEnded as exc:
            self.report.stop_reason = f"source ended: {exc}"
        except (ProtocolError, ColdpickError) as exc:  # the link, the MCU or the source gave out: the run ends
            self.report.stop_reason = f"ended by an error: {exc}"
            if isinstance(exc, LinkError) and not isinstance(exc, LinkTimeout):
                c.link_faults += 1
            if self._in_pick:
                c.picks_failed += 1
                self._in_pick = False
            if self.picker.holding:
                log.error("a carton is still on the cup (the suction was on at the last status); the next run "
                          "puts it down before picking")
            raise
        finally:
            self.report.wall_s = time.monotonic() - t_start
            self.report.capture = self.capture.stats.as_dict()
            self.report.final_status = self._final_status()
            self.report.link = _link_stats(self.link)  # after the final GET_STATUS, so it is counted
        return self.report

    def _step(self) -> PickRecord | None:
        """One frame: perceive, choose, and pick if there is a target."""
        c, r = self.report.counters, self.report
        t_wait = time.monotonic()
        try:
            frame = self._fresh_frame()
        except FrameTimeout as exc:
            c.frame_timeouts += 1
            log.warning("no frame: %s", exc)
            return None  # no watchdog ping: a camera that stays silent gets the service restarted
        capture_ms = (time.monotonic() - t_wait) * 1e3
        seen = self.perceive(frame)
        if self.bridge is not None:
            self.bridge.dispatch(self.control.handle)  # operator commands, through the same checked moves
        t_plan = time.monotonic()
        tool = self._tool_world_m()
        if tool is None:  # the MCU did not answer: no pick from this frame
            choice = Choice(target=None, candidates=len(seen.dets))
        else:
            choice = plan_frame(seen, tool, self.config, self.skipped_world_m)  # on the coarse faces
        if not self._auto_on():
            choice.target = None
        now = time.monotonic()
        seen.stage_ms["plan"] = (now - t_plan) * 1e3
        seen.stage_ms["capture"] = capture_ms
        age_ms = (now - frame.t_capture) * 1e3
        c.frames += 1
        c.detections += len(seen.dets)
        if seen.truncated:
            c.nms_truncated_frames += 1
            log.warning("frame %d: NMS cut detections at max_det=%d", frame.seq, self.config.model.max_det)
        c.covered_dets += choice.covered
        c.blocked_cartons += choice.blocked
        c.low_confidence += choice.low_confidence
        c.outside_envelope += choice.outside_envelope
        for name, ms in seen.stage_ms.items():
            r.stage_ms.setdefault(name, []).append(ms)
        r.e2e_ms.append(age_ms)
        if self.config.logging.per_frame:
            log.info("frame %d: %d dets, age %.0f ms, %s", frame.seq, len(seen.dets), age_ms,
                     " ".join(f"{k} {v:.1f}" for k, v in seen.stage_ms.items()))
        self._publish(frame, seen, choice.target, age_ms)
        self._tick(first_frame=True)
        record = None
        if not self._auto_on():  # again: publishing took ms
            # Manual mode or the system off: the operator's frames, not "nothing to pick". Counted as empty,
            # a bounded run (the console bench's blocks, `run --picks` taken over) would end after
            # planner.empty_frames_to_stop of them.
            pass
        elif choice.target is None:
            c.empty_frames += 1
        else:
            record = self._pick(choice.target, seen, tool, age_ms, frame.truth)
        self._score(seen, frame.truth)
        return record

    def _auto_on(self) -> bool:
        """The operator's system switch and mode allow automatic picking (always, without a console)."""
        return self.control is None or self.control.auto_enabled

    def _score(self, seen: Seen, truth: Any) -> None:
        """The frame's located faces against the sim's truth (refined ones only), its failed locates, and
        the refine's time (during the first move of the pick, so not in the frame's end-to-end latency)."""
        r = self.report
        if seen.refine_ms > 0:
            r.stage_ms.setdefault("refine", []).append(seen.refine_ms)
        r.counters.failed_locates += int((~seen.ok).sum())
        ids, faces = truth_faces(truth)
        _names, err_mm = match_truth(seen.xyz_world_m, ids, faces)
        accurate = seen.ok if seen.refined is None else seen.ok & seen.refined  # coarse faces are not scored
        r.loc_error_mm.extend(float(e) for e, ok in zip(err_mm, accurate) if ok and np.isfinite(e))

    def _fresh_frame(self) -> StereoFrame:
        """The newest frame taken after the last pick ended: one from during the pick shows the old stack."""
        deadline = time.monotonic() + self.config.source.read_timeout_s
        while True:
            frame = self.capture.next_frame(timeout_s=max(0.0, deadline - time.monotonic()))
            if frame.t_capture >= self._settled_at:
                return frame
            self.report.counters.frames_before_settle += 1
            log.debug("frame %d was captured before the last pick ended; taking a newer one", frame.seq)

    def _pick(self, target: Target, seen: Seen, tool: np.ndarray, age_ms: float, truth: Any) -> PickRecord | None:
        """Pick the (coarse) target; the refine runs while the first move does and may choose another carton."""
        c, r = self.report.counters, self.report
        t0 = time.monotonic()
        gripped_before = len(self.gripped)
        retarget = None
        if seen.refine is not None:
            def retarget() -> Target | None:
                refined = plan_frame(seen, tool, self.config, self.skipped_world_m, refine=seen.refine)
                if refined.target is not None and refined.target.index != target.index:
                    c.retargets += 1
                return refined.target
        self._in_pick = True  # an error that ends the run from inside the pick counts it as failed (run())
        try:
            outcome = self.picker.pick(target, retarget=retarget, status=self.picker.last_status)
        except McuNotReady as exc:
            self._in_pick = False
            self._make_ready(exc.status)  # no pick was started: nothing to count but the fault
            return None
        except NoTarget as exc:
            self._in_pick = False
            c.refine_aborts += 1
            c.empty_frames += 1
            log.warning("no pick from this frame: %s", exc)
            self._settled_at = time.monotonic()
            return None
        except McuResetDetected as exc:
            outcome = self._after_reset(exc, t0)
        except (MotionFailed, CommandFailed, EnvelopeError) as exc:
            log.warning("pick failed: %s", exc)
            outcome = PickOutcome(False, str(exc), 0, time.monotonic() - t0)
            self._recover_after_failure()
        except LinkTimeout as exc:
            c.link_faults += 1
            log.error("link fault during pick: %s", exc)
            outcome = PickOutcome(False, f"link: {exc}", 0, time.monotonic() - t0)
            self._recover_after_failure()
        self._in_pick = False  # (not in a finally: run() must see it set when an error ends the run mid-pick)
        c.empty_frames = 0  # a pick was attempted: the frames without one start counting again
        target = outcome.target or target
        ids, faces_world_m = truth_faces(truth)
        truth_known = truth is not None
        aimed_at = match_truth(target.face_world_m[None], ids, faces_world_m)[0][0]
        self._settled_at = time.monotonic()
        if outcome.ok:
            c.picks_ok += 1
            self._faults_in_row = 0
        else:
            c.picks_failed += 1
            if outcome.reason == "no vacuum seal":
                c.skipped_cartons += 1
                self.skipped_world_m.append(target.face_world_m)
        c.grasp_retries += max(0, outcome.grasps - 1)
        r.cycle_s.append(outcome.cycle_s)
        gripped = [f"c{g}" for g in self.gripped[gripped_before:]]
        carton = gripped[-1] if gripped else aimed_at
        if gripped and aimed_at is not None and aimed_at != carton:
            c.wrong_carton += 1
            log.warning("aimed at carton %s but gripped %s", aimed_at, carton)
        error_mm = error_xyz_mm = None
        if carton in ids:
            error_xyz_mm = (target.face_world_m - faces_world_m[ids.index(carton)]) * 1e3
            error_mm = float(np.linalg.norm(error_xyz_mm))
            if outcome.ok:  # the summary's "picked cartons": a failed pick's carton was not picked
                r.pick_error_mm.append(error_mm)
        return PickRecord(
            n=c.picks_ok + c.picks_failed,
            carton=carton or f"det{target.index}",
            xyz_world_m=[round(float(v), 4) for v in target.face_world_m],
            error_mm=round(error_mm, 2) if error_mm is not None else None,
            error_xyz_mm=[round(float(v), 1) for v in error_xyz_mm] if error_xyz_mm is not None else None,
            outcome=outcome,
            frame_age_ms=round(age_ms, 1),
            truth_known=truth_known,
            aimed_at=aimed_at if aimed_at != carton else None,
        )

    def _after_reset(self, exc: McuResetDetected, t0: float) -> PickOutcome:
        """The MCU rebooted mid-cycle: count it, re-home, and report this pick as failed."""
        c = self.report.counters
        c.mcu_resets += 1
        held = self.picker.holding
        self.picker.holding = False
        log.warning("MCU reset mid-cycle (%s); re-homing%s", exc, " (the held carton was vented)" if held else "")
        self._home()
        return PickOutcome(False, "MCU reset mid-cycle", 0, time.monotonic() - t0)

    def _start_up(self) -> None:
        """Home, after clearing a fault the MCU kept from before (the host went away: WATCHDOG).

        A carton still on the cup from an earlier run (stopped while holding one: the MCU keeps the suction on)
        is known from the MCU's own status, not from this process's memory: it is put down before any pick.
        """
        status = self.link.get_status()
        if status.suction_on and status.vacuum_ok:
            self.picker.holding = True
            log.warning("a carton is on the cup from before this run (suction on, vacuum %.0f kPa): homing with it, "
                        "then putting it down at the place position before picking", status.vacuum_kpa)
        if status.state in ("FAULT", "ESTOP"):
            self._make_ready(status)
            return
        self._home()
        if self.picker.holding:
            self.picker.put_down()

    def _home(self) -> None:
        for attempt in range(3):
            try:
                log.info("homing the gantry")  # seconds on a real one, with nothing else to show meanwhile
                t0 = time.monotonic()
                self.picker.home()
                self.report.counters.rehomes += 1
                log.info("homed in %.1f s", time.monotonic() - t0)
                return
            except McuResetDetected as exc:
                self.report.counters.mcu_resets += 1
                log.warning("MCU reset while homing (%s); homing again", exc)
            except LinkTimeout as exc:
                self.report.counters.link_faults += 1
                log.error("link fault while homing (%s); retrying", exc)
            except MotionFailed as exc:
                # The MCU faulted mid-home (a watchdog trip on a noisy line, a stall): cleared and homed again,
                # within the same three tries.
                status = self.link.get_status()
                if status.state != "FAULT" or "ESTOP" in status.faults:
                    raise
                self.report.counters.mcu_faults += 1
                faults = ", ".join(status.faults) or status.state
                log.warning("MCU fault %s while homing (%s); clearing it and homing again", faults, exc)
                self._reset_fault(faults)
        raise LinkError("could not home the gantry after 3 tries")

    def _reset_fault(self, faults: str, tries: int = 5, wait_s: float = 0.5) -> None:
        """RESET a faulted MCU; a condition still present (a jam not yet freed) is retried for a few seconds."""
        for attempt in range(tries):
            try:
                self.link.reset()
                return
            except CommandFailed as exc:
                if attempt == tries - 1:
                    raise McuFaultPersists(f"the MCU fault {faults} cannot be cleared ({exc}); free the cause, "
                                           "then start again") from None
                log.warning("MCU fault %s cannot be cleared yet (%s); trying again in %.1f s", faults, exc, wait_s)
                self.stop.wait(wait_s)

    def _recover_after_failure(self) -> None:
        """After a failed pick: clear an MCU fault, or stop the gantry and vent unless a carton is held."""
        try:
            status = self.link.get_status()
            if status.state in ("FAULT", "ESTOP"):
                self._make_ready(status)  # the MCU has stopped the motors itself
                return
            self.picker.safe_stop()
            if not self.picker.holding:
                self.link.suction(False)
        except McuResetDetected as exc:
            self.report.counters.mcu_resets += 1
            log.warning("MCU reset after a failed pick (%s); re-homing", exc)
            self._home()
        except CommandFailed as exc:
            log.error("MCU refused a command while recovering: %s", exc)
        except LinkError as exc:
            self.report.counters.link_faults += 1
            log.error("link fault while recovering: %s", exc)

    def _make_ready(self, status: Any) -> None:
        """Get an MCU that is faulted, or not homed, back to picking; never clears an e-stop.

        A fault (watchdog, stall, limit...) is cleared with RESET and the gantry re-homed, at most
        MAX_FAULTS_IN_ROW times without a good pick in between. A latched e-stop is left for an operator
        (console reset, then home); until then no pick starts, and a bounded run ends.
        """
        c = self.report.counters
        faults = ", ".join(status.faults) or status.state
        if status.state == "ESTOP" or "ESTOP" in status.faults:
            if not self.estop_latched:
                c.estops += 1
                log.error("e-stop latched on the MCU: nothing moves until an operator clears it (reset, then home)")
            self.estop_latched = True
            return
        self.estop_latched = False
        if status.state == "FAULT":
            c.mcu_faults += 1
            self._faults_in_row += 1
            if self._faults_in_row > MAX_FAULTS_IN_ROW:
                raise McuFaultPersists(f"the MCU faulted {self._faults_in_row} times without a good pick in "
                                       f"between (last: {faults}); not clearing it again")
            log.warning("MCU fault %s (%s): clearing it and re-homing", faults,
                        "a carton is held" if self.picker.holding else "no carton held")
            try:
                self.link.reset()
            except CommandFailed as exc:
                log.error("MCU fault %s cannot be cleared yet (%s); trying again next frame", faults, exc)
                return
        else:
            log.warning("MCU not homed (state %s): homing", status.state)
        self._home()
        if self.picker.holding:
            self.picker.put_down()

    def _tool_world_m(self) -> np.ndarray | None:
        """Where the tool is (3,) world m; None (counted, logged) when the MCU does not answer."""
        try:
            try:
                return self.picker.tool_world_m()
            except McuResetDetected as exc:
                self.report.counters.mcu_resets += 1
                log.warning("MCU reset between picks (%s); re-homing", exc)
                self._home()
                return self.picker.tool_world_m()
        except LinkTimeout as exc:
            self.report.counters.link_faults += 1
            log.error("link fault between picks: %s", exc)
            return None

    def _safe_stop(self) -> None:
        try:
            self.picker.safe_stop()
        except LinkError as exc:
            self.report.counters.link_faults += 1
            log.error("could not send STOP: %s", exc)

    def _final_status(self) -> dict[str, Any]:
        try:
            s = self.link.get_status()
        except (LinkError, OSError) as exc:
            return {"error": str(exc)}
        return _status_dict(s)

    def _tick(self, first_frame: bool = False) -> None:
        """Progress: READY at the first processed frame, then WATCHDOG=1 and now and then STATUS.

        Only processed frames and the bounded waits inside a pick step count as progress; a frame
        timeout does not, so a camera that stays silent for WatchdogSec gets the service restarted.
        Before READY systemd's watchdog is not armed, and homing at start-up sends nothing.
        """
        if self.bridge is not None and not first_frame:
            self.control.while_busy(self.bridge)  # waiting on a motion: the console still sees the gantry
        if self.notifier is None:
            return
        c = self.report.counters
        now = time.monotonic()
        if first_frame and not self._ready_sent:
            self.notifier.ready("picking: model loaded, link up, first frame processed")
            self._ready_sent = True
            self._status_mark = (now, c.frames)
        if not self._ready_sent:
            return
        self.notifier.progress()
        t_mark, frames_mark = self._status_mark
        if now - t_mark >= self.config.service.status_interval_s:
            fps = (c.frames - frames_mark) / (now - t_mark)
            self.notifier.status(f"picks {c.picks_ok} ok {c.picks_failed} failed, {fps:.1f} FPS, frames {c.frames}")
            self._status_mark = (now, c.frames)

    def attach_console(self, bridge: Any, control: Any) -> None:
        """Publish every frame to the console bridge and take operator commands through `control`."""
        self.bridge, self.control = bridge, control
        self.picker.auto_ok = lambda: control.auto_enabled

    def _publish(self, frame: StereoFrame, seen: Seen, target: Target | None, e2e_ms: float) -> None:
        if self.bridge is None:
            return
        from console.bridge import Snapshot  # the console is optional; only a loop with one on imports it

        queue = [{"det": int(i), "xyz_world_m": [round(float(v), 4) for v in seen.xyz_world_m[i]],
                  "state": "next" if target is not None and i == target.index else "seen"}
                 for i in np.flatnonzero(seen.ok)]
        status = self.picker.last_status  # read by the planner for this frame: no second round trip
        self.bridge.publish(Snapshot(
            seq=frame.seq, t_capture=frame.t_capture, frame_bgr=seen.left_rect, dets=seen.dets,
            xyz_world_m=seen.xyz_world_m, pick_queue=queue,
            target=next((q for q in queue if q["state"] == "next"), None),
            stage_ms=dict(seen.stage_ms), e2e_ms=e2e_ms, link=self.link.stats, mcu=status,
            counters=dict(self.report.counters.__dict__), mode=self.control.mode, system_on=self.control.system_on))


def _status_dict(s: Any) -> dict[str, Any]:
    if isinstance(s, dict):
        return s
    if hasattr(s, "__dataclass_fields__"):
        return {k: getattr(s, k) for k in s.__dataclass_fields__}
    return {k: v for k, v in vars(s).items() if not k.startswith("_")}


def _link_stats(link: Any) -> dict[str, Any]:
    """The link's counters and RTT percentiles (LinkStats.as_dict), not its raw RTT samples."""
    stats = link.stats
    stats = stats() if callable(stats) else stats
    return stats.as_dict() if hasattr(stats, "as_dict") else _status_dict(stats)
