"""Operator command bodies: JSON in, a validated (action, args) out, or a BadCommand naming the field.

Validation here is syntax only (types, ranges, known actions). Whether a command may run now (mode,
envelope, e-stop latch) is decided by the loop's handler, with the same checks as automatic picks.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from console.bridge import ACTIONS, Snapshot
from console.errors import ConsoleError

AXES = ("x", "y", "z")


class BadCommand(ConsoleError):
    """A malformed command body (HTTP 400)."""


def parse_command(body: Mapping[str, Any], *, jog_max_step_m: float) -> tuple[str, dict[str, Any]]:
    """Validate a command body such as {"action": "jog", "axis": "x", "step_m": 0.01}."""
    if not isinstance(body, Mapping):
        raise BadCommand("body must be a JSON object")
    action = body.get("action")
    if action not in ACTIONS:
        raise BadCommand(f"action: expected one of {', '.join(sorted(ACTIONS))}, got {action!r}")
    if action == "mode":
        mode = body.get("mode")
        if mode not in ("auto", "manual"):
            raise BadCommand(f"mode: expected 'auto' or 'manual', got {mode!r}")
        return action, {"mode": mode}
    if action == "jog":
        axis = body.get("axis")
        if axis not in AXES:
            raise BadCommand(f"axis: expected one of x, y, z, got {axis!r}")
        step_m = _number(body, "step_m")
        if step_m == 0 or abs(step_m) > jog_max_step_m:
            raise BadCommand(f"step_m: expected a non-zero step within ±{jog_max_step_m} m, got {step_m}")
        return action, {"axis": axis, "step_m": step_m}
    if action in ("suction", "system"):
        on = body.get("on")
        if not isinstance(on, bool):
            raise BadCommand(f"on: expected true or false, got {on!r}")
        return action, {"on": on}
    if action == "goto":
        seq = body.get("seq")
        if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
            raise BadCommand(f"seq: expected the frame number shown, got {seq!r}")
        u, v = _number(body, "u"), _number(body, "v")
        if not (0.0 <= u <= 1.0 and 0.0 <= v <= 1.0):
            raise BadCommand(f"u, v: expected the click as fractions of the image, 0..1, got {u}, {v}")
        return action, {"seq": seq, "u": u, "v": v}
    return action, {}


def resolve_click(snapshot: Snapshot, u: float, v: float) -> dict[str, Any]:
    """The located detection under a click (u, v in 0..1 of the frame), smallest box first; raises BadCommand."""
    if snapshot.frame_bgr is None or snapshot.dets is None or len(snapshot.dets) == 0:
        raise BadCommand(f"frame {snapshot.seq} has no detections to click on")
    h, w = snapshot.frame_bgr.shape[:2]
    x_px, y_px = u * w, v * h
    dets = np.asarray(snapshot.dets, dtype=np.float64)
    inside = (dets[:, 0] <= x_px) & (x_px <= dets[:, 2]) & (dets[:, 1] <= y_px) & (y_px <= dets[:, 3])
    if not inside.any():
        raise BadCommand(f"no carton at ({x_px:.0f}, {y_px:.0f}) px in frame {snapshot.seq}")
    areas = (dets[:, 2] - dets[:, 0]) * (dets[:, 3] - dets[:, 1])
    det = int(np.flatnonzero(inside)[np.argmin(areas[inside])])
    xyz = snapshot.xyz_world_m
    if xyz is None or det >= len(xyz) or not np.isfinite(xyz[det]).all():
        raise BadCommand(f"carton #{det} in frame {snapshot.seq} has no world position (locate failed)")
    return {
        "seq": snapshot.seq,
        "det": det,
        "xyz_world_m": [round(float(c), 4) for c in xyz[det]],
        "conf": round(float(dets[det, 4]), 3),
        "xyxy_px": [round(float(c), 1) for c in dets[det, :4]],
    }


def _number(body: Mapping[str, Any], key: str) -> float:
    value = body.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise BadCommand(f"{key}: expected a number, got {value!r}")
    return float(value)
