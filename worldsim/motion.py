"""Defender motion on the perimeter, intruder kinematics and the capture rule.

Rules (paper, "Discrete Perimeter Defense Problem"):

- Intruder j moves radially inward at constant speed v_I and reaches the perimeter at
  t_j, so r_j(t) = 1 + v_I * (t_j - t) (eq. -dr/dt = v_I).
- A defender moves along the perimeter at most at ``speed`` rad/s, always the shorter
  way. It starts at the centre of its segment.
- Capture: intruder j is captured when some defender is in segment s_j at t_j (the
  paper's Q(I_j)). A defender passing through s_j at t_j also captures it.

A defender flies its chain (ordered intruders) with a fixed controller, a pure function
of its position and the time: its target is the first chain task still ahead in time
and still reachable (``protocol.geometry.leg_feasible``: arc / speed <= t_j - now, up to
``FEASIBILITY_TOL``); it moves to that segment's centre at full speed and waits there
until t_j. Unreachable tasks are skipped: an infeasible plan step is a miss, never an
error.

``captors`` is the capture rule, the one used by ``worldsim.episode`` and ``WorldCore``.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from dpdp.protocol.geometry import leg_feasible, segment_centre, segment_of_angle

__all__ = [
    "Trajectory",
    "captors",
    "fly_chain",
    "intruder_radius",
    "signed_arc",
]


def intruder_radius(arrival_time, t, intruder_speed: float):
    """Distance of an intruder from the centre at time t: 1 + v_I * (t_j - t)."""
    return 1.0 + intruder_speed * (np.asarray(arrival_time, dtype=float) - t)


def signed_arc(from_angle: float, to_angle: float) -> float:
    """Signed shorter rotation from one angle to another, radians in (-pi, pi]."""
    d = math.remainder(to_angle - from_angle, 2.0 * math.pi)
    return math.pi if d == -math.pi else d


@dataclass(frozen=True)
class Trajectory:
    """Piecewise-linear motion: unwrapped angles at breakpoint times, held after the last."""

    times: np.ndarray
    angles: np.ndarray

    def angle_at(self, t):
        """Unwrapped angle at time(s) t (clamped to the first and last breakpoints)."""
        return np.interp(t, self.times, self.angles)

    @cached_property
    def _points(self) -> tuple[list[float], list[float]]:
        return self.times.tolist(), self.angles.tolist()

    def angle_at1(self, t: float) -> float:
        """``angle_at`` of one time, as a float: the same arithmetic as ``np.interp`` (the
        breakpoint at or before t, its value there exactly, else slope * (t - t_j) + a_j),
        without building arrays."""
        xs, ys = self._points
        if t >= xs[-1]:
            return ys[-1]
        if t < xs[0]:
            return ys[0]
        j = bisect_right(xs, t) - 1
        if xs[j] == t:
            return ys[j]
        return (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j]) * (t - xs[j]) + ys[j]

    def segment_at(self, t, n_segments: int):
        return segment_of_angle(self.angle_at(t), n_segments)


def fly_chain(angle: float, t0: float, chain_segments, chain_times, speed: float, n_segments: int) -> Trajectory:
    """The trajectory of a defender at ``angle`` at time ``t0`` flying its chain.

    ``chain_segments`` / ``chain_times`` list the chain's tasks in the order the plan
    gives them (normally arrival order). The controller is the one in the module
    docstring. Returns breakpoints from ``t0`` on.
    """
    times = [t0]
    angles = [angle]
    t, a = t0, angle
    for seg, tj in zip(chain_segments, chain_times):
        tj = float(tj)
        if tj <= t:
            continue
        target = float(segment_centre(seg, n_segments))
        d = signed_arc(a, target)
        if not leg_feasible(abs(d), speed, tj - t):
            continue  # unreachable in time: skip this task
        t_arrive = min(t + abs(d) / speed, tj)
        if t_arrive > t:
            a = a + d
            times.append(t_arrive)
            angles.append(a)
        if tj > t_arrive:
            times.append(tj)
            angles.append(a)
        t = tj
    return Trajectory(np.array(times, dtype=np.float64), np.array(angles, dtype=np.float64))


def captors(angles_at_arrival: np.ndarray, intruder_segments: np.ndarray, n_segments: int) -> np.ndarray:
    """The capture rule Q(I_j) (paper): who captures each intruder.

    ``angles_at_arrival[i, j]`` is defender i's angle at intruder j's arrival time;
    intruder j is captured by the lowest-index defender whose segment is ``s_j`` then
    (also a defender passing through). Returns (M,) int64 row indices, -1 where nobody is there.
    """
    angles = np.asarray(angles_at_arrival, dtype=np.float64)
    if angles.ndim != 2 or angles.shape[1] != np.shape(intruder_segments)[0]:
        raise ValueError(f"angles {angles.shape} do not match {np.shape(intruder_segments)[0]} intruders")
    if angles.shape[0] == 0:
        return np.full(angles.shape[1], -1, dtype=np.int64)
    present = segment_of_angle(angles, n_segments) == np.asarray(intruder_segments)[None, :]
    return np.where(present.any(axis=0), present.argmax(axis=0), -1).astype(np.int64)
