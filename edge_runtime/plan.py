"""Choosing the next carton, and the grasp sequence that picks it over the link.

Choice (a pure function of the located cartons): boxes that lie mostly inside more confident ones
(`covered_by_better`: one straddling two cartons) are left out by the loop; cartons whose stereo match is less confident than
`planner.min_confidence` are never picked; of the rest, the top row goes first (face centres within
`row_tolerance_m` of the highest), and within it the carton nearest the tool. A carton whose standoff or
face point lies outside the workspace envelope, or that was skipped earlier, is passed over. The loop
gives coarse face centres and a `refine` callback: the carton chosen is refined (the locate stage's full
sub-pixel fit and front-face narrowing) and the choice made again, so only the target pays for it.

The sequence (every point is checked against the envelope before its move is sent, in `Picker.move`):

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
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from edge_runtime.config import PlannerConfig, WorkspaceConfig
from edge_runtime.errors import ColdpickError
from firmware_protocol.errors import LinkTimeout, MotionFailed

log = logging.getLogger("coldpick.plan")

# A detection index -> its refined face centre (3,) world m, confidence, ok (see choose_target).
Refine = Callable[[int], tuple[np.ndarray, float, bool]]


class EnvelopeError(ColdpickError):
    """A move would leave the workspace envelope; it was not sent."""


class StopRequested(Exception):
    """SIGINT/SIGTERM (or the operator) asked the loop to stop; motion has been stopped."""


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


def choose_target(
    xyz_world_m: np.ndarray,
    confidence: np.ndarray,
    ok: np.ndarray,
    tool_world_m: np.ndarray,
    planner: PlannerConfig,
    workspace: WorkspaceConfig,
    skipped_world_m: list[np.ndarray] = (),
    refine: Refine | None = None,
) -> Choice:
    """Top row first, then nearest the tool; xyz_world_m (M, 3) face centres, confidence (M,), ok (M,).

    With `refine`, the given positions are coarse (edge_runtime.locate, refine=False): the carton chosen
    is refined (`refine(i)` -> its accurate face centre (3,) world m, confidence, ok) and the choice made
    again with that, until the carton chosen is one already refined (a refined carton still in the top row
    goes before unrefined ones there). A carton the refine rejects drops out, so the next one is tried; at
    most every carton is refined once. The target is always refined.
    """
    if refine is None:
        return _choose(xyz_world_m, confidence, ok, tool_world_m, planner, workspace, skipped_world_m)
    xyz = np.array(xyz_world_m, dtype=np.float64).reshape(-1, 3)
    conf = np.array(confidence, dtype=np.float64).reshape(-1)
    good = np.array(ok, dtype=bool).reshape(-1)
    done: list[int] = []
    while True:
        # A refined carton still in the top row is taken over an unrefined neighbour nearer the tool: the
        # coarse centres move when refined, and chasing the nearest would refine the whole row every frame.
        choice = _choose(xyz, conf, good, tool_world_m, planner, workspace, skipped_world_m,
                         [i for i in done if good[i]])
        if choice.target is None or choice.target.index in done:
            break
        i = choice.target.index
        done.append(i)
        xyz[i], conf[i], good[i] = refine(i)
    choice.refined = len(done)
    choice.refine_rejected = int((~good[done]).sum()) if done else 0
    return choice


def _choose(xyz_world_m, confidence, ok, tool_world_m, planner: PlannerConfig, workspace: WorkspaceConfig,
            skipped_world_m, prefer: list[int] = ()) -> Choice:
    """choose_target on fixed positions; within the top row, the cartons in `prefer` (refined) go first."""
    xyz_world_m = np.asarray(xyz_world_m, dtype=np.float64).reshape(-1, 3)
    confidence = np.asarray(confidence, dtype=np.float64).reshape(-1)
    ok = np.asarray(ok, dtype=bool).reshape(-1)
    choice = Choice(target=None, candidates=len(xyz_world_m))
    good = ok & np.isfinite(xyz_world_m).all(axis=1)
    sure = good & (confidence >= planner.min_confidence)
    choice.low_confidence = int((good & ~sure).sum())
    if not sure.any():
        return choice
    # The travel plane sits a standoff in front of the nearest face seen, so sideways moves clear the stack.
    travel_y_m = max(float(xyz_world_m[good, 1].min()) - planner.standoff_m, workspace.y_m[0])
    pickable = []
    for i in np.flatnonzero(sure):
        face = xyz_world_m[i]
        if any(np.linalg.norm(face - s) <= planner.skip_radius_m for s in skipped_world_m):
            choice.skipped_before += 1
            continue
        standoff = face - np.array([0.0, planner.standoff_m, 0.0])
        contact = face + np.array([0.0, planner.press_m, 0.0])
        travel = np.array([face[0], min(travel_y_m, standoff[1]), face[2]])
        if not all(workspace.contains(p) for p in (standoff, contact, travel)):
            choice.outside_envelope += 1
            continue
        pickable.append(i)
    if not pickable:
        return choice
    idx = np.array(pickable)
    top_z = xyz_world_m[idx, 2].max()
    row = idx[xyz_world_m[idx, 2] >= top_z - planner.row_tolerance_m]
    preferred = np.array([i for i in row if i in prefer], dtype=int)
    row = preferred if len(preferred) else row
    dist = np.linalg.norm(xyz_world_m[row] - np.asarray(tool_world_m, dtype=np.float64), axis=1)
    best = int(row[int(np.argmin(dist))])
    face = xyz_world_m[best].copy()
    choice.target = Target(
        index=best,
        face_world_m=face,
        standoff_world_m=face - np.array([0.0, planner.standoff_m, 0.0]),
        contact_world_m=face + np.array([0.0, planner.press_m, 0.0]),
        travel_y_m=min(travel_y_m, float(face[1]) - planner.standoff_m),
        confidence=float(confidence[best]),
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
        """Where the tool is now (3,) world metres, from the MCU's status."""
        self.last_status = self.link.get_status()
        return np.asarray(self.last_status.position_um, dtype=np.float64) / 1e6

    def home(self) -> None:
        """Home all axes and wait for it."""
        self._check_stop()
        self._wait_motion(self.link.home(), "home")

    def move(self, xyz_world_m: Any, speed_m_s: float, what: str) -> None:
        """Move the tool in a straight line; refused (never sent) when the point is outside the envelope."""
        if not self.workspace.contains(xyz_world_m):
            ws = self.workspace
            raise EnvelopeError(
                f"{what}: {np.round(np.asarray(xyz_world_m, dtype=float), 4).tolist()} m is outside the envelope "
                f"x {list(ws.x_m)} y {list(ws.y_m)} z {list(ws.z_m)}; not sent"
            )
        self._check_stop()
        x_um, y_um, z_um = to_um(xyz_world_m)
        self._wait_motion(self.link.move_to(x_um, y_um, z_um, int(round(speed_m_s * 1e6))), what)

    def pick(self, target: Target) -> PickOutcome:
        """The whole sequence for one carton: grasp (with retries), carry, release."""
        t0 = time.monotonic()
        steps: dict[str, float] = {}
        p = self.planner
        status = self.last_status = self.link.get_status()
        if status.state in ("FAULT", "ESTOP") or not status.homed:
            raise McuNotReady(status)  # nothing sent: the MCU would refuse every move
        tool = np.asarray(status.position_um, dtype=np.float64) / 1e6

        def step(name: str, fn: Any, *args: Any) -> Any:
            if not self.auto_ok():
                raise MotionFailed(0, f"not started: automatic motion switched off before {name}", None)
            ts = time.monotonic()
            result = fn(*args)
            steps[name] = steps.get(name, 0.0) + time.monotonic() - ts
            return result

        travel_y = target.travel_y_m
        log.info("travel to the carton at %s m (tool at %s m)", np.round(target.face_world_m, 3).tolist(),
                 np.round(tool, 3).tolist())
        if tool[1] > travel_y:  # back out of the stack's way before moving sideways
            step("retract", self.move, (tool[0], travel_y, tool[2]), p.travel_speed_m_s, "back off to travel plane")
        step("move_above", self.move, (target.face_world_m[0], travel_y, target.face_world_m[2]),
             p.travel_speed_m_s, "travel to the carton")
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
                return PickOutcome(False, "no vacuum seal", grasps, time.monotonic() - t0, steps)
        step("retract", self.move, target.standoff_world_m, p.approach_speed_m_s, "retract with the carton")
        step("retract", self.move, (target.face_world_m[0], travel_y, target.face_world_m[2]),
             p.travel_speed_m_s, "retract to travel plane")
        place = np.asarray(p.place_world_m)
        step("move_place", self.move, place, p.travel_speed_m_s, "carry to the place position")
        if not self._vacuum_now():
            self.holding = False
            self.link.suction(False)
            return PickOutcome(False, "carton lost in transit", grasps, time.monotonic() - t0, steps)
        step("release", self.link.suction, False)
        released = step("release", self._wait_vacuum, False, p.vacuum_timeout_s)
        self.holding = False
        if not released:
            log.warning("vacuum did not fall within %.1f s of venting", p.vacuum_timeout_s)
        return PickOutcome(True, "ok", grasps, time.monotonic() - t0, steps)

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
                    raise MotionFailed(seq, f"UNFINISHED after {self.planner.motion_timeout_s:.0f} s ({what}); "
                                            f"stopped", (0, 0, 0)) from None
            except MotionFailed as exc:
                raise MotionFailed(exc.seq, f"{exc.result} during: {what}", exc.position_um) from None
            finally:
                self.tick()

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
