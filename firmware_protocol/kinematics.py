"""Gantry kinematics for the emulator: per-axis limits and rest-to-rest trapezoidal straight-line moves.

Positions are float micrometres, times float seconds on the emulator's mechanical clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class AxisLimits:
    """One axis: soft envelope (what MOVE_TO may target) and its drive limits."""

    min_um: int
    max_um: int
    vmax_um_s: float  # the drive's top speed
    amax_um_s2: float  # the drive's acceleration


@dataclass(frozen=True)
class Phase:
    """Constant acceleration for `duration_s`, starting at speed `v0_um_s` along the path."""

    duration_s: float
    v0_um_s: float
    a_um_s2: float

    @property
    def length_um(self) -> float:
        """Path length covered by the phase."""
        return self.v0_um_s * self.duration_s + 0.5 * self.a_um_s2 * self.duration_s ** 2


class PathMotion:
    """A straight line from `start_um` along unit vector `direction`, following phases that end at rest."""

    def __init__(self, t0_s: float, start_um: tuple[float, float, float],
                 direction: tuple[float, float, float], phases: list[Phase]):
        self.t0_s = t0_s
        self.start_um = start_um
        self.direction = direction
        self.phases = [p for p in phases if p.duration_s > 0]
        self.duration_s = sum(p.duration_s for p in self.phases)
        self.length_um = sum(p.length_um for p in self.phases)

    @property
    def t_end_s(self) -> float:
        """When the motion comes to rest."""
        return self.t0_s + self.duration_s

    def distance_and_speed(self, t_s: float) -> tuple[float, float]:
        """(path distance um, path speed um/s) at time t_s, clamped to the motion's span."""
        dt = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        s = 0.0
        for phase in self.phases:
            if dt <= phase.duration_s:
                return s + phase.v0_um_s * dt + 0.5 * phase.a_um_s2 * dt * dt, phase.v0_um_s + phase.a_um_s2 * dt
            s += phase.length_um
            dt -= phase.duration_s
        return self.length_um, 0.0

    def position_um(self, t_s: float) -> tuple[float, float, float]:
        """Commanded position at time t_s."""
        s, _ = self.distance_and_speed(t_s)
        return tuple(p + d * s for p, d in zip(self.start_um, self.direction))

    def decelerate_from(self, t_s: float, accel_um_s2: float) -> "PathMotion":
        """The motion that brakes this one to rest from time t_s at `accel_um_s2`."""
        _, v = self.distance_and_speed(t_s)
        start = self.position_um(t_s)
        if v <= 0 or accel_um_s2 <= 0:
            return PathMotion(t_s, start, self.direction, [])
        return PathMotion(t_s, start, self.direction, [Phase(v / accel_um_s2, v, -accel_um_s2)])


def trapezoid_phases(length_um: float, v_um_s: float, a_um_s2: float) -> list[Phase]:
    """Rest-to-rest phases over `length_um`: accelerate, cruise, decelerate (a triangle when too short)."""
    if length_um <= 0:
        return []
    if v_um_s * v_um_s / a_um_s2 >= length_um:  # never reaches v: triangular profile
        v_peak = math.sqrt(length_um * a_um_s2)
        t_ramp = v_peak / a_um_s2
        return [Phase(t_ramp, 0.0, a_um_s2), Phase(t_ramp, v_peak, -a_um_s2)]
    t_ramp = v_um_s / a_um_s2
    t_cruise = (length_um - v_um_s * t_ramp) / v_um_s
    return [Phase(t_ramp, 0.0, a_um_s2), Phase(t_cruise, v_um_s, 0.0), Phase(t_ramp, v_um_s, -a_um_s2)]


def path_limits(direction: tuple[float, float, float], axes: tuple[AxisLimits, ...]) -> tuple[float, float]:
    """(max path speed, max path acceleration) so that no axis exceeds its own limits."""
    v = a = math.inf
    for d, axis in zip(direction, axes):
        if abs(d) > 1e-12:
            v = min(v, axis.vmax_um_s / abs(d))
            a = min(a, axis.amax_um_s2 / abs(d))
    return v, a


def line_move(t0_s: float, start_um: tuple[float, float, float], target_um: tuple[float, float, float],
              speed_um_s: float, axes: tuple[AxisLimits, ...]) -> PathMotion:
    """A coordinated rest-to-rest move from start to target at most at `speed_um_s` along the path."""
    delta = [t - s for s, t in zip(start_um, target_um)]
    length = math.sqrt(sum(d * d for d in delta))
    if length < 1e-9:
        return PathMotion(t0_s, start_um, (0.0, 0.0, 0.0), [])
    direction = tuple(d / length for d in delta)
    v_axes, a_path = path_limits(direction, axes)
    return PathMotion(t0_s, start_um, direction, trapezoid_phases(length, min(speed_um_s, v_axes), a_path))


def move_duration_s(distance_um: float, speed_um_s: float, accel_um_s2: float) -> float:
    """Closed form of a rest-to-rest trapezoid's duration (what MOTION_DONE timing is checked against)."""
    if distance_um <= 0:
        return 0.0
    if speed_um_s * speed_um_s / accel_um_s2 >= distance_um:
        return 2.0 * math.sqrt(distance_um / accel_um_s2)
    return distance_um / speed_um_s + speed_um_s / accel_um_s2
