"""Choosing the next carton, and the grasp sequence that picks it over the link.

Choice (a pure function of the located cartons): cartons whose stereo match is less confident than
`planner.min_confidence` are never picked; of the rest, the top row goes first (face centres within
`row_tolerance_m` of the highest), and within it the carton nearest the tool. A carton whose standoff or
face point lies outside the workspace envelope, or that was skipped earlier, is passed over.

The sequence (every point is checked against the envelope before its move is sent, in `Picker.move`):

    1. move above: to the standoff, `standoff_m` in front of the face (via the travel plane in front of the stack)
    2. approach along +Y to the face (+ `press_m`), slowly
    3. suction on
    4. wait for vacuum >= `vacuum_min_kpa`; no seal: vent, back off, retry, and after `attempts` skip the carton
    5. retract to the standoff, then to the travel plane
    6. move to the place position
    7. release, and wait for the vacuum to fall
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from edge_runtime.config import PlannerConfig, WorkspaceConfig
from edge_runtime.errors import ColdpickError

log = logging.getLogger("coldpick.plan")


class EnvelopeError(ColdpickError):
    """A move would leave the workspace envelope; it was not sent."""


class StopRequested(Exception):
    """SIGINT/SIGTERM (or the operator) asked the loop to stop; motion has been stopped."""


class MotionFailed(Exception):
    """A motion ended without reaching its target (stopped, faulted, timed out)."""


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


def choose_target(
    xyz_world_m: np.ndarray,
    confidence: np.ndarray,
    ok: np.ndarray,
    tool_world_m: np.ndarray,
    planner: PlannerConfig,
    workspace: WorkspaceConfig,
    skipped_world_m: list[np.ndarray] = (),
) -> Choice:
    """Top row first, then nearest the tool; xyz_world_m (M, 3) face centres, confidence (M,), ok (M,)."""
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
