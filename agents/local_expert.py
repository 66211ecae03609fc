"""The local expert: the paper's expert solved on what one defender observes.

A labeller (``agents.defender_core.Labeller``) that needs no learning and no messages. It
decodes a defender's own encoded observation (``agents.encoding``: exactly what its
MLC-SEFRON reads) into a small scenario and solves the paper's expert on it
(``protocol.stmta.expert_chains``):

- the circle of ``n_segments`` with the observer's zones laid on segments 0..m-1 (zone z
  on segment z, so the observer sits on segment C = ``central_zone(m)``; distances are
  relative, so where the circle starts does not matter);
- the defenders: every zone whose defender channel spikes (the observer's own, central
  zone always does), each at its segment's centre, in zone order;
- the intruders: every zone whose intruder channel spikes at t ms, arriving after
  ``t / window_ms * horizon_s`` s (the inverse of ``EncodingParams.spike_time``, exact up
  to its ``dt_ms`` grid: 8 s / 300 steps = 27 ms with the defaults), ordered by (arrival,
  zone).

Its labels are 1 on the zones of the observer's own chain. Where it can differ from the
world's expert for the same defender, even with every zone and teammate in view: the
arrival times are rounded to the encoding's grid and positions to segment centres (a
defender flying between decisions is not at its centre), teammates sharing a segment are
one, and among assignments of equal cost the solver's choice depends on the row order
(tests/agents/test_local_expert.py checks the chain equals the world expert's when these
are removed).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from dpdp.protocol.geometry import central_zone, segment_centre
from dpdp.protocol.stmta import expert_chains

from .encoding import EncodingParams

__all__ = ["LocalExpert", "pooled_chain"]


class LocalExpert:
    """The expert on the defender's own view (module doc), for observations of ``zones``
    zones on a circle of ``n_segments`` at a defender speed of ``speed`` rad/s, encoded
    with ``encoding``."""

    def __init__(self, n_segments: int, zones: int, speed: float, encoding: EncodingParams = EncodingParams()) -> None:
        if not 1 <= zones <= n_segments:
            raise ValueError(f"zones={zones} must be in 1..{n_segments}")
        if not speed > 0:
            raise ValueError(f"speed={speed} must be > 0")
        self.n_segments, self.zones, self.speed, self.encoding = int(n_segments), int(zones), float(speed), encoding

    def chain(self, x: np.ndarray) -> list[int]:
        """The observer's chain, as the zones of its intruders in visiting order, for one
        encoded observation ``x`` of shape (2m,)."""
        m, e = self.zones, self.encoding
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (2 * m,):
            raise ValueError(f"an observation of {m} zones has {2 * m} inputs, got shape {x.shape}")
        team = np.flatnonzero(~np.isnan(x[:m]))
        own = central_zone(m)
        if own not in team:
            team = np.sort(np.append(team, own))
        zones = np.flatnonzero(~np.isnan(x[m:]))
        tta = x[m:][zones] / e.window_ms * e.horizon_s
        order = np.lexsort((zones, tta))
        zones, tta = zones[order], tta[order]
        chains = expert_chains(segment_centre(team, self.n_segments), zones, tta, self.n_segments, self.speed)
        return [int(zones[j]) for j in chains[int(np.searchsorted(team, own))]]

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n, m) 0/1 labels: 1 on the zones of each row's own chain."""
        X = np.asarray(X, dtype=np.float64)
        out = np.zeros((X.shape[0], self.zones), dtype=np.uint8)
        for r in range(X.shape[0]):
            out[r, self.chain(X[r])] = 1
        return out

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """The labels as probabilities 0 or 1 (the local expert is sure of its plan)."""
        return self.predict(X).astype(np.float64)


def pooled_chain(
    me: int,
    angles: Mapping[int, float],
    intruders: Mapping[int, tuple[int, float]],
    n_segments: int,
    speed: float,
) -> tuple[int, ...]:
    """Defender ``me``'s chain (intruder ids in visiting order) in the expert solved on a
    pooled view: the defenders of ``angles`` (id -> rad, ``me`` among them) and the
    intruders of ``intruders`` (id -> (segment, time to arrival s)), arriving after 0.

    Rows are the defenders in id order and columns the intruders in (arrival, id) order, so
    two defenders that pool the same view solve the same problem and get disjoint chains.
    """
    ids = sorted(angles)
    live = sorted((tta, tid) for tid, (_, tta) in intruders.items() if tta > 0)
    if not live:
        return ()
    tids = [tid for _, tid in live]
    chains = expert_chains(
        np.array([angles[i] for i in ids], dtype=np.float64),
        np.array([intruders[t][0] for t in tids], dtype=np.int64),
        np.array([tta for tta, _ in live], dtype=np.float64),
        n_segments,
        speed,
    )
    return tuple(tids[j] for j in chains[ids.index(me)])
