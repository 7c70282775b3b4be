"""Choosing the next carton, and the grasp sequence that picks it over the link.

Choice (a pure function of the located cartons): boxes that lie mostly inside more confident ones
(`covered_by_better`: one straddling two cartons) are left out by the loop; cartons whose stereo match is less confident than
`planner.min_confidence` (refined) or `planner.min_coarse_confidence` (coarse) are never picked; of the rest, the top row goes first (face centres within
`row_tolerance_m` of the highest), and within it the carton nearest the tool. A carton whose standoff or
face point lies outside the workspace envelope, or that was skipped earlier, is passed over. Given the
detection boxes, a carton with any other detection above it in its column (an unlocated, low-confidence,
skipped or unreachable carton still on the stack) is never picked: it would be pulled from under that one
(`column_blocked`). The loop
gives coarse face centres and a `refine` callback: the carton chosen is refined (the locate stage's full
sub-pixel fit and front-face narrowing) and the choice made again, so only the target pays for it.

The sequence (every point is checked against the envelope before its move is sent, in `Picker.move`):

    0. the first move (back to the travel plane, or along it to the point above the carton) goes out on the
       coarse face; while the gantry travels, `retarget` refines the choice (the locate stage's full fit), so
       the refine is off the frame-to-first-command path. A refine that moves the face re-aims the tool at
       the travel plane; one that rejects every carton ends the pick there (`NoTarget`), nothing gripped
    1. move above: to the standoff, `standoff_m` in front of the face (via the travel plane in front of the stack)
    2. approach along +Y to the face (+ `press_m`), slowly
    3. suction on
    4. wait for vacuum >= `vacuum_min_kpa`; no seal: vent, back off, and retry `retry_press_step_m` deeper,
       then as much shallower than the first press (the face was farther or nearer than located); after
       `attempts` grasps skip the carton
    5. retract to the standoff, then to the travel plane
    6. move to the place position
    7. release, and wait for the vacuum to fall
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from edge_runtime import fastpath
from edge_runtime.config import PlannerConfig, WorkspaceConfig
from edge_runtime.errors import ColdpickError
from firmware_protocol.errors import CommandFailed, LinkError, LinkTimeout, MotionFailed

log = logging.getLogger("coldpick.plan")

TRAVEL_TO_CARTON = "travel to the carton"
# A detection index -> its refined face centre (3,) world m, confidence, ok (see choose_target).
Refine = Callable[[int], tuple[np.ndarray, float, bool]]


class EnvelopeError(ColdpickError):
    """A move would leave the workspace envelope; it was not sent."""


class StopRequested(Exception):
    """SIGINT/SIGTERM (or the operator) asked the loop to stop; motion has been stopped."""


class NoTarget(Exception):
    """The refine during the first move rejected every carton: the pick ended at the travel plane."""


class McuNotReady(Exception):
    """The MCU is in FAULT or ESTOP, or not homed, so a pick was not started; `status` says why."""

    def __init__(self, status: Any):
        why = ", ".join(status.faults) or ("not homed" if not status.homed else "no fault bits")
        super().__init__(f"MCU in {status.state} ({why})")
        self.status = status


@dataclass(frozen=True)
class Target:
    """The carton to pick: its row in the frame's detections and the points of the sequence (world m)."""

    index: int
    face_world_m: np.ndarray  # (3,) centre of the front face
    standoff_world_m: np.ndarray  # (3,) `standoff_m` in front of it
    contact_world_m: np.ndarray  # (3,) the face pushed in by `press_m`: where the cup seals
    travel_y_m: float  # the plane in front of every seen face, where the tool moves sideways
    confidence: float


@dataclass
class Choice:
    """The chosen target (or None) and why the others were passed over."""

    target: Target | None
    candidates: int = 0
    low_confidence: int = 0
    outside_envelope: int = 0
    skipped_before: int = 0
    blocked: int = 0  # pickable cartons left alone: another detection lies above them in their column
    covered: int = 0  # located boxes left out as lying mostly inside more confident ones (the loop's plan_frame)
    refined: int = 0  # cartons refined to choose this one (with a `refine` callback)
    refine_rejected: int = 0  # of those, the ones the refine rejected (occluded, ambiguous, ...)


def covered_by_better(dets: np.ndarray) -> np.ndarray:
    """(M,) fraction of each box's area inside more confident boxes; dets (M, >=5) xyxy_px, conf.

    A box that straddles two neighbouring cartons overlaps each too little for NMS to drop it, yet lies
    almost wholly inside the two better boxes: its centre is on the seam between them, not on a carton.
    """
    dets = np.asarray(dets, dtype=np.float64).reshape(-1, max(5, np.shape(dets)[-1] if np.ndim(dets) == 2 else 6))
    x1, y1, x2, y2, conf = dets[:, 0], dets[:, 1], dets[:, 2], dets[:, 3], dets[:, 4]
    area = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)
    iw = np.clip(np.minimum(x2[:, None], x2[None]) - np.maximum(x1[:, None], x1[None]), 0, None)
    ih = np.clip(np.minimum(y2[:, None], y2[None]) - np.maximum(y1[:, None], y1[None]), 0, None)
    better = conf[None, :] > conf[:, None]  # [i, j]: box j is more confident than box i
    inside = (iw * ih * better).sum(axis=1)
    return np.minimum(inside / np.maximum(area, 1e-9), 1.0)


def column_blocked(boxes_px: np.ndarray, on_stack: np.ndarray | None = None, min_overlap: float = 0.25) -> np.ndarray:
    """(M,) bool: box i has another box j above it in its column; boxes (M, >=4) xyxy_px, left image.

    "Above" is j's centre higher in the image than i's top edge; "its column" is a horizontal overlap of
    at least `min_overlap` of the narrower box. Only boxes with on_stack[j] (default all) count as being
    above: the loop leaves out boxes straddling two cartons (covered_by_better), which stand for no carton.
    Image rows, not world heights, so an unlocated box (no world position) blocks just the same.
    """
    b = np.asarray(boxes_px, dtype=np.float64)
    m = len(b)
    b = b.reshape(m, -1)[:, :4] if m else np.zeros((0, 4))
    on_stack = np.ones(m, bool) if on_stack is None else np.asarray(on_stack, dtype=bool).reshape(m)
    x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    overlap = np.minimum(x1[:, None], x1[None]) - np.maximum(x0[:, None], x0[None])
    narrower = np.minimum((x1 - x0)[:, None], (x1 - x0)[None])
    cy = (y0 + y1) / 2
    above = (cy[None, :] < y0[:, None]) & (overlap >= min_overlap * np.maximum(narrower, 1e-9))  # [i, j]: j above i
    above &= on_stack[None, :] & ~np.eye(m, dtype=bool)
    return above.any(axis=1)


def box_relations(dets: np.ndarray, max_covered_frac: float, min_overlap: float = 0.25,
                  fast: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """covered_by_better(dets) (M,) and column_blocked(dets, covered <= max_covered_frac, min_overlap) (M,) bool.

    What plan_frame asks of a frame's boxes, in one call of the compiled kernel where it is built
    (edge_runtime.fastpath: fast=None takes it, False the two numpy functions above, which define it). On the
    2-core box the numpy pair cost 0.11 ms a frame, about 20 small-array calls each paid cold after inference.
    """
    kernels = fastpath.use(fast)
    d = np.asarray(dets)
    if kernels is None or d.dtype != np.float32 or d.ndim != 2 or d.shape[1] < 5:  # (the detector's are float32)
        covered = covered_by_better(dets)
        return covered, column_blocked(dets, covered <= max_covered_frac, min_overlap)
    covered, blocked = np.empty(len(d), np.float64), np.empty(len(d), bool)
    kernels.relations(np.ascontiguousarray(d, np.float32), float(max_covered_frac), float(min_overlap), covered,
                      blocked)
    return covered, blocked


def choose_target(
    xyz_world_m: np.ndarray,
    confidence: np.ndarray,
    ok: np.ndarray,
    tool_world_m: np.ndarray,
    planner: PlannerConfig,
    workspace: WorkspaceConfig,
    skipped_world_m: list[np.ndarray] = (),
    refine: Refine | None = None,
    blocked: np.ndarray | None = None,
    refined: np.ndarray | None = None,
) -> Choice:
    """Top row first, then nearest the tool; xyz_world_m (M, 3) face centres, confidence (M,), ok (M,).

    `blocked` (M,) bool (column_blocked of the boxes): those cartons are never picked, however sure.
    `refined` (M,) bool: which faces are refined (default: all, or none with `refine`). A refined face must
    be `planner.min_confidence` sure; a coarse one `planner.min_coarse_confidence` (it is refined before
    any pick, with `refine`, or only travelled to, by the loop's first move).

    With `refine`, the given positions are coarse (edge_runtime.locate, refine=False): the carton chosen
    is refined (`refine(i)` -> its accurate face centre (3,) world m, confidence, ok) and the choice made
    again with that, until the carton chosen is one already refined (a refined carton still in the top row
    goes before unrefined ones there). A carton the refine rejects drops out, so the next one is tried; at
    most every carton is refined once. The target is always refined.
    """
    m = len(ok) if type(ok) is list else len(np.asarray(ok).reshape(-1))
    if refine is None:  # (lists pass through to _choose as they are: plan_frame hands it Python lists)
        exact = [True] * m if refined is None else as_list(refined, m, bool)
        return _choose(xyz_world_m, confidence, ok, tool_world_m, planner, workspace, skipped_world_m, (), blocked,
                       exact)
    exact = np.zeros(m, bool) if refined is None else np.array(refined, dtype=bool).reshape(m)
    xyz = np.array(xyz_world_m, dtype=np.float64).reshape(-1, 3)
    conf = np.array(confidence, dtype=np.float64).reshape(-1)
    good = np.array(ok, dtype=bool).reshape(-1)
    done: list[int] = []
    while True:
        # A refined carton still in the top row is taken over an unrefined neighbour nearer the tool: the
        # coarse centres move when refined, and chasing the nearest would refine the whole row every frame.
        choice = _choose(xyz, conf, good, tool_world_m, planner, workspace, skipped_world_m,
                         [i for i in done if good[i]], blocked, exact)
        if choice.target is None or choice.target.index in done:
            break
        i = choice.target.index
        done.append(i)
        xyz[i], conf[i], good[i] = refine(i)
        exact[i] = True
    choice.refined = len(done)
    choice.refine_rejected = int((~good[done]).sum()) if done else 0
    return choice


def as_list(values: Any, m: int, dtype: Any) -> list:
    """(m,) values as a Python list: a list as it is, anything else through numpy (checked to hold m)."""
    if type(values) is list and len(values) == m:
        return values
    if type(values) is np.ndarray and values.shape == (m,) and values.dtype == dtype:
        return values.tolist()
    return np.asarray(values, dtype=dtype).reshape(m).tolist()


def _choose(xyz_world_m, confidence, ok, tool_world_m, planner: PlannerConfig, workspace: WorkspaceConfig,
            skipped_world_m, prefer: list[int] = (), blocked: np.ndarray | None = None,
            refined: np.ndarray | None = None) -> Choice:
    """choose_target on fixed positions; within the top row, the cartons in `prefer` (refined) go first.

    In Python floats over the frame's few boxes: it runs on every frame right after inference, where the
    two dozen small numpy calls it once made, each paid cold, took 0.25 ms (the probe
    docs/notes/2026-12-22/probes/choose_equivalence.py held the two to the same choices).
    """
    xyz = np.asarray(xyz_world_m, dtype=np.float64).reshape(-1, 3)
    m = len(xyz)
    faces = xyz.tolist()
    conf = as_list(confidence, m, np.float64)
    oks = as_list(ok, m, bool)
    exact = None if refined is None else as_list(refined, m, bool)
    held = None if blocked is None else as_list(blocked, m, bool)
    choice = Choice(target=None, candidates=m)
    good = [oks[i] and math.isfinite(faces[i][0]) and math.isfinite(faces[i][1]) and math.isfinite(faces[i][2])
            for i in range(m)]
    sure = [good[i] and conf[i] >= (planner.min_confidence if exact is None or exact[i]
                                    else planner.min_coarse_confidence) for i in range(m)]
    choice.low_confidence = sum(g and not s for g, s in zip(good, sure))
    if not any(sure):
        return choice
    # The travel plane sits a standoff in front of the nearest face seen, so sideways moves clear the stack.
    travel_y_m = max(min(faces[i][1] for i in range(m) if good[i]) - planner.standoff_m, workspace.y_m[0])
    pickable = []
    for i in range(m):
        if not sure[i]:
            continue
        if held is not None and held[i]:
            choice.blocked += 1
            continue
        x, y, z = face = faces[i]
        if any(math.dist(face, s) <= planner.skip_radius_m for s in skipped_world_m):
            choice.skipped_before += 1
            continue
        standoff, contact = (x, y - planner.standoff_m, z), (x, y + planner.press_m, z)
        travel = (x, min(travel_y_m, standoff[1]), z)
        if not all(workspace.contains(p) for p in (standoff, contact, travel)):
            choice.outside_envelope += 1
            continue
        pickable.append(i)
    if not pickable:
        return choice
    top_z = max(faces[i][2] for i in pickable)
    row = [i for i in pickable if faces[i][2] >= top_z - planner.row_tolerance_m]
    row = [i for i in row if i in prefer] or row
    tool = np.asarray(tool_world_m, dtype=np.float64).reshape(3).tolist()
    best = min(row, key=lambda i: math.dist(faces[i], tool))  # the first of equals, as np.argmin
    face = xyz[best].copy()
    choice.target = Target(
        index=best,
        face_world_m=face,
        standoff_world_m=face - np.array([0.0, planner.standoff_m, 0.0]),
        contact_world_m=face + np.array([0.0, planner.press_m, 0.0]),
        travel_y_m=min(travel_y_m, faces[best][1] - planner.standoff_m),
        confidence=conf[best],
    )
    return choice


@dataclass
class PickOutcome:
    """What one pick attempt sequence did: ok, why not, how many grasps, and how long it took."""

    ok: bool
    reason: str
    grasps: int
    cycle_s: float
    steps_s: dict[str, float] = field(default_factory=dict)
    target: Target | None = None  # the carton the sequence went for (the refined one, with a retarget)


def probe_offset(grasp: int) -> int:
    """How many retry steps deeper (+) or shallower (-) grasp 1, 2, 3, 4, 5... presses: 0, +1, -1, +2, -2..."""
    k = grasp // 2
    return k if grasp % 2 == 0 else -k


def to_um(xyz_world_m: Any) -> tuple[int, int, int]:
    """World metres (3,) -> the wire's int32 micrometres."""
    return tuple(int(round(float(v) * 1e6)) for v in xyz_world_m)


class Picker:
    """Runs the grasp sequence over a HostLink; the only place in the loop that sends motion."""

    POLL_S = 0.05  # how often a wait looks at the stop flag and the vacuum

    def __init__(self, link: Any, planner: PlannerConfig, workspace: WorkspaceConfig,
                 stop: threading.Event | None = None, tick: Any = None):
        self.link, self.planner, self.workspace = link, planner, workspace
        self.stop = stop or threading.Event()
        self.tick = tick or (lambda: None)  # called while waiting, so a watchdog sees progress
        self.holding = False
        self.last_status: Any = None  # the MCU status tool_world_m read; the console shows it
        # May the automatic sequence go on? The console's system switch and mode (EdgeLoop.attach_console).
        # Its STOP only ends the motion in flight; between motions (waiting for vacuum) the pick checks this.
        self.auto_ok: Any = lambda: True

    def tool_world_m(self) -> np.ndarray:
        """Where the tool is now (3,) world metres, from the MCU's status.

        The status the MCU's own heartbeats and events keep current (HostLink.known_status) when the tool
        is at rest and that is fresh; otherwise a GET_STATUS round trip (0.6 ms against the emulator, more
        on a real UART), which would sit between every frame's detections and its first command.
        """
        self.last_status = self.link.known_status() or self.link.get_status()
        return np.array([v / 1e6 for v in self.last_status.position_um])  # (one numpy call after inference, not two)

    def home(self) -> None:
        """Home all axes and wait for it."""
        self._check_stop()
        self._wait_motion(self.link.home(), "home")

    def move(self, xyz_world_m: Any, speed_m_s: float, what: str, during: Callable[[], None] | None = None) -> None:
        """Move the tool in a straight line; refused (never sent) when the point is outside the envelope.

        `during` runs once the move is under way (acknowledged), before waiting for it to finish.
        """
        seq = self.send_move(xyz_world_m, speed_m_s, what)
        if during is not None:
            try:
                during()
            except BaseException:
                self.safe_stop()  # nothing may move on unwatched
                raise
        self._wait_motion(seq, what)

    def send_move(self, xyz_world_m: Any, speed_m_s: float, what: str) -> int:
        """Check the point against the envelope (EnvelopeError: never sent) and send the move; its motion seq."""
        if not self.workspace.contains(xyz_world_m):
            ws = self.workspace
            raise EnvelopeError(
                f"{what}: {np.round(np.asarray(xyz_world_m, dtype=float), 4).tolist()} m is outside the envelope "
                f"x {list(ws.x_m)} y {list(ws.y_m)} z {list(ws.z_m)}; not sent"
            )
        self._check_stop()
        x_um, y_um, z_um = to_um(xyz_world_m)
        return self.link.move_to(x_um, y_um, z_um, int(round(speed_m_s * 1e6)))

    def first_move(self, target: Target, tool_world_m: Any) -> tuple[tuple[float, float, float], str]:
        """The sequence's first point and what it is: back to the travel plane, or along it above the carton."""
        travel_y = target.travel_y_m
        tool = np.asarray(tool_world_m, dtype=np.float64)
        if tool[1] > travel_y:  # back out of the stack's way before moving sideways
            return (float(tool[0]), travel_y, float(tool[2])), "back off to travel plane"
        return self.above(target), TRAVEL_TO_CARTON

    @staticmethod
    def above(target: Target) -> tuple[float, float, float]:
        """The point on the travel plane in front of the carton's face."""
        return float(target.face_world_m[0]), float(target.travel_y_m), float(target.face_world_m[2])

    def ready_status(self, status: Any = None) -> Any:
        """The MCU's status (read now unless given), or McuNotReady when a pick must not start from it."""
        status = self.last_status = status if status is not None else self.link.get_status()
        if status.state in ("FAULT", "ESTOP") or not status.homed:
            raise McuNotReady(status)  # nothing sent: the MCU would refuse every move
        return status

    def pick(self, target: Target, retarget: Callable[[], Target | None] | None = None,
             status: Any = None) -> PickOutcome:
        """The whole sequence for one carton: grasp (with retries), carry, release.

        With `retarget` (the target is then a coarse one), it is called once while the first move runs and
        returns the carton to pick after all (refined), or None: then NoTarget is raised once the tool has
        reached the travel plane. `status`: the MCU status the caller read for this choice (else read now).
        """
        t0 = time.monotonic()
        steps: dict[str, float] = {}
        p = self.planner
        status = self.ready_status(status)
        tool = np.asarray(status.position_um, dtype=np.float64) / 1e6

        def step(name: str, fn: Any, *args: Any, **kw: Any) -> Any:
            if not self.auto_ok():
                raise MotionFailed(0, f"not started: automatic motion switched off before {name}", None)
            ts = time.monotonic()
            result = fn(*args, **kw)
            steps[name] = steps.get(name, 0.0) + time.monotonic() - ts
            return result

        first, what = self.first_move(target, tool)
        went_above = what == TRAVEL_TO_CARTON
        log.info("travel to the carton at %s m (tool at %s m)", np.round(target.face_world_m, 3).tolist(),
                 np.round(tool, 3).tolist())
        found: list[Target | None] = []

        def refine_while_moving() -> None:
            tr = time.monotonic()
            found.append(retarget())
            steps["refine"] = time.monotonic() - tr  # inside the first move's time, which it overlaps

        step("move_above" if went_above else "retract", self.move, first, p.travel_speed_m_s, what,
             during=refine_while_moving if retarget is not None else None)
        if retarget is not None:
            if found[0] is None:
                raise NoTarget("the refine rejected every carton; the tool waits at the travel plane")
            if found[0].index != target.index or np.linalg.norm(found[0].face_world_m - target.face_world_m) > 1e-3:
                log.info("refined: the carton at %s m", np.round(found[0].face_world_m, 3).tolist())
            target = found[0]
        travel_y = target.travel_y_m
        if not went_above or np.linalg.norm(np.subtract(first, self.above(target))) > 1e-3:
            step("move_above", self.move, self.above(target), p.travel_speed_m_s, TRAVEL_TO_CARTON)
        if target.standoff_world_m[1] > travel_y:
            step("move_above", self.move, target.standoff_world_m, p.travel_speed_m_s, "standoff")
        grasps = 0
        while not self.holding:
            grasps += 1
            contact = target.contact_world_m + np.array([0.0, probe_offset(grasps) * p.retry_press_step_m, 0.0])
            if not self.workspace.contains(contact):
                contact = target.contact_world_m
            step("approach", self.move, contact, p.approach_speed_m_s, "approach the face")
            step("suction", self.link.suction, True)
            sealed = step("vacuum", self._wait_vacuum, True, p.vacuum_timeout_s)
            if sealed:
                self.holding = True
                log.info("carton held (grasp %d); retracting", grasps)
                break
            log.warning("grasp %d/%d: no vacuum seal on the face at %s", grasps, p.attempts,
                        np.round(target.face_world_m, 3).tolist())
            step("suction", self.link.suction, False)
            step("retract", self.move, target.standoff_world_m, p.approach_speed_m_s, "back off after no seal")
            if grasps >= p.attempts:
                return PickOutcome(False, "no vacuum seal", grasps, time.monotonic() - t0, steps, target)
        step("retract", self.move, target.standoff_world_m, p.approach_speed_m_s, "retract with the carton")
        step("retract", self.move, (target.face_world_m[0], travel_y, target.face_world_m[2]),
             p.travel_speed_m_s, "retract to travel plane")
        place = np.asarray(p.place_world_m)
        step("move_place", self.move, place, p.travel_speed_m_s, "carry to the place position")
        if not self._vacuum_now():
            self.holding = False
            self.link.suction(False)
            return PickOutcome(False, "carton lost in transit", grasps, time.monotonic() - t0, steps, target)
        step("release", self.link.suction, False)
        released = step("release", self._wait_vacuum, False, p.vacuum_timeout_s)
        self.holding = False
        if not released:
            log.warning("vacuum did not fall within %.1f s of venting", p.vacuum_timeout_s)
        return PickOutcome(True, "ok", grasps, time.monotonic() - t0, steps, target)

    def put_down(self) -> None:
        """Carry a held carton to the place position and release it (after a fault was cleared)."""
        p = self.planner
        self.move(p.place_world_m, p.travel_speed_m_s, "carry the held carton to the place position")
        self.link.suction(False)
        if not self._wait_vacuum(False, p.vacuum_timeout_s):
            log.warning("vacuum did not fall within %.1f s of venting", p.vacuum_timeout_s)
        self.holding = False

    def safe_stop(self, settle_s: float = 3.0) -> None:
        """Stop the motors and wait for them to come to rest; suction is left as it is (a held carton stays held)."""
        self.link.stop()
        try:
            self.link.wait_motion_done(timeout_s=settle_s, check=False)
        except LinkTimeout:
            log.error("gantry still moving %.1f s after STOP", settle_s)

    def _check_stop(self) -> None:
        if self.stop.is_set():
            raise StopRequested("stop requested")

    def _wait_motion(self, seq: int, what: str) -> None:
        """Wait for motion `seq` in short slices, so a stop request is seen within POLL_S."""
        deadline = time.monotonic() + self.planner.motion_timeout_s
        while True:
            if self.stop.is_set():
                self.safe_stop()
                raise StopRequested(f"stop requested during: {what}")
            try:
                self.link.wait_motion_done(timeout_s=self.POLL_S, seq=seq)
                return
            except LinkTimeout:
                if time.monotonic() > deadline:
                    self.safe_stop()
                    raise MotionFailed(seq, f"UNFINISHED after {self.planner.motion_timeout_s:g} s ({what}); "
                                            f"stopped", self._position_um()) from None
            except MotionFailed as exc:
                raise MotionFailed(exc.seq, f"{exc.result} during: {what}", exc.position_um) from None
            finally:
                self.tick()

    def _position_um(self) -> tuple[int, int, int] | None:
        """Where the tool is, from a fresh STATUS; None when the MCU does not answer (the error then says nothing)."""
        try:
            return tuple(self.link.get_status().position_um)
        except (LinkError, CommandFailed):
            return None

    def _vacuum_now(self) -> bool:
        return self.link.get_status().vacuum_kpa >= self.planner.vacuum_min_kpa

    def _wait_vacuum(self, want: bool, timeout_s: float) -> bool:
        """Poll the vacuum sensor until it reads held (want=True) or vented (want=False)."""
        deadline = time.monotonic() + timeout_s
        threshold_kpa = self.planner.vacuum_min_kpa * (1.0 if want else 0.5)
        while True:
            if (self.link.get_status().vacuum_kpa >= threshold_kpa) == want:
                return True
            if time.monotonic() > deadline:
                return False
            self._check_stop()
            self.tick()
            time.sleep(self.POLL_S / 2)
