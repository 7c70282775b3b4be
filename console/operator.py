"""The operator's commands on the loop's side: mode, system switch, and manual motion through the loop's checks.

The console never touches the link. The loop builds one `OperatorControl` from its link and from its own
checked move (the planner's envelope check, then the link, exactly the path automatic picks take) and
gives the bridge its two entry points:

    control = OperatorControl(link, move=picker.move, standoff_m=cfg.planner.standoff_m)   # plan.Picker.move
    bridge = ConsoleBridge(urgent=control.urgent)       # stop, e-stop, mode, system: from the HTTP thread, at once
    ...
    bridge.dispatch(control.handle)                     # every frame, on the loop thread
    if control.auto_enabled: ...pick as usual...
    control.while_busy(bridge)                          # from the loop's waits on a motion (Picker tick)

The MCU's own e-stop latch and envelope check stay in force underneath (it NACKs), so a refused check
here is a clearer message, never the only guard.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

import numpy as np

from console.bridge import IMMEDIATE_ACTIONS, MANUAL_ACTIONS, Command, link_error_types
from console.errors import CommandRefused
from edge_runtime.errors import ColdpickError

log = logging.getLogger("coldpick.console.operator")

AXIS_INDEX = {"x": 0, "y": 1, "z": 2}
BUSY_PERIOD_S = 0.2  # controller status for the console while the loop waits on a motion

# move(xyz_world_m (3,), speed_m_s, what) -> None: the loop's checked move (edge_runtime.plan.Picker.move:
# envelope check, MOVE_TO, wait for MOTION_DONE); raises when it refuses or the motion fails.
Move = Callable[[np.ndarray, float, str], Any]


class OperatorControl:
    """Mode (auto/manual) and the system switch, plus each operator command run through the loop's checks."""

    def __init__(self, link: Any, move: Move, *, standoff_m: float = 0.15, jog_speed_m_s: float = 0.05,
                 travel_speed_m_s: float = 0.3, tool_world_m: Callable[[], np.ndarray] | None = None,
                 estop_latched: Callable[[], bool] | None = None):
        self.link = link
        self.move = move
        self.standoff_m = standoff_m
        self.jog_speed_m_s = jog_speed_m_s
        self.travel_speed_m_s = travel_speed_m_s
        self._tool_world_m = tool_world_m or self._tool_from_status
        self._estop_latched = estop_latched or self._estop_from_status
        self._lock = threading.Lock()
        self._t_busy = 0.0
        self.mode = "auto"
        self.system_on = True

    @property
    def auto_enabled(self) -> bool:
        """True when the loop may pick on its own: system on and auto mode."""
        with self._lock:
            return self.auto_enabled_locked()

    def auto_enabled_locked(self) -> bool:
        return self.system_on and self.mode == "auto"

    # ---- entry points ------------------------------------------------------------------------

    def urgent(self, cmd: Command) -> str:
        """Stop, e-stop, mode and the system switch, now, from any thread (the link serialises its commands).

        None of them waits for the loop: they set a flag and, where they take the gantry away from the
        automatic loop, stop the motion; a pick in progress then ends short and fails the usual way
        (MotionFailed), with suction kept. While the controller homes (the loop's start-up, a re-home) the
        switches leave the homing be: it ends, and the loop then stays idle in manual or with the system off.
        """
        action, args = cmd.action, cmd.args
        if action == "estop":
            self.link.estop()
            return "e-stop latched on the controller; Reset clears it"
        if action == "stop":
            self.link.stop()
            return "motion stopped"
        with self._lock:
            before = self.auto_enabled_locked()
            if action == "mode":
                self.mode = args["mode"]
            elif action == "system":
                self.system_on = args["on"]
            else:
                raise CommandRefused(f"{action!r} is not an immediate action")
            taken_away = before and not self.auto_enabled_locked()
        what = f"mode {self.mode}" if action == "mode" else f"system {'on' if self.system_on else 'off'}"
        if not taken_away:
            return what
        if self._status().state == "HOMING":
            return f"{what}: homing finishes first, then the loop stays idle"
        self.link.stop()
        return f"{what}: automatic motion stopped, suction kept as it was"

    def while_busy(self, bridge: Any) -> None:
        """While the loop waits on a motion (no frames then): a fresh controller status for the console.

        At most every BUSY_PERIOD_S, so a wait's 20 Hz tick costs the link one STATUS at 5 Hz.
        """
        now = time.monotonic()
        if now - self._t_busy < BUSY_PERIOD_S:
            return
        self._t_busy = now
        try:
            status = self._status()
        except (ColdpickError, *link_error_types()) as exc:
            log.debug("no controller status while busy: %s", exc)
            return
        bridge.update_status(mcu=status, link=self.link.stats, mode=self.mode, system_on=self.system_on)

    def handle(self, cmd: Command) -> str:
        """Run one operator command on the loop thread; raises CommandRefused (or the link's error) to refuse."""
        action, args = cmd.action, cmd.args
        if action in IMMEDIATE_ACTIONS:
            return self.urgent(cmd)
        if action == "reset":
            self.link.reset()
            return "controller reset; home before moving"
        if action in MANUAL_ACTIONS:
            self._require_manual(action)
            if action == "suction":
                self.link.suction(args["on"])
                return "suction on" if args["on"] else "suction off"
            self._require_no_estop(action)
            if action == "home":
                self.link.home()
                return "homing"
            if action == "jog":
                return self._jog(args["axis"], args["step_m"])
            if action == "goto":
                return self._goto(args)
        raise CommandRefused(f"unknown action {action!r}")

    # ---- commands ----------------------------------------------------------------------------

    def _jog(self, axis: str, step_m: float) -> str:
        target_world_m = np.array(self._tool_world_m(), dtype=np.float64)
        target_world_m[AXIS_INDEX[axis]] += step_m
        self.move(target_world_m, self.jog_speed_m_s, f"operator jog {axis}")
        return f"jog {axis} {step_m * 1e3:+.0f} mm to {_fmt(target_world_m)}"

    def _goto(self, args: dict[str, Any]) -> str:
        face_world_m = np.asarray(args["xyz_world_m"], dtype=np.float64)
        standoff_world_m = face_world_m - np.array([0.0, self.standoff_m, 0.0])
        self.move(standoff_world_m, self.travel_speed_m_s, f"operator: to carton #{args['det']}")
        return f"to carton #{args['det']} stand-off {_fmt(standoff_world_m)}"

    # ---- checks --------------------------------------------------------------------------------

    def _require_manual(self, action: str) -> None:
        with self._lock:
            mode, on = self.mode, self.system_on
        if not on:
            raise CommandRefused(f"{action}: the system is off; switch it on first")
        if mode != "manual":
            raise CommandRefused(f"{action}: only in manual mode (the loop is in {mode})")

    def _require_no_estop(self, action: str) -> None:
        if self._estop_latched():
            raise CommandRefused(f"{action}: the e-stop is latched; press Reset first")

    def _status(self) -> Any:
        return self.link.get_status()

    def _tool_from_status(self) -> np.ndarray:
        return np.asarray(self._status().position_world_m, dtype=np.float64)

    def _estop_from_status(self) -> bool:
        st = self._status()
        return st.state == "ESTOP" or "ESTOP" in st.faults


def _fmt(xyz_world_m: np.ndarray) -> str:
    return "(" + ", ".join(f"{c:.3f}" for c in xyz_world_m) + ") m"
