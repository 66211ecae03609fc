"""Perimeter geometry shared by the world and the defenders.

Conventions (the paper, section "Spike-based representation for d-PDP"):

- The perimeter is the unit circle cut into ``n`` equal segments, numbered 0..n-1
  anticlockwise; segment ``s`` spans angles [s*w, (s+1)*w) with w = 2*pi/n radians,
  and its centre is at (s + 0.5)*w.
- Distances are arc lengths on the unit circle, i.e. angles in radians. The distance
  between two segments is the shorter arc between their centres.
- A defender in segment ``c`` observing ``m`` zones sees the segments
  c - (C - 1), ..., c, ..., c + (m - C), where C = ceil((m + 1) / 2) is the central
  zone (1-based). Zones are numbered anticlockwise like segments, so 0-based zone ``z``
  is segment (c + z - (C - 1)) mod n. For m = 15, C = 8 (0-based zone 7); for m = 36,
  C = 19 (0-based zone 18).

- A leg (a defender flying ``distance`` radians at ``speed`` rad/s to be somewhere within
  ``budget`` seconds) is feasible when ``distance / speed <= budget + FEASIBILITY_TOL``
  (paper, eqs. c^f_ij and c^s_kj). ``leg_feasible`` is the one definition, used by the
  world's motion controller, the solvers and every defender's CBBA.

Everything here is pure and vectorised over numpy arrays; ``arc_between1``,
``arc_from_angle1`` and ``leg_feasible1`` are the same rules on plain Python numbers, bit
for bit (for the hot loops of CBBA; tests/worldsim/test_geometry.py checks them against
the vectorised forms).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ConfigError

__all__ = [
    "OBSERVATION_ZONES",
    "MODE_OF_ZONES",
    "check_observation",
    "FEASIBILITY_TOL",
    "leg_feasible",
    "arc_from_angle",
    "segment_width",
    "segment_centre",
    "segment_of_angle",
    "segment_gap",
    "arc_between",
    "central_zone",
    "zone_segments",
    "segment_zone",
    "wrap_angle",
    "arc_between1",
    "arc_from_angle1",
    "leg_feasible1",
    "wrap_angle1",
    "segment_of_angle1",
    "segment_zone1",
]


#: Zones a defender observes in each observation mode (paper: 15 of 36 segments, 150 deg,
#: for partial observation; all 36 for full), and the mode of a zone count.
OBSERVATION_ZONES = {"partial": 15, "full": 36}
MODE_OF_ZONES = {m: mode for mode, m in OBSERVATION_ZONES.items()}


def check_observation(mode: str, n_segments: int) -> None:
    """Raise ``ConfigError`` unless a defender observing in ``mode`` fits a circle of
    ``n_segments``.

    Partial observation is 15 zones around the defender whatever the circle (on 72
    segments they span 75 degrees, not 150; the network is not retrained). Full observation
    means every segment, and its network has 2 x 36 inputs: it serves only the paper's
    36-segment circle. ``mode`` "" (a centralised policy) fits every circle.
    """
    if mode == "full" and n_segments != OBSERVATION_ZONES["full"]:
        raise ConfigError(
            f"full observation is {OBSERVATION_ZONES['full']} zones (the paper's "
            f"{OBSERVATION_ZONES['full']}-segment circle; its network has 2 x {OBSERVATION_ZONES['full']} "
            f"inputs), not the {n_segments} segments of this circle: use --observation partial or "
            f"--segments {OBSERVATION_ZONES['full']}"
        )
    if mode == "partial" and n_segments < OBSERVATION_ZONES["partial"]:
        raise ConfigError(
            f"partial observation sees {OBSERVATION_ZONES['partial']} zones, more than the "
            f"{n_segments} segments of the circle"
        )


#: Slack, in seconds, when comparing a travel time with a time budget (float round-off).
FEASIBILITY_TOL = 1e-9


def leg_feasible(distance, speed: float, budget):
    """True where a leg of ``distance`` rad at ``speed`` rad/s fits in ``budget`` s:
    ``distance / speed <= budget + FEASIBILITY_TOL`` (broadcasts)."""
    return np.asarray(distance, dtype=float) / speed <= np.asarray(budget, dtype=float) + FEASIBILITY_TOL


def segment_width(n_segments: int) -> float:
    """Angular width of one segment, radians: 2*pi / n."""
    return 2.0 * math.pi / n_segments


def segment_centre(segment, n_segments: int):
    """Angle of a segment's centre, radians in [0, 2*pi)."""
    return (np.asarray(segment, dtype=float) + 0.5) * segment_width(n_segments)


def wrap_angle(angle):
    """Angle wrapped into [0, 2*pi) (a float that rounds up to 2*pi becomes 0)."""
    a = np.mod(angle, 2.0 * math.pi)
    return np.where(a >= 2.0 * math.pi, 0.0, a)


def segment_of_angle(angle, n_segments: int):
    """Segment holding an angle: floor(wrap(angle) / w), clipped for float round-off."""
    seg = np.floor(wrap_angle(angle) / segment_width(n_segments)).astype(np.int64)
    return np.minimum(seg, n_segments - 1)


def segment_gap(a, b, n_segments: int):
    """Number of segment steps on the shorter way from ``a`` to ``b`` (0..n//2)."""
    d = np.mod(np.asarray(b, dtype=np.int64) - np.asarray(a, dtype=np.int64), n_segments)
    return np.minimum(d, n_segments - d)


def arc_between(a, b, n_segments: int):
    """Shorter arc between the centres of segments ``a`` and ``b``, radians.

    Broadcasts: ``arc_between(defs[:, None], intr[None, :], n)`` is a distance matrix.
    """
    return segment_gap(a, b, n_segments) * segment_width(n_segments)


def arc_from_angle(angle, segment, n_segments: int):
    """Shorter arc from an angle (rad, any winding) to the centre of ``segment``, radians in [0, pi]."""
    d = np.mod(segment_centre(segment, n_segments) - np.asarray(angle, dtype=float), 2.0 * math.pi)
    return np.minimum(d, 2.0 * math.pi - d)


def central_zone(m: int) -> int:
    """0-based index of the observer's own zone: ceil((m + 1) / 2) - 1."""
    return (m + 2) // 2 - 1


def zone_segments(observer_segment: int, m: int, n_segments: int) -> np.ndarray:
    """Segments seen in zones 0..m-1 by a defender in ``observer_segment`` (shape (m,))."""
    if not 1 <= m <= n_segments:
        raise ValueError(f"observed zones m={m} must be in 1..{n_segments}")
    offsets = np.arange(m) - central_zone(m)
    return np.mod(observer_segment + offsets, n_segments)


def segment_zone(observer_segment: int, segment, m: int, n_segments: int):
    """Zone (0-based) in which ``observer_segment``'s defender sees ``segment``; -1 if unseen."""
    off = np.mod(np.asarray(segment, dtype=np.int64) - observer_segment + central_zone(m), n_segments)
    return np.where(off < m, off, -1)


# --------------------------------------------------------------------------- scalar forms
# The rules above on one plain Python number each (int segments, float angles and
# times): the same operations in the same order, so the same floats as the vectorised
# forms (float ``%`` and ``np.mod`` are both fmod with the divisor's sign).

_TWO_PI = 2.0 * math.pi


def arc_between1(a: int, b: int, n_segments: int) -> float:
    """``arc_between`` of two segments (ints)."""
    d = (b - a) % n_segments
    return min(d, n_segments - d) * (_TWO_PI / n_segments)


def arc_from_angle1(angle: float, segment: int, n_segments: int) -> float:
    """``arc_from_angle`` of one angle (float, rad) and one segment (int)."""
    d = ((segment + 0.5) * (_TWO_PI / n_segments) - angle) % _TWO_PI
    return min(d, _TWO_PI - d)


def leg_feasible1(distance: float, speed: float, budget: float) -> bool:
    """``leg_feasible`` of one leg."""
    return distance / speed <= budget + FEASIBILITY_TOL


def wrap_angle1(angle: float) -> float:
    """``wrap_angle`` of one angle (float, rad)."""
    a = angle % _TWO_PI
    return 0.0 if a >= _TWO_PI else a


def segment_of_angle1(angle: float, n_segments: int) -> int:
    """``segment_of_angle`` of one angle (float, rad)."""
    return min(math.floor(wrap_angle1(angle) / segment_width(n_segments)), n_segments - 1)


def segment_zone1(observer_segment: int, segment: int, m: int, n_segments: int) -> int:
    """``segment_zone`` of one segment (int)."""
    off = (segment - observer_segment + central_zone(m)) % n_segments
    return off if off < m else -1
