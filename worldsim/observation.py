"""What a defender senses: the one definition, used by ``WorldCore`` and by the data set.

A defender at angle a (segment c = segment_of_angle(a)) observing m zones sees the
segments ``protocol.geometry.zone_segments(c, m, n)``: the other alive defenders whose
segment lies there, and every live intruder (not yet captured, arriving after now) whose
arrival segment lies there, with its time to arrival. The auction's task universe is
every live intruder, whoever sees it (``Observation.auction_ids``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from dpdp.protocol.geometry import (
    central_zone,
    segment_of_angle,
    segment_of_angle1,
    segment_zone,
    segment_zone1,
    wrap_angle1,
)
from dpdp.protocol.messages import Observation

from .scenario import Scenario

__all__ = ["live_intruders", "observe", "seen_intruders"]


def live_intruders(scenario: Scenario, time_s: float, resolved: np.ndarray) -> np.ndarray:
    """Ids of the intruders still in play at ``time_s``: not resolved, arriving later."""
    return np.flatnonzero(~resolved & (scenario.arrival_times > time_s))


def seen_intruders(scenario: Scenario, angle: float, m: int, live: np.ndarray) -> np.ndarray:
    """The ids among ``live`` in the m zones of a defender at ``angle``."""
    if live.size == 0:
        return live
    own = int(segment_of_angle(angle, scenario.n_segments))
    return live[segment_zone(own, scenario.intruder_segments[live], m, scenario.n_segments) >= 0]


def observe(
    scenario: Scenario,
    m: int,
    time_s: float,
    angles: Mapping[int, float],
    alive: Sequence[int],
    resolved: np.ndarray,
    defender: int,
    episode: int,
    tick: int,
    live: np.ndarray | None = None,
) -> Observation:
    """The ``Observation`` defender ``defender`` (alive, at ``angles[defender]``) gets now
    (``live``: ``live_intruders`` now, when the caller has it)."""
    n = scenario.n_segments
    own = segment_of_angle1(float(angles[defender]), n)
    seen_d = []
    for j in alive:
        if j != defender:
            s = segment_of_angle1(float(angles[j]), n)
            if segment_zone1(own, s, m, n) >= 0:
                seen_d.append((j, s))
    if live is None:
        live = live_intruders(scenario, time_s, resolved)
    # seen_intruders on Python numbers (segment_zone1 >= 0 inlined: a view holds a few dozen
    # intruders); every live intruder's time to arrival by one numpy subtraction
    ids = live.tolist()
    c = central_zone(m)
    seen_i = tuple(
        (j, s, a)
        for j, s, a in zip(
            ids, scenario.intruder_segments[live].tolist(), (scenario.arrival_times[live] - time_s).tolist()
        )
        if (s - own + c) % n < m
    )
    # every field a Python value of its type, in its bounds (live intruders arrive after now,
    # angles wrapped): built without conversion; a decoder checks the encoded message in full
    return Observation.built(
        episode=int(episode),
        tick=int(tick),
        time_s=float(time_s),
        defender_id=int(defender),
        own_angle=wrap_angle1(float(angles[defender])),
        own_segment=own,
        defenders=tuple((int(j), s) for j, s in seen_d),
        intruders=seen_i,
        auction_ids=tuple(ids),
        alive=tuple(int(j) for j in alive),
    )
